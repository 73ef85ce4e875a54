"""The crane controller's state machine in Python: the emulator's core, the firmware's twin.

``Controller`` turns request bytes into reply lines exactly as the firmware's
``protocol.cpp`` does (the firmware test feeds both the same scripts and
compares every line): line assembly and limits, parsing in a fixed order of
checks, the idempotency cache, motions with servo speeds and rail limits, STOP,
the watchdog and the magnet.  It does no I/O and reads no clock: callers pass
``now`` in milliseconds, so it runs the same under the TCP emulator (wall
clock) and under the tests (a counted clock).

Before a line is read, a motion due by then is finished (its final reply comes
first).  Order of checks for a line (the first failing one answers): TOOLONG, BADCHAR,
SYNTAX (sequence number), UNKNOWN, AUTH, ARGS, RANGE, VERSION/AUTH (HELLO),
UNSUPPORTED, the idempotency cache (replay or SEQ), BUSY.

The emulator may be backed by a simulated world (``Backend``): actions then
step the world when they finish, so FRAME shows the scene; SERVO and MAG are
UNSUPPORTED there because a world only knows the eight actions.
"""

from __future__ import annotations

import collections
import dataclasses
import hmac
import math
import re
from typing import Any, Mapping, Protocol

import numpy as np

from sats_jax import actions as A
from sats_jax.robot import frames
from sats_jax.robot import protocol as P

X, Z, H, R = range(4)
_MOVES = {"F": (Z, -P.STEP_MM), "B": (Z, P.STEP_MM), "L": (X, -P.STEP_MM), "R": (X, P.STEP_MM),
          "P": (R, P.TURN_DEG), "N": (R, -P.TURN_DEG)}
_LIMITS = tuple(P.AXIS_LIMITS[a] for a in P.AXES)
_SPEEDS = tuple(P.AXIS_SPEEDS[a] for a in P.AXES)
_OVERFLOW = 1024  # buffer this much of an unterminated line before keeping only its head

_BAD_BYTE = re.compile(rb"[^ -~]")
_SEQ_TOKEN = re.compile(rb"0|[1-9][0-9]{0,8}")
_SEQ_START = re.compile(rb" *(0|[1-9][0-9]{0,8})(?: |\Z)")
_SEQ_HEAD = re.compile(rb" *(0|[1-9][0-9]{0,8}) ")
_INT = re.compile(rb"-?[0-9]{1,6}")

Pose = tuple  # (x, z, h, r, mag, held): ints, millimetres / degrees / 0-1


class Backend(Protocol):
  """A simulated world behind the emulator (the MuJoCo crane, a toy world).

  ``step`` and ``reset`` return an info mapping; the keys the controller reads
  are all optional: ``held``/``magnet`` (bool), ``x``/``z`` (metres) and
  ``yaw`` (radians) to adopt the world's crane pose, ``clamped`` (bool).
  ``reset`` is optional; without it HOME is UNSUPPORTED.
  """

  def step(self, action_index: int) -> Mapping[str, Any]:
    """Does one action (index into ``actions.ACTIONS``) in the world."""
    ...

  def frame(self) -> np.ndarray:
    """The current camera image, [H, W, 3] uint8."""
    ...


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
  """What a controller is (static; the firmware has the same knobs as #defines).

  Attributes:
    dof: 3 (P/N and SERVO r answered UNSUPPORTED) or 4.
    watchdog_ms: stop a motion when no line arrives for this long; 0 = off.
    token: shared secret required in HELLO before anything else, or None.
    name: the controller's name in the HELLO reply (no spaces).
    time_scale: wall milliseconds per nominal millisecond of motion (0.01
      makes a 1 s action take 10 ms); the firmware's is 1.
    stuck: axes (letters of ``xzhr``) whose servo never moves (fault).
    cache_size: requests remembered for idempotent retries.
  """
  dof: int = 3
  watchdog_ms: int = 3000
  token: str | None = None
  name: str = "sats-emulator"
  time_scale: float = 1.0
  stuck: str = ""
  cache_size: int = 16

  def __post_init__(self):
    if self.dof not in (3, 4):
      raise ValueError(f"dof must be 3 or 4, got {self.dof}")
    if self.watchdog_ms < 0:
      raise ValueError(f"watchdog_ms must be >= 0, got {self.watchdog_ms}")
    if not self.time_scale > 0:
      raise ValueError(f"time_scale must be > 0, got {self.time_scale}")
    if set(self.stuck) - set(P.AXES):
      raise ValueError(f"stuck axes must be letters of {''.join(P.AXES)}, got {self.stuck!r}")
    if not re.fullmatch(r"[!-~]{1,16}", self.name):
      raise ValueError(f"name must be 1-16 printable characters without spaces, got {self.name!r}")
    if self.token is not None and not re.fullmatch(r"[!-~]{1,%d}" % P.MAX_AUTH_TOKEN, self.token):
      raise ValueError(f"token must be 1-{P.MAX_AUTH_TOKEN} printable characters without spaces")


