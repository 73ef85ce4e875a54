"""The crane controller's emulator: a TCP server around ``Controller``, with injected faults.

One thread runs a ``selectors`` loop: it accepts connections (one ``Session``
each), feeds received bytes to the controller, ticks it when a motion is due
and writes the sessions' replies.  Everything the firmware decides (parsing,
limits, busy, idempotent retries, the watchdog) is the controller's; this file
owns only the transport and the faults, which act on the link as a flaky
cable or bridge would:

* ``drop=p``: each reply line is lost with probability p;
* ``delay=s``: each reply line is sent s seconds late (order kept);
* ``garbage=p``: before a reply line, with probability p, a line of random
  bytes (starting with a byte >= 0x80, so it never reads as a reply);
* ``disconnect_after=n``: once, after answering the n-th request line
  (counted over all connections), the server closes that connection; an
  accepted motion goes on, as it would on the crane;
* ``stuck=axes``: those servos never move (motions end in ``ERR STUCK``);
* ``seed=k``: the seed of the fault generator.

The server binds 127.0.0.1 by default and refuses a wider address without a
shared token.  ``ToyWorld`` is a small ``Backend`` so the camera works
without MuJoCo; the MuJoCo world plugs in the same way.
"""

from __future__ import annotations

import collections
import dataclasses
import ipaddress
import logging
import random
import selectors
import socket
import threading
import time

import numpy as np

from sats_jax import actions as A
from sats_jax.robot import controller as C
from sats_jax.robot import protocol as P

_log = logging.getLogger(__name__)
_MAX_WBUF = 64 << 20   # a client that reads nothing is dropped past this
_GARBAGE = bytes(b for b in range(256) if b != 0x0A and not 0x30 <= b <= 0x39)


@dataclasses.dataclass(frozen=True)
class FaultSpec:
  """Faults the emulator injects (see the module docstring).

  Attributes:
    drop: probability that a reply line is lost.
    delay: seconds every reply line is held back.
    disconnect_after: close the connection once after this many request
      lines (0: never).
    garbage: probability of a garbage line before a reply line.
    stuck: letters of ``xzhr``: servos that never move.
    seed: seed of the fault generator.
  """
  drop: float = 0.0
  delay: float = 0.0
  disconnect_after: int = 0
  garbage: float = 0.0
  stuck: str = ""
  seed: int = 0

  def __post_init__(self):
    for name in ("drop", "garbage"):
      if not 0.0 <= getattr(self, name) <= 1.0:
        raise ValueError(f"fault {name}={getattr(self, name)} is a probability: give a number in [0, 1]")
    if not 0.0 <= self.delay <= 60.0:
      raise ValueError(f"fault delay={self.delay} must be in [0, 60] seconds")
    if self.disconnect_after < 0:
      raise ValueError(f"fault disconnect_after={self.disconnect_after} must be >= 0")
    if set(self.stuck) - set(P.AXES):
      raise ValueError(f"fault stuck={self.stuck!r}: give servo letters from {''.join(P.AXES)}")

  @classmethod
  def parse(cls, spec: str | None) -> "FaultSpec":
    """Parses ``"drop=0.1,delay=0.05,disconnect_after=5,garbage=0.01,stuck=x,seed=0"``.

    Args:
      spec: comma-separated ``key=value`` pairs; empty or None for no faults.

    Returns:
      The ``FaultSpec``.

    Raises:
      ValueError: naming the bad key or value and what is allowed.
    """
    kwargs = {}
    types = {f.name: f.type for f in dataclasses.fields(cls)}
    for item in filter(None, (part.strip() for part in (spec or "").split(","))):
      key, eq, value = item.partition("=")
      key = key.strip()
      if not eq or key not in types:
        raise ValueError(f"bad fault {item!r}: give key=value with keys {', '.join(types)}")
      if key in kwargs:
        raise ValueError(f"fault {key!r} given twice")
      convert = {"float": float, "int": int, "str": str}[types[key]]
      try:
        kwargs[key] = convert(value.strip())
      except ValueError as e:
        raise ValueError(f"bad value for fault {key}: {value!r} is not a {types[key]}") from e
    return cls(**kwargs)


def is_loopback(host: str) -> bool:
  """Whether ``host`` names the loopback interface only."""
  if host == "localhost":
    return True
  try:
    return ipaddress.ip_address(host).is_loopback
  except ValueError:
    return False


