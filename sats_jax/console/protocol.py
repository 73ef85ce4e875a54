"""The console's message protocol: what a browser may send, checked by one pure function.

Every message from a browser is one JSON object with a ``type`` and, for
everything that concerns a robot, its ``robot`` index; an optional ``id``
(a string or an integer) is echoed in the reply so a client can match them:

====================  ===========================================================
``{"type": ...}``      meaning
====================  ===========================================================
``hello``              send me the whole state (also sent on every connect)
``select``             the operator attends ``robot`` (its suggestions are shown)
``act``                a manual command: ``action`` is one of G F B L R D P N
``accept``             run suggestion ``row`` (0-based) of ``robot`` autonomously;
                       ``list`` (optional) is the id of the list the operator saw;
                       ``steps`` (optional, >= 1) runs only its first ``steps``
                       actions (the page sends the row's n*), absent or null:
                       all of them, to its drop
``interrupt``          stop ``robot``'s autonomous execution (a no-op in manual)
``new_task``           home ``robot`` and start a new task (the window restarts)
====================  ===========================================================

``handle(state, message)`` is the whole decision, and it is pure: it reads a
``ConsoleState`` (what the console shows: per robot its control mode, its
degrees of freedom and the id and valid rows of its current suggestion list)
and returns an ``Outcome``: the new state (only the selection changes here),
the ``Command`` values for the session to carry out, and the replies.  A bad
message (not JSON, not an object, an unknown type or field, a robot or row out
of range, an action the robot cannot do, a suggestion list that is no longer
shown) gets one ``error`` reply and changes nothing: the state is returned as
it was and no command is issued.  The session (``session.py``) runs the
commands through the assistant one at a time, so two browsers on one session
are serialised there.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, NamedTuple

from sats_jax.actions import ACTION_INDEX, ACTIONS

MANUAL, AUTONOMOUS = "manual", "autonomous"   # the assistant's control modes
MAX_MESSAGE_CHARS = 4096                      # a longer message is refused unread
TYPES = ("hello", "select", "act", "accept", "interrupt", "new_task")
_FIELDS = {                                   # per type: required fields, optional fields
    "hello": ((), ()),
    "select": (("robot",), ()),
    "act": (("robot", "action"), ()),
    "accept": (("robot", "row"), ("list", "steps")),
    "interrupt": (("robot",), ()),
    "new_task": (("robot",), ()),
}


@dataclasses.dataclass(frozen=True)
class RobotView:
  """What the protocol needs to know of one robot.

  Attributes:
    mode: ``MANUAL`` or ``AUTONOMOUS`` (the assistant's control mode).
    dof: 3 (no P/N) or 4.
    list_id: id of the suggestion list shown now, or -1 while there is none
      (too few steps observed yet, or being computed).
    valid_rows: the rows of that list that can be accepted.
  """
  mode: str = MANUAL
  dof: int = 4
  list_id: int = -1
  valid_rows: tuple[int, ...] = ()


@dataclasses.dataclass(frozen=True)
class ConsoleState:
  """The console as the protocol sees it: the robots and the one the operator attends."""
  robots: tuple[RobotView, ...]
  selected: int = 0


class Act(NamedTuple):
  robot: int
  action: int           # index into G F B L R D P N


class Accept(NamedTuple):
  robot: int
  row: int
  list_id: int
  steps: int | None = None   # run only the first ``steps`` actions (None: to the drop)


class Interrupt(NamedTuple):
  robot: int


class NewTask(NamedTuple):
  robot: int


Command = Act | Accept | Interrupt | NewTask


class Outcome(NamedTuple):
  """What one message leads to."""
  state: ConsoleState
  commands: tuple        # Command values, in order
  replies: tuple         # dicts for the sender (JSON-able)
  wants_state: bool      # the sender asked for the whole state (``hello``)


class MessageError(ValueError):
  """A message that breaks the protocol (the text is sent back to the client)."""


def error_reply(message: str, request_id=None) -> dict:
  """The ``error`` reply (``id`` only when the client gave one)."""
  reply = {"type": "error", "message": message}
  if request_id is not None:
    reply["id"] = request_id
  return reply


def ack_reply(kind: str, request_id=None, **fields) -> dict:
  """The ``ack`` reply to an accepted message."""
  reply = {"type": "ack", "of": kind, **fields}
  if request_id is not None:
    reply["id"] = request_id
  return reply


def parse(message) -> dict:
  """A raw message (JSON text or an already decoded object) -> the object.

  Raises:
    MessageError: too long, not JSON, or not a JSON object.
  """
  if isinstance(message, (bytes, bytearray)):
    raise MessageError("binary messages are not part of the protocol: send JSON text")
  if isinstance(message, str):
    if len(message) > MAX_MESSAGE_CHARS:
      raise MessageError(f"message longer than {MAX_MESSAGE_CHARS} characters")
    try:
      message = json.loads(message)
    except json.JSONDecodeError as e:
      raise MessageError(f"not JSON: {e.msg} at character {e.pos}") from e
  if not isinstance(message, dict):
    raise MessageError(f"a message is a JSON object with a \"type\", got {type(message).__name__}")
  return message


def _index(value: Any, name: str, size: int) -> int:
  if isinstance(value, bool) or not isinstance(value, int):
    raise MessageError(f"{name} must be an integer, got {value!r}")
  if not 0 <= value < size:
    raise MessageError(f"{name} {value} is out of range: 0..{size - 1}")
  return value


def _request_id(message: dict):
  request_id = message.get("id")
  if request_id is None or isinstance(request_id, str) and len(request_id) <= 64:
    return request_id
  if isinstance(request_id, int) and not isinstance(request_id, bool):
    return request_id
  raise MessageError("id must be a string of at most 64 characters or an integer")


def _check_fields(message: dict) -> str:
  kind = message.get("type")
  if not isinstance(kind, str) or kind not in _FIELDS:
    raise MessageError(f"unknown message type {kind!r}; the types are {', '.join(TYPES)}")
  required, optional = _FIELDS[kind]
  missing = [f for f in required if f not in message]
  if missing:
    raise MessageError(f"{kind} needs {', '.join(missing)}")
  extra = sorted(set(message) - set(required) - set(optional) - {"type", "id"})
  if extra:
    raise MessageError(f"{kind} takes no field {', '.join(extra)}")
  return kind


def _command(state: ConsoleState, kind: str, message: dict):
  """The command of a well-formed message, or MessageError when it cannot apply to ``state``."""
  robot = _index(message["robot"], "robot", len(state.robots))
  view = state.robots[robot]
  if kind == "select":
    return None
  if kind == "act":
    letter = message["action"]
    if not isinstance(letter, str) or letter.upper() not in ACTION_INDEX:
      raise MessageError(f"action must be one of {' '.join(ACTIONS)}, got {letter!r}")
    letter = letter.upper()
    if view.dof == 3 and letter in "PN":
      raise MessageError(f"robot {robot} has 3 DoF: it cannot do {letter}")
    return Act(robot, ACTION_INDEX[letter])
  if kind == "accept":
    if view.mode == AUTONOMOUS:
      raise MessageError(f"robot {robot} is executing a suggestion: interrupt it first")
    if view.list_id < 0:
      raise MessageError(f"robot {robot} shows no suggestions now")
    list_id = message.get("list")
    if list_id is not None:
      if isinstance(list_id, bool) or not isinstance(list_id, int):
        raise MessageError(f"list must be an integer, got {list_id!r}")
      if list_id != view.list_id:
        raise MessageError(f"suggestion list {list_id} of robot {robot} is no longer shown "
                           f"(the current one is {view.list_id})")
    row = message["row"]
    if isinstance(row, bool) or not isinstance(row, int) or row not in view.valid_rows:
      raise MessageError(f"row {row!r} is not a suggestion of robot {robot}; the rows are "
                         f"{', '.join(map(str, view.valid_rows)) or 'none'}")
    steps = message.get("steps")
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
      raise MessageError(f"steps must be an integer >= 1 (or absent: to the drop), got {steps!r}")
    return Accept(robot, row, view.list_id, steps)
  if kind == "interrupt":
    return Interrupt(robot) if view.mode == AUTONOMOUS else None
  return NewTask(robot)


def handle(state: ConsoleState, message) -> Outcome:
  """Decides what one client message does (pure: see the module docstring).

  Args:
    state: the console now.
    message: JSON text (or a decoded object) from a client.

  Returns:
    The ``Outcome``: on an error, ``state`` unchanged, no commands and one
    ``error`` reply; else the new state (a message about a robot selects it:
    the operator attends the robot it commands), the commands and an ``ack``.
  """
  request_id = None
  try:
    message = parse(message)
    request_id = _request_id(message)
    kind = _check_fields(message)
    if kind == "hello":
      return Outcome(state, (), (), True)
    command = _command(state, kind, message)
  except MessageError as e:
    return Outcome(state, (), (error_reply(str(e), request_id),), False)
  robot = message["robot"]
  new_state = dataclasses.replace(state, selected=robot)
  commands = () if command is None else (command,)
  note = {} if command is not None or kind == "select" else {"note": f"robot {robot} is not executing a suggestion"}
  return Outcome(new_state, commands, (ack_reply(kind, request_id, robot=robot, **note),), False)