class Session:
  """One link's state: a TCP connection (the firmware has exactly one)."""
  __slots__ = ("authed", "out", "buf", "overflow", "open")

  def __init__(self, authed: bool):
    self.authed = authed
    self.out: list[str] = []   # reply lines waiting to be sent
    self.buf = b""             # the unterminated tail of the input
    self.overflow = False      # the current line passed _OVERFLOW bytes
    self.open = True


class _Motion:
  __slots__ = ("seq", "start", "dur", "frm", "to", "via", "switch", "stuck", "clamped", "action", "home",
               "subscribers", "entry")


class _Entry:
  __slots__ = ("key", "final", "motion")

  def __init__(self, key, final, motion):
    self.key, self.final, self.motion = key, final, motion


def _tdiv(num, den):
  """Division truncating toward zero, as C++ integer division."""
  return int(num / den)


def _state(p: Pose) -> str:
  return P.state_fields(*p)


class Controller:
  """The controller: feed it bytes, tick it, read each ``Session.out``."""

  def __init__(self, config: ControllerConfig | None = None, backend: Backend | None = None):
    self.config = config or ControllerConfig()
    self.backend = backend
    self._token = self.config.token.encode() if self.config.token else None
    self.pose: Pose = (0, 0, 0, 0, 0, 0)
    self.last_err = "NONE"
    self.motion: _Motion | None = None
    self._cache: collections.OrderedDict[int, _Entry] = collections.OrderedDict()
    self._last_rx = 0.0
    self._stuck = frozenset(P.AXES.index(a) for a in self.config.stuck)
    self.motions_started = 0   # accepted motions (a replayed retry does not count)
    self.lines_handled = 0
    self._handlers = {"HELLO": self._hello, "SERVO": self._servo, "MAG": self._mag, "HOME": self._home,
                      "STATUS": self._status, "STOP": self._stop, "PING": self._ping, "FRAME": self._frame,
                      **{a: self._action for a in P.ACTION_COMMANDS}}

  @property
  def busy(self) -> bool:
    """Whether a motion is running."""
    return self.motion is not None

  # ---- the outside: sessions, bytes, time --------------------------------

  def open_session(self) -> Session:
    """A new link (authorised at once unless a token is configured)."""
    return Session(authed=self._token is None)

  def close_session(self, session: Session) -> None:
    """Forgets a link; a motion it started goes on (as on the firmware)."""
    session.open = False
    if self.motion is not None and session in self.motion.subscribers:
      self.motion.subscribers.remove(session)

  def set_stuck(self, axes: str) -> None:
    """Makes the servos of ``axes`` (letters of ``xzhr``) stuck from the next motion on."""
    self._stuck = frozenset(P.AXES.index(a) for a in axes)

  def feed(self, session: Session, data: bytes, now: float) -> None:
    """Handles received bytes; replies are appended to the sessions' ``out``."""
    if session.overflow:
      i = data.find(b"\n")
      if i < 0:
        return
      self._too_long(session, session.buf, now)
      session.buf, session.overflow = b"", False
      data = data[i + 1:]
    if session.buf:
      data = session.buf + data
    lines = data.split(b"\n")
    session.buf = lines.pop()
    for raw in lines:
      if raw[-1:] == b"\r":
        raw = raw[:-1]
      self._line(session, raw, now)
    if len(session.buf) > _OVERFLOW:
      session.buf, session.overflow = session.buf[:P.MAX_LINE], True

  def tick(self, now: float) -> None:
    """Ends a motion whose time is up, or trips the watchdog."""
    m = self.motion
    if m is None:
      return
    if now - m.start >= m.dur:
      self._complete(m)
    elif self.config.watchdog_ms and now - self._last_rx >= self.config.watchdog_ms:
      self._abort(now, "WATCHDOG")

  def next_deadline(self) -> float | None:
    """When ``tick`` next has something to do (ms), or None when idle."""
    m = self.motion
    if m is None:
      return None
    end = m.start + m.dur
    if self.config.watchdog_ms:
      end = min(end, self._last_rx + self.config.watchdog_ms)
    return end

  def pose_at(self, now: float) -> Pose:
    """The crane's pose at ``now`` (interpolated during a motion)."""
    m = self.motion
    return self.pose if m is None else self._interp(m, now - m.start)

  # ---- one line ---------------------------------------------------------------

  def _err(self, s: Session, seq: str, code: str, detail: str = "") -> None:
    self.last_err = code
    s.out.append(f"{seq} ERR {code} {detail}" if detail else f"{seq} ERR {code}")

  def _too_long(self, s: Session, head: bytes, now: float) -> None:
    self.lines_handled += 1
    self._last_rx = now
    self.tick(now)   # a motion due by now is over before the line is read
    m = _SEQ_HEAD.match(head[:P.MAX_LINE])
    self._err(s, m.group(1).decode() if m else "-", "TOOLONG")

  def _line(self, s: Session, raw: bytes, now: float) -> None:
    if len(raw) > P.MAX_LINE:
      self._too_long(s, raw, now)
      return
    self.lines_handled += 1
    self._last_rx = now
    self.tick(now)
    if _BAD_BYTE.search(raw):
      m = _SEQ_START.match(raw)
      self._err(s, m.group(1).decode() if m else "-", "BADCHAR")
      return
    tokens = raw.split()
    if not tokens or not _SEQ_TOKEN.fullmatch(tokens[0]):
      self._err(s, "-", "SYNTAX")
      return
    seq = tokens[0].decode()
    if len(tokens) == 1:
      self._err(s, seq, "SYNTAX")
      return
    name = tokens[1].upper().decode()
    handler = self._handlers.get(name)
    if handler is None:
      self._err(s, seq, "UNKNOWN")
      return
    if not s.authed and name != "HELLO":
      self._err(s, seq, "AUTH")
      return
    lo, hi = P.COMMANDS[name]
    args = tokens[2:]
    if len(tokens) > P.MAX_TOKENS or not lo <= len(args) <= hi:
      self._err(s, seq, "ARGS")
      return
    handler(s, seq, name, args, now)

  # ---- commands ---------------------------------------------------------------

  def _hello(self, s, seq, name, args, now):
    del name, now
    version = int(args[0]) if _INT.fullmatch(args[0]) else None
    token = args[1] if len(args) > 1 else None
    if version is None or (token is not None and len(token) > P.MAX_AUTH_TOKEN):
      return self._err(s, seq, "ARGS")
    if version != P.PROTOCOL_VERSION:
      return self._err(s, seq, "VERSION", f"proto={P.PROTOCOL_VERSION}")
    if self._token is not None:
      s.authed = token is not None and hmac.compare_digest(token, self._token)
      if not s.authed:
        return self._err(s, seq, "AUTH")
    c = self.config
    cam = int(self.backend is not None)
    s.out.append(f"{seq} OK proto={P.PROTOCOL_VERSION} dof={c.dof} wd={c.watchdog_ms} cam={cam} name={c.name}")

  def _action(self, s, seq, name, args, now):
    tau = P.TAU_MS_DEFAULT
    if args:
      if not _INT.fullmatch(args[0]):
        return self._err(s, seq, "ARGS")
      tau = int(args[0])
      if not P.TAU_MS_MIN <= tau <= P.TAU_MS_MAX:
        return self._err(s, seq, "RANGE")
    if name in "PN" and self.config.dof == 3:
      return self._err(s, seq, "UNSUPPORTED")
    key = (name, tau, 0)
    if self._replayed(s, seq, key, now):
      return
    if self.motion is not None:
      return self._err(s, seq, "BUSY")
    frm = self.pose
    to, via, clamped = list(frm), None, False
    if name in _MOVES:
      axis, delta = _MOVES[name]
      lo, hi = _LIMITS[axis]
      want = frm[axis] + delta
      to[axis] = min(max(want, lo), hi)
      clamped = to[axis] != want
    elif name == "G" and not frm[4]:      # G while the magnet is on is a no-op
      to[H], to[4], to[5], via = 0, 1, 1, P.HOIST_STROKE_MM
    elif name == "D" and frm[4]:          # D with the magnet off is a no-op
      to[H], to[4], to[5], via = 0, 0, 0, P.HOIST_STROKE_MM
    self._start(s, seq, key, tuple(to), via, tau, clamped, A.ACTION_INDEX[name], now)

  def _servo(self, s, seq, name, args, now):
    del name
    letter = args[0].lower().decode()
    if len(letter) != 1 or letter not in P.AXES or not _INT.fullmatch(args[1]):
      return self._err(s, seq, "ARGS")
    axis, value = P.AXES.index(letter), int(args[1])
    lo, hi = _LIMITS[axis]
    if not lo <= value <= hi:
      return self._err(s, seq, "RANGE")
    if (axis == R and self.config.dof == 3) or self.backend is not None:
      return self._err(s, seq, "UNSUPPORTED")
    key = ("SERVO", axis, value)
    if self._replayed(s, seq, key, now):
      return
    if self.motion is not None:
      return self._err(s, seq, "BUSY")
    to = list(self.pose)
    to[axis] = value
    dur = abs(value - self.pose[axis]) * 1000 // _SPEEDS[axis]
    self._start(s, seq, key, tuple(to), None, dur, False, None, now)

  def _mag(self, s, seq, name, args, now):
    del name
    if not _INT.fullmatch(args[0]):
      return self._err(s, seq, "ARGS")
    value = int(args[0])
    if value not in (0, 1):
      return self._err(s, seq, "RANGE")
    if self.backend is not None:
      return self._err(s, seq, "UNSUPPORTED")
    key = ("MAG", value, 0)
    if self._replayed(s, seq, key, now):
      return
    if self.motion is not None:
      return self._err(s, seq, "BUSY")
    self.pose = self.pose[:4] + (value, value)
    line = f"{seq} OK mag={value} held={value}"
    self._remember(int(seq), _Entry(key, line, None))
    s.out.append(line)

  def _home(self, s, seq, name, args, now):
    del name, args
    if self.backend is not None and not hasattr(self.backend, "reset"):
      return self._err(s, seq, "UNSUPPORTED")
    key = ("HOME", 0, 0)
    if self._replayed(s, seq, key, now):
      return
    if self.motion is not None:
      return self._err(s, seq, "BUSY")
    dur = max(abs(self.pose[i]) * 1000 // _SPEEDS[i] for i in range(4))
    self._start(s, seq, key, (0, 0, 0, 0, 0, 0), None, dur, False, None, now, home=True)

  def _status(self, s, seq, name, args, now):
    del name, args
    busy = int(self.motion is not None)
    s.out.append(f"{seq} OK {_state(self.pose_at(now))} busy={busy} err={self.last_err}")

  def _stop(self, s, seq, name, args, now):
    if self.motion is not None:
      self._abort(now, "STOPPED")
    self._status(s, seq, name, args, now)

  def _ping(self, s, seq, name, args, now):
    del name, args, now
    s.out.append(f"{seq} OK")

  def _frame(self, s, seq, name, args, now):
    del name, now
    fmt = args[0].upper().decode() if args else "PNG"
    if fmt not in P.FRAME_FORMATS:
      return self._err(s, seq, "ARGS")
    if self.backend is None:
      return self._err(s, seq, "NOFRAME")
    try:
      fields = frames.encode_frame(self.backend.frame(), fmt)
    except Exception:  # pylint: disable=broad-except  # a world's failure is a reply, not a crash
      return self._err(s, seq, "BACKEND")
    s.out.append(f"{seq} OK {fields}")

  # ---- motions and the idempotency cache --------------------------------------

  def _remember(self, seq: int, entry: _Entry) -> None:
    self._cache.pop(seq, None)
    self._cache[seq] = entry
    while len(self._cache) > self.config.cache_size:
      self._cache.popitem(last=False)

  def _replayed(self, s, seq, key, now) -> bool:
    """Answers a retried request from the cache; True if it was one."""
    entry = self._cache.get(int(seq))
    if entry is None:
      return False
    if entry.key != key:
      self._err(s, seq, "SEQ")
    elif entry.final is not None:
      s.out.append(entry.final)
    else:
      m = entry.motion
      if s not in m.subscribers:
        m.subscribers.append(s)
      s.out.append(f"{seq} ACK ms={math.ceil(max(0, m.dur - (now - m.start)))}")
    return True

  def _start(self, s, seq, key, to, via, nominal_ms, clamped, action, now, home=False):
    m = _Motion()
    frm = self.pose
    to = list(to)
    moving = [i for i in range(4) if to[i] != frm[i] or (i == H and via is not None)]
    m.stuck = next((i for i in moving if i in self._stuck), None)
    if m.stuck is not None:
      to[m.stuck] = frm[m.stuck]
      if m.stuck == H and via is not None:   # the magnet only switches at the bottom
        to, via = list(frm), None
    scale = self.config.time_scale
    m.seq, m.start, m.frm, m.to, m.via = seq, now, frm, tuple(to), via
    m.dur = nominal_ms if scale == 1.0 else nominal_ms * scale
    m.switch, m.clamped, m.action, m.home = via is not None, clamped, action, home
    m.subscribers = [s]
    m.entry = _Entry(key, None, m)
    self._remember(int(seq), m.entry)
    self.motion = m
    self.motions_started += 1
    s.out.append(f"{seq} ACK ms={math.ceil(m.dur)}")

  def _interp(self, m: _Motion, el: float) -> Pose:
    if el >= m.dur:
      return m.to
    frm, to, dur = m.frm, m.to, m.dur
    out = []
    for i in range(4):
      a, b = frm[i], to[i]
      if i == H and m.via is not None:
        v, d1, d2 = m.via, dur * P.DOWN_END_PCT // 100, dur * P.UP_START_PCT // 100
        if el < d1:
          out.append(a + _tdiv((v - a) * el, d1))
        elif el < d2:
          out.append(v)
        else:
          out.append(v + _tdiv((b - v) * (el - d2), dur - d2))
      else:
        out.append(a + _tdiv((b - a) * el, dur))
    late = m.switch and 2 * el >= dur
    return tuple(out) + ((to[4], to[5]) if late else (frm[4], frm[5]))

  def _deliver(self, m: _Motion, line: str) -> None:
    m.entry.final = line
    self.motion = None
    for sub in m.subscribers:
      if sub.open:
        sub.out.append(line)

  def _complete(self, m: _Motion) -> None:
    pose, clamped, code = m.to, m.clamped, None
    if m.stuck is not None:
      code, detail = "STUCK", f"axis={P.AXES[m.stuck]} "
    elif self.backend is not None and (m.action is not None or m.home):
      try:
        info = self.backend.reset() if m.home else self.backend.step(m.action)
        pose = self._adopt(pose, info or {})
        clamped = clamped or bool((info or {}).get("clamped", False))
      except Exception:  # pylint: disable=broad-except  # reported as ERR BACKEND
        code, detail = "BACKEND", ""
    self.pose = pose
    if code is not None:
      self.last_err = code
      line = f"{m.seq} ERR {code} {detail}{_state(pose)}"
    else:
      line = f"{m.seq} DONE {_state(pose)} clamped={int(clamped)} noop={int(pose == m.frm)}"
    self._deliver(m, line)

  def _abort(self, now: float, code: str) -> None:
    m = self.motion
    self.pose = self._interp(m, now - m.start)
    self.last_err = code
    self._deliver(m, f"{m.seq} ERR {code} {_state(self.pose)}")

  @staticmethod
  def _adopt(pose: Pose, info: Mapping[str, Any]) -> Pose:
    """Takes the world's word for the pose and the magnet where it gives one."""
    x, z, h, r, mag, held = pose
    if "x" in info:
      x = int(round(float(info["x"]) * 1000))
    if "z" in info:
      z = int(round(float(info["z"]) * 1000))
    if "yaw" in info:
      r = int(round(math.degrees(float(info["yaw"]))))
    if "magnet" in info:
      mag = int(bool(info["magnet"]))
    if "held" in info:
      held = int(bool(info["held"]))
    return (x, z, h, r, mag, held)


def run_script(script: bytes, config: ControllerConfig | None = None) -> list[str]:
  """Runs a driver script on one session with a counted clock (the firmware test's oracle).

  The script is the one ``firmware/host_driver.cpp`` reads: records of one
  line each, ``>`` + a request line (fed, then a tick at the same time),
  ``@<n>`` (n ticks of 1 ms), ``@settle`` (1 ms ticks until idle) or
  ``@stuck <axes>`` (axes letters, possibly none).

  Args:
    script: the records, ``\\n``-terminated.
    config: the controller's config.

  Returns:
    Every reply line, in order.
  """
  ctl = Controller(config)
  s = ctl.open_session()
  now, out = 0, []
  for record in script.split(b"\n")[:-1]:
    if record[:1] == b">":
      ctl.feed(s, record[1:] + b"\n", now)
      ctl.tick(now)
    elif record == b"@settle":
      for _ in range(1_000_000):
        if ctl.motion is None:
          break
        now += 1
        ctl.tick(now)
    elif record.startswith(b"@stuck"):
      ctl.set_stuck(record[6:].strip().decode())
    elif record[:1] == b"@":
      for _ in range(int(record[1:])):
        now += 1
        ctl.tick(now)
    out.extend(s.out)
    s.out.clear()
  return out
