"""The host side of the crane link: a TCP client that speaks protocol 1 and is a ``Robot``.

``CraneClient`` connects with plain sockets (the real crane sits behind a
serial-to-TCP bridge or an Ethernet/Wi-Fi shield; the emulator listens the
same way), says HELLO with the protocol version (and the shared token), and
then sends one request at a time:

* each request waits for its final reply (``DONE``/``OK``/``ERR``) within
  ``timeout`` seconds; an ``ACK`` extends the wait by the motion's duration;
* a timeout or a dropped connection is retried up to ``retries`` times with
  the *same* sequence number, reconnecting first when needed: the controller
  answers a repeated sequence number from its cache, so a retried action
  never moves the crane twice;
* lines for other sequence numbers (late replies) and noise are skipped and
  counted in ``stats``;
* while a long motion runs it sends PINGs to keep the controller's watchdog
  quiet;
* ``ERR`` replies raise the typed error of ``errors.py``.

``pipeline`` sends many requests back to back (the load test).
"""

from __future__ import annotations

import collections
import dataclasses
import random
import socket
import threading
import time
from typing import Sequence

import numpy as np

from sats_jax import actions as A
from sats_jax.robot import errors as E
from sats_jax.robot import frames
from sats_jax.robot import interface as I
from sats_jax.robot import protocol as P


@dataclasses.dataclass(frozen=True)
class HelloInfo:
  """What the controller said in its HELLO reply."""
  proto: int
  dof: int
  watchdog_ms: int
  camera: bool
  name: str


@dataclasses.dataclass(frozen=True)
class ControllerStatus:
  """A STATUS reply: positions, magnet, busy flag and the last error code."""
  state: I.CraneState
  busy: bool
  last_error: str


def crane_state(fields: dict[str, str]) -> I.CraneState:
  """The ``CraneState`` of a DONE/STATUS reply's fields (millimetres to metres)."""
  try:
    return I.CraneState(x=int(fields["x"]) / 1000, z=int(fields["z"]) / 1000, hoist=int(fields["h"]) / 1000,
                        yaw=float(int(fields["r"])), magnet=fields["mag"] == "1", held=fields["held"] == "1")
  except (KeyError, ValueError) as e:
    raise E.CraneProtocolError(f"reply without valid positions: {fields}") from e