class _Conn:
  __slots__ = ("sock", "session", "wbuf", "delayed", "writing")

  def __init__(self, sock, session):
    self.sock, self.session = sock, session
    self.wbuf = bytearray()
    self.delayed: collections.deque = collections.deque()   # (due ms, bytes)
    self.writing = False


class Emulator:
  """The controller emulator as a TCP server; a context manager that stops it.

  Usage::

      with Emulator(config=ControllerConfig(time_scale=0.01)) as emu:
        host, port = emu.address
        ...
  """

  def __init__(self, host: str = "127.0.0.1", port: int = 0, *, config: C.ControllerConfig | None = None,
               faults: FaultSpec | None = None, backend: C.Backend | None = None):
    config = config or C.ControllerConfig()
    self.faults = faults or FaultSpec()
    if not is_loopback(host) and config.token is None:
      raise ValueError(f"refusing to listen on {host} without a shared token: set one, or bind 127.0.0.1")
    if self.faults.stuck:
      config = dataclasses.replace(config, stuck="".join(sorted(set(config.stuck + self.faults.stuck))))
    self.controller = C.Controller(config, backend)
    self.stats = collections.Counter()
    self._rng = random.Random(self.faults.seed)
    self._disconnect_left = self.faults.disconnect_after
    self._host, self._port = host, port
    self._sel = selectors.DefaultSelector()
    self._conns: dict[socket.socket, _Conn] = {}
    self._listener: socket.socket | None = None
    self._thread: threading.Thread | None = None
    self._stopping = False
    self._closed = False
    self._wake_r, self._wake_w = socket.socketpair()
    self._t0 = time.monotonic()

  @property
  def address(self) -> tuple[str, int]:
    """(host, port) the server listens on (the real port when bound to 0)."""
    if self._listener is None:
      raise RuntimeError("the emulator is not bound yet: call start()")
    return self._listener.getsockname()[:2]

  def bind(self) -> "Emulator":
    """Binds and listens (``start``/``serve_forever`` do it when needed)."""
    if self._listener is None:
      family = socket.AF_INET6 if ":" in self._host else socket.AF_INET
      sock = socket.socket(family, socket.SOCK_STREAM)
      sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
      sock.bind((self._host, self._port))
      sock.listen(64)
      sock.setblocking(False)
      self._listener = sock
      self._sel.register(sock, selectors.EVENT_READ, "accept")
      self._wake_r.setblocking(False)
      self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
    return self

  def start(self) -> "Emulator":
    """Binds and serves in a background thread; returns self."""
    self.bind()
    self._thread = threading.Thread(target=self._run, name="sats-emulator", daemon=True)
    self._thread.start()
    return self

  def serve_forever(self) -> None:
    """Binds and serves in this thread until ``stop`` (or KeyboardInterrupt)."""
    self.bind()
    self._run()

  def stop(self) -> None:
    """Stops serving and closes every socket; idempotent."""
    self._stopping = True
    try:
      self._wake_w.send(b"x")
    except OSError:
      pass
    if self._thread is not None and self._thread is not threading.current_thread():
      self._thread.join(timeout=5.0)
      self._thread = None
    elif self._thread is None:
      self._close_all()

  def __enter__(self) -> "Emulator":
    return self.start()

  def __exit__(self, *exc) -> None:
    self.stop()

  # ---- the loop ---------------------------------------------------------------

  def _now(self) -> float:
    return (time.monotonic() - self._t0) * 1000.0

  def _run(self) -> None:
    try:
      while not self._stopping:
        for key, mask in self._sel.select(self._timeout()):
          if key.data == "accept":
            self._accept()
          elif key.data == "wake":
            try:
              self._wake_r.recv(4096)
            except OSError:
              pass
          else:
            self._guarded(key.data, mask)
        now = self._now()
        self.controller.tick(now)
        for conn in list(self._conns.values()):
          self._pump(conn, now)
    finally:
      self._close_all()

  def _timeout(self) -> float:
    now = self._now()
    due = [self.controller.next_deadline()]
    due += [conn.delayed[0][0] for conn in self._conns.values() if conn.delayed]
    due = [d for d in due if d is not None]
    return 0.5 if not due else min(max((min(due) - now) / 1000.0, 0.0), 0.5)

  def _accept(self) -> None:
    try:
      sock, _ = self._listener.accept()
    except OSError:
      return
    sock.setblocking(False)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    conn = _Conn(sock, self.controller.open_session())
    self._conns[sock] = conn
    self._sel.register(sock, selectors.EVENT_READ, conn)
    self.stats["connections"] += 1

  def _guarded(self, conn: _Conn, mask: int) -> None:
    try:
      if mask & selectors.EVENT_READ:
        self._read(conn)
      if mask & selectors.EVENT_WRITE and conn.sock in self._conns:
        self._flush(conn)
    except Exception:  # pylint: disable=broad-except  # one bad link must not stop the server
      self.stats["errors"] += 1
      _log.exception("emulator: dropping a connection after an internal error")
      self._close(conn)

  def _read(self, conn: _Conn) -> None:
    try:
      data = conn.sock.recv(65536)
    except (BlockingIOError, InterruptedError):
      return
    except OSError:
      data = b""
    if not data:
      self._close(conn)
      return
    now = self._now()
    if self._disconnect_left > 0:
      n = data.count(b"\n")
      if n >= self._disconnect_left:
        cut = -1
        for _ in range(self._disconnect_left):
          cut = data.index(b"\n", cut + 1)
        self._disconnect_left = 0
        self.controller.feed(conn.session, data[:cut + 1], now)
        self.controller.tick(now)
        self._pump(conn, now, flush_delayed=True)
        self.stats["disconnects"] += 1
        self._close(conn)
        return
      self._disconnect_left -= n
    self.controller.feed(conn.session, data, now)

  def _pump(self, conn: _Conn, now: float, flush_delayed: bool = False) -> None:
    """Moves a session's replies through the faults into its write buffer and sends."""
    out = conn.session.out
    if out:
      f = self.faults
      if not (f.drop or f.garbage or f.delay):
        conn.wbuf += ("\n".join(out) + "\n").encode("ascii")
      else:
        for line in out:
          if f.drop and self._rng.random() < f.drop:
            self.stats["dropped"] += 1
            continue
          data = line.encode("ascii") + b"\n"
          if f.garbage and self._rng.random() < f.garbage:
            self.stats["garbage"] += 1
            junk = bytes([self._rng.randint(0x80, 0xFF)])   # never reads as a reply's seq or "-"
            junk += bytes(self._rng.choice(_GARBAGE) for _ in range(self._rng.randint(0, 40)))
            data = junk + b"\n" + data
          if f.delay and not flush_delayed:
            conn.delayed.append((now + f.delay * 1000.0, data))
          else:
            conn.wbuf += data
      out.clear()
    while conn.delayed and (flush_delayed or conn.delayed[0][0] <= now):
      conn.wbuf += conn.delayed.popleft()[1]
    if conn.wbuf:
      self._flush(conn)

  def _flush(self, conn: _Conn) -> None:
    while conn.wbuf:
      try:
        sent = conn.sock.send(conn.wbuf)
      except (BlockingIOError, InterruptedError):
        break
      except OSError:
        self._close(conn)
        return
      del conn.wbuf[:sent]
    if len(conn.wbuf) > _MAX_WBUF:
      self._close(conn)
      return
    want = bool(conn.wbuf)
    if want != conn.writing and conn.sock in self._conns:
      conn.writing = want
      events = selectors.EVENT_READ | (selectors.EVENT_WRITE if want else 0)
      self._sel.modify(conn.sock, events, conn)

  def _close(self, conn: _Conn) -> None:
    if self._conns.pop(conn.sock, None) is None:
      return
    self.controller.close_session(conn.session)
    try:
      self._sel.unregister(conn.sock)
    except (KeyError, ValueError):
      pass
    conn.sock.close()

  def _close_all(self) -> None:
    if self._closed:
      return
    self._closed = True
    for conn in list(self._conns.values()):
      self._close(conn)
    for sock in (self._listener, self._wake_r, self._wake_w):
      if sock is not None:
        try:
          self._sel.unregister(sock)
        except (KeyError, ValueError):
          pass
        sock.close()
    self._sel.close()


