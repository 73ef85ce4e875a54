"""The SATS crane wire protocol, version 1: its numbers, names and reply syntax.

``PROTOCOL.md`` beside this file is the normative description; this module is
its executable form, shared by the controller twin (``controller.py``), the TCP
emulator, the host client and the tests.  The firmware
(``firmware/sats_crane/protocol.h``) repeats the same numbers in C++, and
``tests/test_robot_firmware.py`` checks that both implementations answer every
line alike.

Units on the wire are integers: millimetres for the carriage (``x``, ``z``) and
the hoist (``h``, millimetres lowered), degrees for the gripper (``r``) and
milliseconds for time.
"""

from __future__ import annotations

import dataclasses
import re

PROTOCOL_VERSION = 1
DEFAULT_PORT = 7341     # TCP port of the emulator and of the crane's bridge
MAX_LINE = 128          # bytes of a request line, without its "\n" (or "\r\n")
MAX_TOKENS = 8          # seq + command + at most 6 arguments
MAX_SEQ = 999_999_999   # sequence numbers are 0 .. MAX_SEQ, canonical decimal
MAX_AUTH_TOKEN = 32     # characters of the shared token in HELLO
MAX_REPLY_LINE = 1 << 24  # what a client accepts (FRAME replies are long)

TAU_MS_MIN, TAU_MS_MAX, TAU_MS_DEFAULT = 100, 10_000, 1000
STEP_MM = 25            # F/B/L/R carriage step (0.025 m, as the simulated crane)
TURN_DEG = 90           # P/N gripper turn
HOIST_STROKE_MM = 150   # how far G/D lower the magnet
# G/D stroke as fractions of the action's duration, as in world/crane.py:
# down over [0, DOWN_END], dwell, the magnet switched at 1/2, up from UP_START.
DOWN_END_PCT, UP_START_PCT = 45, 55

AXES = ("x", "z", "h", "r")
AXIS_LIMITS = {"x": (-450, 450), "z": (-300, 300), "h": (0, HOIST_STROKE_MM), "r": (-180, 180)}
# Speeds of absolute moves (SERVO, HOME), units per second.
AXIS_SPEEDS = {"x": 250, "z": 250, "h": 300, "r": 180}

# Every reason an ERR reply can give, in the order PROTOCOL.md lists them.
ERROR_CODES: dict[str, str] = {
    "SYNTAX": "no valid sequence number or no command",
    "TOOLONG": f"request line longer than {MAX_LINE} bytes",
    "BADCHAR": "a byte outside printable ASCII (0x20-0x7e) in the line",
    "UNKNOWN": "unknown command",
    "AUTH": "HELLO with the shared token required first, or wrong token",
    "ARGS": "wrong number of arguments or a malformed argument",
    "RANGE": "an argument outside its range",
    "VERSION": "unsupported protocol version",
    "UNSUPPORTED": "not available on this controller (DoF, world-backed)",
    "SEQ": "sequence number reused with a different request",
    "BUSY": "a motion is in progress",
    "STUCK": "a servo did not reach its target",
    "STOPPED": "the motion was stopped by STOP",
    "WATCHDOG": "no request within the watchdog period during a motion",
    "NOFRAME": "this controller has no camera",
    "BACKEND": "the simulated world behind the emulator failed",
}
# Errors that end an accepted motion (they follow an ACK and carry positions).
MOTION_ERRORS = ("STUCK", "STOPPED", "WATCHDOG", "BACKEND")

REPLY_KINDS = ("ACK", "DONE", "OK", "ERR")
ACTION_COMMANDS = ("G", "F", "B", "L", "R", "D", "P", "N")
# command -> (fewest, most) arguments
COMMANDS: dict[str, tuple[int, int]] = {
    "HELLO": (1, 2), "SERVO": (2, 2), "MAG": (1, 1), "HOME": (0, 0),
    "STATUS": (0, 0), "STOP": (0, 0), "PING": (0, 0), "FRAME": (0, 1),
    **{a: (0, 1) for a in ACTION_COMMANDS},
}
FRAME_FORMATS = ("PNG", "RGB")