class CraneClient:
  """A crane (real or emulated) over TCP; implements ``interface.Robot``.

  Args:
    host: controller address.
    port: controller port.
    token: the shared token, if the controller requires one.
    timeout: seconds to wait for a reply (after an ACK: plus the motion).
    retries: extra attempts after a timeout or a lost connection.
    backoff: seconds before the first retry (doubling).
    fetch_frames: fetch a FRAME with each observation; None: when the
      controller has a camera.
    frame_format: ``PNG`` or ``RGB``.
    first_seq: first sequence number (default: random, so two clients are
      unlikely to reuse each other's recent numbers).
    connect: connect now (else on the first request).
  """

  def __init__(self, host: str = "127.0.0.1", port: int = P.DEFAULT_PORT, *, token: str | None = None,
               timeout: float = 2.0, retries: int = 2, backoff: float = 0.05, fetch_frames: bool | None = None,
               frame_format: str = "PNG", first_seq: int | None = None, connect: bool = True):
    if timeout <= 0 or retries < 0 or backoff < 0:
      raise ValueError("timeout must be > 0, retries and backoff >= 0")
    if frame_format not in P.FRAME_FORMATS:
      raise ValueError(f"frame_format must be one of {P.FRAME_FORMATS}")
    self.host, self.port, self.token = host, port, token
    self.timeout, self.retries, self.backoff = timeout, retries, backoff
    self.fetch_frames, self.frame_format = fetch_frames, frame_format
    self._seq = random.SystemRandom().randrange(1, 10**8) if first_seq is None else first_seq
    self._sock: socket.socket | None = None
    self._rbuf = bytearray()
    self.hello: HelloInfo | None = None
    self.stats = collections.Counter()
    if connect:
      self.connect()

  # ---- the link ---------------------------------------------------------------

  def connect(self) -> HelloInfo:
    """Connects and shakes hands (retrying like a request).

    Raises:
      CraneConnectError, CraneTimeout, CraneDisconnected: when every attempt failed.
      VersionError, AuthError: the controller refused the handshake.
    """
    last = None
    for attempt in range(self.retries + 1):
      try:
        return self._open()
      except (E.CraneConnectError, E.CraneTimeout, E.CraneDisconnected) as e:
        last = e
        self._drop()
        self._pause(attempt)
    raise last

  def close(self) -> None:
    """Closes the connection; idempotent (the client reconnects if used again)."""
    self._drop()

  @property
  def connected(self) -> bool:
    return self._sock is not None

  def __enter__(self) -> "CraneClient":
    return self

  def __exit__(self, *exc) -> None:
    self.close()

  def _open(self) -> HelloInfo:
    self._drop()
    try:
      sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
    except OSError as e:
      raise E.CraneConnectError(f"cannot connect to the crane at {self.host}:{self.port}: {e}") from e
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    self._sock = sock
    self.stats["connects"] += 1
    seq = self._next_seq()
    args = (P.PROTOCOL_VERSION, self.token) if self.token else (P.PROTOCOL_VERSION,)
    line = P.format_request(seq, "HELLO", *args)
    self._send(line)
    reply = self._await(seq, line)
    if reply.kind == "ERR":
      self._drop()
      raise E.from_reply(reply, f"{seq} HELLO {P.PROTOCOL_VERSION}")
    try:
      f = reply.fields
      self.hello = HelloInfo(proto=int(f["proto"]), dof=int(f["dof"]), watchdog_ms=int(f["wd"]),
                             camera=f["cam"] == "1", name=f["name"])
    except (KeyError, ValueError) as e:
      self._drop()
      raise E.HandshakeError(f"malformed HELLO reply {reply.line!r}") from e
    if self.hello.proto != P.PROTOCOL_VERSION:
      self._drop()
      raise E.HandshakeError(f"controller speaks protocol {self.hello.proto}, this client {P.PROTOCOL_VERSION}")
    return self.hello

  def _drop(self) -> None:
    if self._sock is not None:
      try:
        self._sock.close()
      finally:
        self._sock = None
    self._rbuf.clear()

  def _pause(self, attempt: int) -> None:
    if attempt < self.retries and self.backoff:
      time.sleep(self.backoff * 2 ** attempt)

  def _next_seq(self) -> int:
    self._seq = self._seq + 1 if self._seq < P.MAX_SEQ else 0
    return self._seq

  def _send(self, data: str) -> None:
    try:
      self._sock.sendall(data.encode("ascii") + b"\n")
    except OSError as e:
      self._drop()
      raise E.CraneDisconnected(f"connection to {self.host}:{self.port} lost while sending: {e}") from e
    self.stats["sent"] += data.count("\n") + 1

  def _read_line(self, wait: float) -> str | None:
    """The next line, or None if none came within ``wait`` seconds."""
    while True:
      i = self._rbuf.find(b"\n")
      if i >= 0:
        raw = bytes(self._rbuf[:i])
        del self._rbuf[:i + 1]
        return raw.decode("ascii", errors="replace")
      if len(self._rbuf) > P.MAX_REPLY_LINE:
        self._drop()
        raise E.CraneProtocolError(f"reply line longer than {P.MAX_REPLY_LINE} bytes")
      if wait <= 0:
        return None
      self._sock.settimeout(wait)
      start = time.monotonic()
      try:
        chunk = self._sock.recv(1 << 16)
      except socket.timeout:
        return None
      except OSError as e:
        self._drop()
        raise E.CraneDisconnected(f"connection to {self.host}:{self.port} lost: {e}") from e
      if not chunk:
        self._drop()
        raise E.CraneDisconnected(f"the crane at {self.host}:{self.port} closed the connection")
      self._rbuf += chunk
      wait -= time.monotonic() - start

  def _parse(self, raw: str) -> P.Reply | None:
    try:
      return P.parse_reply(raw)
    except ValueError:
      self.stats["garbage"] += 1
      return None

  def _await(self, seq: int, line: str) -> P.Reply:
    """Reads until the final reply to ``seq``; pings the watchdog during long motions."""
    now = time.monotonic()
    deadline, moving = now + self.timeout, False
    wd = self.hello.watchdog_ms / 1000 if self.hello and self.hello.watchdog_ms else 0.0
    last_ping = now
    while True:
      now = time.monotonic()
      if now >= deadline:
        raise E.CraneTimeout(f"no reply to {line!r} within {self.timeout} s", seq, line)
      if moving and wd and now - last_ping >= wd / 4:
        self._send(f"{self._next_seq()} PING")
        last_ping = now
      wait = deadline - now
      if moving and wd:
        wait = min(wait, wd / 4)
      raw = self._read_line(wait)
      if raw is None:
        continue
      reply = self._parse(raw)
      if reply is None:
        continue
      if reply.seq != seq:
        self.stats["stale"] += 1
        continue
      if reply.kind != "ACK":
        return reply
      moving = True
      try:
        deadline = max(deadline, time.monotonic() + reply.int_field("ms") / 1000 + self.timeout)
      except (KeyError, ValueError) as e:
        raise E.CraneProtocolError(f"ACK without a duration: {raw!r}", seq, line) from e

  # ---- requests ---------------------------------------------------------------

  def request(self, command: str, *args, seq: int | None = None) -> P.Reply:
    """Sends one request and returns its final reply, retrying lost ones.

    Args:
      command: a protocol command (``STATUS``, ``R``, ``SERVO`` ...).
      *args: its arguments.
      seq: the sequence number; pass a failed request's ``error.seq`` to retry
        it by hand (answered from the controller's cache if it already ran).

    Returns:
      The final ``Reply`` (``DONE`` or ``OK``).

    Raises:
      ControllerError: the typed error of an ``ERR`` reply.
      CraneTimeout, CraneDisconnected, CraneConnectError: after the retries.
    """
    seq = self._next_seq() if seq is None else seq
    line = P.format_request(seq, command, *args)
    last = None
    for attempt in range(self.retries + 1):
      try:
        if self._sock is None:
          self._open()
          if last is not None:
            self.stats["reconnects"] += 1
        self._send(line)
        reply = self._await(seq, line)
        break
      except (E.CraneTimeout, E.CraneDisconnected, E.CraneConnectError) as e:
        e.seq, e.request, last = seq, line, e
        self._drop()   # a link that timed out may be half dead: start clean
        if attempt < self.retries:
          self.stats["retries"] += 1
        self._pause(attempt)
    else:
      raise last
    if reply.kind == "ERR":
      raise E.from_reply(reply, line)
    return reply

  def pipeline(self, requests: Sequence[str | tuple], window: int = 256) -> list[P.Reply]:
    """Sends requests back to back (up to ``window`` in flight); no retries.

    Args:
      requests: commands (``"STATUS"``) or tuples (``("R", 1000)``).
      window: most requests awaiting their final reply.

    Returns:
      The final replies in request order (ERR replies are returned, not raised).

    Raises:
      CraneTimeout: no progress for ``timeout`` seconds.
      CraneDisconnected: the connection dropped.
    """
    if self._sock is None:
      self._open()
    lines = []
    for item in requests:
      command, *args = (item,) if isinstance(item, str) else item
      seq = self._next_seq()
      lines.append((seq, P.format_request(seq, command, *args)))
    results: list[P.Reply | None] = [None] * len(lines)
    pending, sent, done = {}, 0, 0
    deadline = time.monotonic() + self.timeout
    while done < len(lines):
      if sent < len(lines) and len(pending) <= window // 2:
        batch = lines[sent:sent + window - len(pending)]
        for k, (seq, _) in enumerate(batch):
          pending[seq] = sent + k
        self._send("\n".join(line for _, line in batch))
        sent += len(batch)
      raw = self._read_line(deadline - time.monotonic())
      if raw is None:
        raise E.CraneTimeout(f"pipeline stalled with {len(pending)} requests unanswered")
      reply = self._parse(raw)
      if reply is None or not reply.final:
        continue
      index = pending.pop(reply.seq, None)
      if index is None:
        self.stats["stale"] += 1
        continue
      results[index] = reply
      done += 1
      deadline = time.monotonic() + self.timeout
    return results

  def ping(self) -> None:
    """The heartbeat: raises if the controller does not answer."""
    self.request("PING")

  def status(self) -> ControllerStatus:
    """STATUS: positions, magnet, busy flag and the last error code."""
    reply = self.request("STATUS")
    return ControllerStatus(state=crane_state(reply.fields), busy=reply.fields.get("busy") == "1",
                            last_error=reply.fields.get("err", "NONE"))

  def servo(self, axis: str, value: int) -> I.CraneState:
    """SERVO: moves one axis (``x z h r``) to an absolute target (mm or degrees)."""
    return crane_state(self.request("SERVO", axis, int(value)).fields)

  def magnet(self, on: bool) -> bool:
    """MAG: switches the electromagnet; returns the held flag."""
    return self.request("MAG", int(bool(on))).fields.get("held") == "1"

  def home(self) -> I.CraneState:
    """HOME: every axis to 0 and the magnet off."""
    return crane_state(self.request("HOME").fields)

  def stop(self) -> ControllerStatus:
    """STOP: halts a motion where it is (the motion ends in ERR STOPPED)."""
    reply = self.request("STOP")
    return ControllerStatus(state=crane_state(reply.fields), busy=False, last_error=reply.fields.get("err", "NONE"))

  def frame(self) -> np.ndarray:
    """FRAME: the controller's camera image, [H, W, 3] uint8 (NoFrameError without one)."""
    reply = self.request("FRAME", self.frame_format)
    try:
      return frames.decode_frame(reply.fields)
    except ValueError as e:
      raise E.CraneProtocolError(str(e), reply.seq) from e

  # ---- the Robot interface ----------------------------------------------------

  @property
  def dof(self) -> int:
    """3 or 4, as the controller said in HELLO."""
    if self.hello is None:
      self.connect()
    return self.hello.dof

  def _wants_frames(self) -> bool:
    if self.fetch_frames is not None:
      return self.fetch_frames
    return bool(self.hello and self.hello.camera)

  def _observation(self, state: I.CraneState) -> I.Observation:
    return I.Observation(frame=self.frame() if self._wants_frames() else None, state=state)

  def reset(self) -> I.Observation:
    """Homes the crane (magnet off); returns the first observation."""
    return self._observation(self.home())

  def act(self, action: int, tau: float = 1.0) -> I.StepResult:
    """Does one action over ``tau`` seconds (see ``interface.Robot.act``)."""
    if not isinstance(action, (int, np.integer)) or not 0 <= action < A.NUM_ACTIONS:
      raise ValueError(f"action must be an index in [0, {A.NUM_ACTIONS}) into {' '.join(A.ACTIONS)}, got {action!r}")
    tau_ms = int(round(tau * 1000))
    if not P.TAU_MS_MIN <= tau_ms <= P.TAU_MS_MAX:
      raise ValueError(f"tau must be within [{P.TAU_MS_MIN / 1000}, {P.TAU_MS_MAX / 1000}] s, got {tau}")
    reply = self.request(A.ACTIONS[int(action)], tau_ms)
    f = reply.fields
    return I.StepResult(observation=self._observation(crane_state(f)), action=int(action),
                        clamped=f.get("clamped") == "1", noop=f.get("noop") == "1",
                        info={"seq": reply.seq, "reply": reply.line})

  def observe(self) -> I.Observation:
    """STATUS (and FRAME when there is a camera), without moving."""
    return self._observation(self.status().state)


