"""The console's message handling as a pure function: state + message -> new state, commands, replies.

``protocol.handle`` is checked on hand-built states: every well-formed
message gives the command one would write down, and every bad one gives one
``error`` reply, the very same state object and no command.
"""

from __future__ import annotations

import json

import pytest

from sats_jax.actions import ACTION_INDEX
from sats_jax.console import protocol as PR

TWO = PR.ConsoleState(robots=(
    PR.RobotView(mode=PR.MANUAL, dof=4, list_id=7, valid_rows=(0, 1, 3)),
    PR.RobotView(mode=PR.AUTONOMOUS, dof=3, list_id=-1, valid_rows=()),
), selected=0)


def test_hello_asks_for_the_state_and_changes_nothing():
  out = PR.handle(TWO, '{"type": "hello"}')
  assert out.state is TWO and out.commands == () and out.replies == () and out.wants_state


@pytest.mark.parametrize("message, command, selected", [
    ({"type": "act", "robot": 0, "action": "F"}, PR.Act(0, ACTION_INDEX["F"]), 0),
    ({"type": "act", "robot": 1, "action": "r"}, PR.Act(1, ACTION_INDEX["R"]), 1),   # lower case; takes over
    ({"type": "accept", "robot": 0, "row": 3}, PR.Accept(0, 3, 7), 0),
    ({"type": "accept", "robot": 0, "row": 1, "list": 7}, PR.Accept(0, 1, 7), 0),
    ({"type": "accept", "robot": 0, "row": 1, "list": 7, "steps": 3}, PR.Accept(0, 1, 7, 3), 0),   # its n*
    ({"type": "accept", "robot": 0, "row": 1, "steps": None}, PR.Accept(0, 1, 7, None), 0),       # to its drop
    ({"type": "interrupt", "robot": 1}, PR.Interrupt(1), 1),
    ({"type": "new_task", "robot": 1}, PR.NewTask(1), 1),
])
def test_well_formed_messages_give_their_command_and_select_the_robot(message, command, selected):
  out = PR.handle(TWO, json.dumps({**message, "id": "m1"}))
  assert out.commands == (command,)
  assert out.state.selected == selected and out.state.robots == TWO.robots
  assert out.replies == ({"type": "ack", "of": message["type"], "id": "m1", "robot": message["robot"]},)
  assert not out.wants_state


def test_select_changes_only_the_selection():
  out = PR.handle(TWO, {"type": "select", "robot": 1, "id": 3})
  assert out.commands == () and out.state == PR.ConsoleState(TWO.robots, selected=1)
  assert out.replies[0]["type"] == "ack" and out.replies[0]["id"] == 3
  assert TWO.selected == 0     # the input state is not touched


def test_interrupt_in_manual_control_is_acknowledged_without_a_command():
  out = PR.handle(TWO, {"type": "interrupt", "robot": 0})
  assert out.commands == ()
  assert out.replies[0]["type"] == "ack" and "not executing" in out.replies[0]["note"]


@pytest.mark.parametrize("message, says", [
    ("{not json", "not JSON"),
    ("[1, 2]", "JSON object"),
    ("3", "JSON object"),
    (b'{"type": "hello"}', "binary"),
    ("x" * (PR.MAX_MESSAGE_CHARS + 1), "longer than"),
    ({"robot": 0}, "unknown message type"),
    ({"type": "jump", "robot": 0}, "unknown message type"),
    ({"type": 5}, "unknown message type"),
    ({"type": "act", "robot": 0}, "needs action"),
    ({"type": "act", "action": "F"}, "needs robot"),
    ({"type": "act", "robot": 0, "action": "F", "speed": 2}, "no field speed"),
    ({"type": "act", "robot": 2, "action": "F"}, "out of range"),
    ({"type": "act", "robot": -1, "action": "F"}, "out of range"),
    ({"type": "act", "robot": True, "action": "F"}, "must be an integer"),
    ({"type": "act", "robot": "0", "action": "F"}, "must be an integer"),
    ({"type": "act", "robot": 0, "action": "X"}, "one of G F B L R D P N"),
    ({"type": "act", "robot": 0, "action": "FF"}, "one of G F B L R D P N"),
    ({"type": "act", "robot": 0, "action": 1}, "one of G F B L R D P N"),
    ({"type": "act", "robot": 1, "action": "P"}, "3 DoF"),
    ({"type": "accept", "robot": 1, "row": 0}, "interrupt it first"),
    ({"type": "accept", "robot": 0, "row": 2}, "rows are 0, 1, 3"),
    ({"type": "accept", "robot": 0, "row": 9}, "not a suggestion"),
    ({"type": "accept", "robot": 0, "row": True}, "not a suggestion"),
    ({"type": "accept", "robot": 0, "row": 0, "list": 6}, "no longer shown"),
    ({"type": "accept", "robot": 0, "row": 0, "list": "7"}, "list must be an integer"),
    ({"type": "accept", "robot": 0, "row": 0, "steps": 0}, "steps must be an integer >= 1"),
    ({"type": "accept", "robot": 0, "row": 0, "steps": "3"}, "steps must be an integer >= 1"),
    ({"type": "accept", "robot": 0, "row": 0, "steps": True}, "steps must be an integer >= 1"),
    ({"type": "select", "robot": 0, "id": ["x"]}, "id must be"),
    ({"type": "hello", "id": "x" * 65}, "id must be"),
])
def test_bad_messages_get_one_error_and_change_nothing(message, says):
  out = PR.handle(TWO, message if isinstance(message, (str, bytes)) else json.dumps(message))
  assert out.state is TWO and out.commands == () and not out.wants_state
  assert len(out.replies) == 1 and out.replies[0]["type"] == "error"
  assert says in out.replies[0]["message"], out.replies[0]["message"]


def test_an_error_echoes_a_valid_id():
  out = PR.handle(TWO, {"type": "act", "robot": 0, "action": "Q", "id": 42})
  assert out.replies == ({"type": "error", "message": out.replies[0]["message"], "id": 42},)


def test_accept_needs_a_shown_list():
  state = PR.ConsoleState(robots=(PR.RobotView(list_id=-1),))
  out = PR.handle(state, {"type": "accept", "robot": 0, "row": 0})
  assert out.state is state and "no suggestions" in out.replies[0]["message"]