_SEQ_RE = re.compile(r"0|[1-9][0-9]{0,8}")
_FIELD_RE = re.compile(r"([a-z_]+)=(\S*)")
_CODE_RE = re.compile(r"[A-Z]{1,16}")


@dataclasses.dataclass(frozen=True)
class Reply:
  """One reply line, parsed.

  Attributes:
    seq: the request's sequence number, or None for ``-`` (a line whose
      sequence number could not be read).
    kind: ``ACK`` (accepted, motion started), ``DONE`` (motion finished),
      ``OK`` (answered at once) or ``ERR``.
    code: the reason code of an ``ERR`` (a key of ``ERROR_CODES``, or a
      code of a newer controller), else None.
    fields: the ``key=value`` pairs, values as text.
    line: the line as received, without its newline.
  """
  seq: int | None
  kind: str
  code: str | None
  fields: dict[str, str]
  line: str

  @property
  def final(self) -> bool:
    """Whether this reply ends its request (everything but ``ACK``)."""
    return self.kind != "ACK"

  def int_field(self, name: str) -> int:
    """An integer field; raises ``KeyError``/``ValueError`` if absent or malformed."""
    return int(self.fields[name])


def parse_reply(line: str) -> Reply:
  """Parses a reply line (``<seq|-> <KIND> [CODE] [key=value ...]``).

  Args:
    line: one line without its newline.

  Returns:
    The ``Reply``.

  Raises:
    ValueError: if the line is not a well-formed reply (noise on the link).
  """
  head, _, rest = line.partition(" ")
  if head == "-":
    seq = None
  elif _SEQ_RE.fullmatch(head):
    seq = int(head)
  else:
    raise ValueError(f"reply without a sequence number: {line[:60]!r}")
  kind, _, rest = rest.partition(" ")
  if kind not in REPLY_KINDS:
    raise ValueError(f"unknown reply kind {kind[:20]!r} in {line[:60]!r}")
  code = None
  if kind == "ERR":
    code, _, rest = rest.partition(" ")
    if not _CODE_RE.fullmatch(code):   # unknown codes pass: a newer controller may add some
      raise ValueError(f"malformed error code {code[:20]!r} in {line[:60]!r}")
  fields = {}
  for token in rest.split():
    m = _FIELD_RE.fullmatch(token)
    if m is None:
      raise ValueError(f"malformed field {token[:20]!r} in {line[:60]!r}")
    fields[m.group(1)] = m.group(2)
  return Reply(seq=seq, kind=kind, code=code, fields=fields, line=line)


def format_request(seq: int, command: str, *args) -> str:
  """A request line without its newline, e.g. ``format_request(7, "R", 1000)``.

  Args:
    seq: sequence number in ``[0, MAX_SEQ]``.
    command: a key of ``COMMANDS``.
    *args: arguments, formatted with ``str``.

  Returns:
    ``"<seq> <COMMAND> [args...]"``.

  Raises:
    ValueError: for a sequence number out of range, an unknown command or a
      line that would be longer than ``MAX_LINE``.
  """
  if not 0 <= seq <= MAX_SEQ:
    raise ValueError(f"sequence number {seq} outside [0, {MAX_SEQ}]")
  if command not in COMMANDS:
    raise ValueError(f"unknown command {command!r}; known: {' '.join(COMMANDS)}")
  line = " ".join([str(seq), command, *map(str, args)])
  if len(line) > MAX_LINE:
    raise ValueError(f"request longer than {MAX_LINE} bytes: {line[:40]!r}...")
  return line


def state_fields(x: int, z: int, h: int, r: int, mag: int, held: int) -> str:
  """The positions part shared by DONE, STATUS and motion errors."""
  return f"x={x} z={z} h={h} r={r} mag={mag} held={held}"