def send_actions(host: str, port: int, actions: Sequence[int], *, tau: float = 1.0, token: str | None = None,
                 timeout: float = 2.0) -> list[I.StepResult]:
  """Connects, does ``actions`` one after another and disconnects (``sats robot send``).

  Args:
    host: controller address.
    port: controller port.
    actions: indices into ``actions.ACTIONS``.
    tau: seconds per action.
    token: the shared token, if required.
    timeout: reply timeout, seconds.

  Returns:
    One ``StepResult`` per action.

  Raises:
    CraneError: the first failure (a typed controller error or a link error).
  """
  with CraneClient(host, port, token=token, timeout=timeout, fetch_frames=False) as crane:
    return [crane.act(a, tau) for a in actions]


def read_status(host: str, port: int, *, token: str | None = None,
                timeout: float = 2.0) -> tuple[HelloInfo, ControllerStatus]:
  """Connects, reads HELLO and STATUS and disconnects (``sats robot status``)."""
  with CraneClient(host, port, token=token, timeout=timeout) as crane:
    return crane.hello, crane.status()


def pipelined_load(host: str, port: int, per_link: int, links: int = 2, *, window: int = 256,
                   timeout: float = 10.0) -> tuple[list[list[P.Reply] | None], list[Exception]]:
  """``per_link`` PING/STATUS requests pipelined over each of ``links`` links at once (a load test).

  Returns:
    ``(replies per link, or None where a link failed, the failures)``.
  """
  clients = [CraneClient(host, port, timeout=timeout) for _ in range(links)]
  results, failures = [None] * links, []

  def run(k):
    try:
      results[k] = clients[k].pipeline(["STATUS" if i % 2 else "PING" for i in range(per_link)], window=window)
    except Exception as e:  # pylint: disable=broad-except
      failures.append(e)

  threads = [threading.Thread(target=run, args=(k,)) for k in range(links)]
  try:
    for t in threads:
      t.start()
    for t in threads:
      t.join()
  finally:
    for c in clients:
      c.close()
  return results, failures