class ToyWorld:
  """A small world for the emulator: blocks on a table, seen from above.

  It follows the simulated crane's action rules (steps, rail clamps, G grips
  the block under the magnet, D puts it down, P/N turn the gripper) and draws
  a top-down frame: grey table, red blocks, the carriage in blue (yellow while
  holding).  Enough for the camera path and the tests; not the MuJoCo scene.
  """

  def __init__(self, blocks=((0, 0), (100, -50)), size: tuple[int, int] = (48, 64)):
    self._start_blocks = [tuple(b) for b in blocks]   # (x, z) millimetres
    self.height, self.width = size
    self.reset()

  def reset(self) -> dict:
    """Carriage home, blocks back where they started."""
    self.x = self.z = self.yaw = 0
    self.blocks = list(self._start_blocks)
    self.held: int | None = None
    return self._info(False)

  def step(self, action_index: int) -> dict:
    """One action (index into ``actions.ACTIONS``); returns the info."""
    name, clamped = A.ACTIONS[action_index], False
    moves = {"F": (0, -P.STEP_MM), "B": (0, P.STEP_MM), "L": (-P.STEP_MM, 0), "R": (P.STEP_MM, 0)}
    if name in moves:
      (xl, xh), (zl, zh) = P.AXIS_LIMITS["x"], P.AXIS_LIMITS["z"]
      wx, wz = self.x + moves[name][0], self.z + moves[name][1]
      self.x, self.z = min(max(wx, xl), xh), min(max(wz, zl), zh)
      clamped = (self.x, self.z) != (wx, wz)
    elif name in "PN":
      want = self.yaw + (P.TURN_DEG if name == "P" else -P.TURN_DEG)
      self.yaw = min(max(want, -180), 180)
      clamped = self.yaw != want
    elif name == "G" and self.held is None:
      under = [i for i, b in enumerate(self.blocks) if b == (self.x, self.z)]
      self.held = under[-1] if under else None
    elif name == "D" and self.held is not None:
      self.blocks[self.held] = (self.x, self.z)
      self.held = None
    if self.held is not None:
      self.blocks[self.held] = (self.x, self.z)
    return self._info(clamped)

  def frame(self) -> np.ndarray:
    """[height, width, 3] uint8 top-down image."""
    img = np.full((self.height, self.width, 3), 96, np.uint8)
    for i, (bx, bz) in enumerate(self.blocks):
      if i != self.held:
        self._dot(img, bx, bz, (200, 40, 40), 2)
    self._dot(img, self.x, self.z, (240, 220, 40) if self.held is not None else (40, 80, 220), 1)
    return img

  def _dot(self, img, x_mm, z_mm, color, radius):
    (xl, xh), (zl, zh) = P.AXIS_LIMITS["x"], P.AXIS_LIMITS["z"]
    col = round((x_mm - xl) / (xh - xl) * (self.width - 1))
    row = round((z_mm - zl) / (zh - zl) * (self.height - 1))
    img[max(row - radius, 0):row + radius + 1, max(col - radius, 0):col + radius + 1] = color

  def _info(self, clamped: bool) -> dict:
    holding = self.held is not None
    return {"x": self.x / 1000, "z": self.z / 1000, "yaw": np.deg2rad(self.yaw), "magnet": holding,
            "held": holding, "clamped": clamped}


def serve(host: str = "127.0.0.1", port: int = P.DEFAULT_PORT, *, faults: str | None = None,
          token: str | None = None, dof: int = 3, time_scale: float = 1.0, watchdog_ms: int = 3000,
          world: str = "none", announce=print) -> int:
  """Runs the emulator in the foreground until interrupted (``sats robot emulate``).

  Args:
    host: address to bind (non-loopback needs ``token``).
    port: TCP port (0 picks a free one, announced).
    faults: a fault spec (``FaultSpec.parse``).
    token: shared token required in HELLO.
    dof: 3 or 4.
    time_scale: wall seconds per nominal second of motion.
    watchdog_ms: the controller's watchdog, 0 for none.
    world: ``none`` (no camera), ``toy`` (``ToyWorld``) or ``mujoco`` (the
      MuJoCo crane, ``world_backend.WorldBackend``: gm with 4 DoF, real with 3).
    announce: where the listening line goes.

  Returns:
    0 once stopped.

  Raises:
    ValueError: for a bad fault spec, config or a wide address without token.
  """
  if world not in ("none", "toy", "mujoco"):
    raise ValueError(f"unknown world {world!r}: give none, toy or mujoco")
  config = C.ControllerConfig(dof=dof, watchdog_ms=watchdog_ms, token=token, time_scale=time_scale)
  backend = None
  if world == "toy":
    backend = ToyWorld()
  elif world == "mujoco":
    from sats_jax.robot.world_backend import WorldBackend  # pylint: disable=g-import-not-at-top
    backend = WorldBackend("gm" if dof == 4 else "real")
  emu = Emulator(host, port, config=config, faults=FaultSpec.parse(faults), backend=backend)
  emu.bind()
  bound_host, bound_port = emu.address
  announce(f"sats robot emulator: protocol {P.PROTOCOL_VERSION}, dof {dof}, listening on "
           f"{bound_host}:{bound_port} (Ctrl-C to stop)")
  try:
    emu.serve_forever()
  except KeyboardInterrupt:
    pass
  finally:
    emu.stop()
  return 0
