"""The console session and its server, on fake robots and a predictor whose suggestions are known.

``Crane`` is an 8x8 stand-in for a robot (a 2x2 object the moves push
around, a magnet that G and D switch) and ``PersistPredictor`` says every
branch repeats the last action, so after ``G R R`` the only suggestion is
``R R R R`` (as in ``test_assist.py``): the modes, the pacing, the tally and
the attention marks can be checked by hand.  The server tests run a real
``ConsoleServer`` on a free loopback port with aiohttp's WebSocket client:
bad messages, two browsers at once, a browser that comes back, and a stop in
the middle of an autonomous execution.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

from sats_jax import cli
from sats_jax.actions import ACTION_INDEX, FG_OFFSET, NUM_ACSS, NUM_ACTIONS
from sats_jax.assist import predictor as PRD
from sats_jax.assist.assistant import Assistant, ShownSuggestions, executable_actions
from sats_jax.assist.sim_robot import SimObservation
from sats_jax.console import launch
from sats_jax.console import protocol as PR
from sats_jax.console import views
from sats_jax.console.server import ConsoleServer
from sats_jax.console.session import NEEDS_ATTENTION, Session
from sats_jax.robot import interface as I

aiohttp = pytest.importorskip("aiohttp")
SIZE = 8
MOVES = {ACTION_INDEX["F"]: (-1, 0), ACTION_INDEX["B"]: (1, 0), ACTION_INDEX["L"]: (0, -1), ACTION_INDEX["R"]: (0, 1)}


class Crane:
  """A fake crane: the object sits under the magnet; moves push it, G and D switch the magnet."""

  dof = 4

  def __init__(self):
    self.done: list[int] = []
    self.row = self.col = 3
    self.held = self.closed = False
    self.fail_next = False

  def _obs(self):
    seg = np.zeros((SIZE, SIZE), np.uint8)
    seg[self.row:self.row + 2, self.col:self.col + 2] = 2
    frame = np.stack([seg * 100, np.full_like(seg, 40 + 10 * len(self.done) % 200), seg * 50], axis=-1)
    state = I.CraneState(x=self.col, z=self.row, hoist=0.0, yaw=0.0, magnet=self.held, held=self.held)
    return SimObservation(frame=frame.astype(np.uint8), state=state, seg=seg)

  def reset(self, **_):
    self.row = self.col = 3
    self.held = False
    return self._obs()

  def act(self, action, tau=1.0):
    if self.closed:
      raise I.RobotError("closed")
    if self.fail_next:
      self.fail_next = False
      raise I.RobotError("the link dropped")
    self.done.append(int(action))
    noop = False
    if action in MOVES:
      dr, dc = MOVES[action]
      self.row, self.col = int(np.clip(self.row + dr, 0, SIZE - 2)), int(np.clip(self.col + dc, 0, SIZE - 2))
    elif action == ACTION_INDEX["G"]:
      noop, self.held = self.held, True
    elif action == ACTION_INDEX["D"]:
      noop, self.held = not self.held, False
    return I.StepResult(self._obs(), int(action), False, noop)

  def observe(self):
    return self._obs()

  def close(self):
    self.closed = True


class PersistPredictor:
  """Every branch repeats the window's last action (shared FG rows; BG and RA stay put)."""

  context, horizon, image_size = 3, 4, (SIZE, SIZE)

  def predict(self, frames, actions, segs):
    PRD.check_window_shapes(self, frames, actions, segs)
    t = np.zeros((len(frames), self.horizon, SIZE, SIZE, NUM_ACSS, NUM_ACSS), np.float32)
    t[..., 0, 0] = t[..., 1, 1] = 1.0
    for b, window in enumerate(np.asarray(actions)):
      t[b, ..., FG_OFFSET:, FG_OFFSET + max(int(window[-1]), 0)] = 1.0
    probs = jnp.zeros((len(frames), self.horizon, NUM_ACTIONS))
    return PRD.Prediction(probs, jnp.asarray(t), PRD.init_states_from(segs, np.asarray(actions)[:, -1]))


class Clock:
  def __init__(self):
    self.now = 100.0

  def __call__(self):
    return self.now


def make_session(n=2, pace_s=1.0, clock=None):
  robots = [Crane() for _ in range(n)]
  session = Session(Assistant(robots, PersistPredictor()), pace_s=pace_s, clock=clock or Clock())
  session.start()
  return session, robots


def send(session, **message):
  handled = session.handle(json.dumps(message))
  session.refresh()
  return handled


def drive(session, robot, letters):
  for letter in letters:
    assert send(session, type="act", robot=robot, action=letter).replies[0]["type"] == "ack"


def test_manual_then_accept_then_paced_autonomous_execution_by_hand():
  clock = Clock()
  session, robots = make_session(clock=clock)
  snap = session.snapshot()
  assert [r["mode"] for r in snap["robots"]] == ["manual", NEEDS_ATTENTION] and snap["attention"] == 1
  drive(session, 0, "GR")
  assert session.snapshot()["robots"][0]["suggestions"] is None        # 2 of c = 3 steps seen
  drive(session, 0, "R")
  rows = session.snapshot()["robots"][0]["suggestions"]["rows"]
  assert [(r["row"], r["letters"], r["steps"]) for r in rows] == [(0, "RRRR", 4)]
  assert rows[0]["prob"] == pytest.approx(1.0) and rows[0]["colour"] == views.css_rgb(1.0)
  assert rows[0]["rank"] == 1 and rows[0]["prob_label"] == "p"
  # L = 4 and no D: all four steps run and are shown, numbered 1-4 with their letters and P(first m right) = 1,
  # so a plain accept hands all four over (n* = 4)
  assert rows[0]["columns"] == [{"step": j + 1, "letter": "R", "runs": True, "accept": True, "p": 1.0,
                                 "colour": views.css_rgb(1.0)} for j in range(4)]
  assert rows[0]["accept_steps"] == 4 and rows[0]["accept_prob"] == pytest.approx(1.0)
  assert rows[0]["step_probs"] == rows[0]["step_probs_raw"] == pytest.approx([1.0] * 4)
  assert rows[0]["handover"] == "accept #1 for 4 steps: P 1.00 that all 4 are yours" and rows[0]["confidence"] == 0.9
  assert rows[0]["strip"].startswith("data:image/png;base64,")
  assert session.snapshot()["robots"][0]["executing"] is None
  list_id = session.snapshot()["robots"][0]["suggestions"]["list"]
  assert send(session, type="accept", robot=0, row=0, list=list_id).replies[0]["type"] == "ack"
  snap = session.snapshot()["robots"][0]
  assert snap["mode"] == PR.AUTONOMOUS
  assert snap["executing"] == {"list": list_id, "row": 0, "rows": rows, "steps": 4}   # the accepted list, framed
  assert session.tick() and robots[0].done[-1] == ACTION_INDEX["R"] and len(robots[0].done) == 4
  assert not session.tick()                           # the next action waits pace_s
  clock.now += 0.5
  assert not session.tick()
  for n in (2, 3, 4):
    clock.now += 1.0
    assert session.tick()
    expected = {"done": n, "total": 4, "left": "R" * (4 - n)} if n < 4 else None
    assert session.snapshot()["robots"][0]["progress"] == expected
    assert (session.snapshot()["robots"][0]["executing"] is None) == (n == 4)
  snap = session.snapshot()
  assert snap["robots"][0]["mode"] == NEEDS_ATTENTION and snap["robots"][0]["progress"] is None
  assert robots[0].done == [ACTION_INDEX[a] for a in "GRRRRRR"]
  assert snap["tally"]["manual"] == 3 and snap["tally"]["autonomous"] == 4
  assert snap["tally"]["car"] == pytest.approx(4 / 7) and snap["tally"]["accepted"] == 1
  assert snap["attention"] == 1                        # robot 2 has waited longer than robot 1
  send(session, type="select", robot=1)
  assert session.snapshot()["attention"] == 0          # robot 1 waits now; robot 2 is attended


def test_an_accept_of_n_steps_runs_them_then_shows_a_fresh_list_and_logs_the_handover():
  clock = Clock()
  session, robots = make_session(clock=clock)
  drive(session, 0, "GRR")
  first = session.snapshot()["robots"][0]["suggestions"]["list"]
  assert send(session, type="accept", robot=0, row=0, list=first, steps=2).replies[0]["type"] == "ack"
  assert session.snapshot()["robots"][0]["executing"]["steps"] == 2
  assert session.snapshot()["log"][-1].endswith(
      "robot 1: accept #1 for 2 steps: P 1.00 that all 2 are yours (whole p=1.00) RR: autonomous")
  for _ in range(2):
    assert session.tick()
    clock.now += 1.0
  assert not session.tick() and len(robots[0].done) == 5          # G R R and the two handed over
  session.refresh()
  snap = session.snapshot()["robots"][0]
  assert snap["control"] == PR.MANUAL and snap["suggestions"]["list"] > first   # a fresh list, after the stop
  # the row's n* (4 here): the handover in ShownSuggestions.handover_text's words
  send(session, type="accept", robot=0, row=0, steps=snap["suggestions"]["rows"][0]["accept_steps"])
  assert session.snapshot()["log"][-1].endswith(
      "accept #1 for 4 steps: P 1.00 that all 4 are yours (whole p=1.00) RRRR: autonomous")
  assert session.snapshot()["robots"][0]["progress"]["total"] == 4


def test_interrupt_stops_between_actions_and_a_manual_command_takes_over():
  clock = Clock()
  session, robots = make_session(clock=clock)
  drive(session, 0, "GRR")
  send(session, type="accept", robot=0, row=0)
  session.tick()
  send(session, type="interrupt", robot=0)
  clock.now += 5
  assert not session.tick() and len(robots[0].done) == 4
  snap = session.snapshot()
  assert snap["robots"][0]["mode"] == "manual" and snap["tally"]["interrupts"] == 1
  send(session, type="accept", robot=0, row=0)
  drive(session, 0, "F")                               # taking over interrupts the execution
  clock.now += 5
  assert not session.tick() and robots[0].done[-1] == ACTION_INDEX["F"]
  assert session.snapshot()["tally"]["autonomous"] == 1


def test_bad_messages_and_stale_accepts_change_nothing():
  session, _ = make_session()
  drive(session, 0, "GRR")
  before = session.snapshot()
  stale = before["robots"][0]["suggestions"]["list"] - 1
  for message in ("nonsense", '{"type": "act", "robot": 5, "action": "R"}', '{"type": "fly", "robot": 0}',
                  json.dumps({"type": "accept", "robot": 0, "row": 0, "list": stale}),
                  json.dumps({"type": "accept", "robot": 0, "row": 4}),
                  json.dumps({"type": "select", "robot": 1, "extra": 1})):
    handled = session.handle(message)
    assert [r["type"] for r in handled.replies] == ["error"] and not handled.changed
  assert session.snapshot() == before


def test_a_drop_of_the_held_object_ends_the_task_and_homes_the_robot():
  session, robots = make_session(n=1)
  drive(session, 0, "D")                               # holding nothing: a no-op, no task
  assert session.snapshot()["tally"]["tasks_done"] == 0
  drive(session, 0, "GRFD")
  snap = session.snapshot()
  assert snap["tally"]["tasks_done"] == 1 and snap["robots"][0]["tasks_done"] == 1
  assert snap["robots"][0]["steps"] == 0 and (robots[0].row, robots[0].col) == (3, 3)


def test_a_robot_failure_is_an_error_reply_and_stops_its_execution():
  session, robots = make_session(n=1)
  drive(session, 0, "GRR")
  send(session, type="accept", robot=0, row=0)
  robots[0].fail_next = True
  session.tick()
  snap = session.snapshot()
  assert snap["robots"][0]["mode"] == NEEDS_ATTENTION and "the link dropped" in snap["robots"][0]["error"]
  robots[0].fail_next = True
  handled = session.handle(json.dumps({"type": "act", "robot": 0, "action": "R"}))
  assert handled.replies[0]["type"] == "error" and "the link dropped" in handled.replies[0]["message"]
  assert session.assistant.steps(0) == 3


def test_close_halts_autonomous_execution_and_closes_the_robots():
  clock = Clock()
  session, robots = make_session(clock=clock)
  drive(session, 0, "GRR")
  send(session, type="accept", robot=0, row=0)
  assert session.close() == [0] and session.close() == []
  assert all(r.closed for r in robots) and session.assistant.mode(0) == "manual"
  clock.now += 10
  assert not session.tick() and len(robots[0].done) == 3
  assert session.handle('{"type": "hello"}').replies[0]["type"] == "error"


# --- the server -------------------------------------------------------------------------------------


@pytest.fixture
def server():
  session, robots = make_session(n=2, pace_s=0.3, clock=None)
  srv = ConsoleServer(session, port=0, tick_s=0.02).start()
  yield srv, session, robots
  srv.stop()


async def _receive(ws, kind, predicate=lambda msg: True, timeout=10.0):
  while True:
    msg = json.loads((await asyncio.wait_for(ws.receive(), timeout)).data)
    if msg["type"] == kind and predicate(msg):
      return msg


def _state(srv):
  async def get():
    async with aiohttp.ClientSession() as http:
      async with http.get(srv.url + "state") as response:
        return await response.json()
  return asyncio.run(get())


def test_server_binds_loopback_and_serves_the_page(server):
  srv, _, _ = server
  assert srv.address[0] == "127.0.0.1"

  async def main():
    async with aiohttp.ClientSession() as http:
      async with http.get(srv.url) as page:
        assert page.status == 200 and "SATS operator console" in await page.text()
      async with http.get(srv.url + "static/console.js") as script:
        assert script.status == 200 and "WebSocket" in await script.text()
  asyncio.run(main())


def test_bad_messages_over_the_socket_get_errors_and_change_nothing(server):
  srv, _, robots = server
  before = _state(srv)

  async def main():
    async with aiohttp.ClientSession() as http:
      async with http.ws_connect(srv.url + "ws") as ws:
        await _receive(ws, "state")
        for bad in ("{", '{"type": "act", "robot": 0, "action": "Z", "id": 9}', '{"type": "accept", "robot": 0, '
                    '"row": 0}'):
          await ws.send_str(bad)
          assert (await _receive(ws, "error"))["message"]
        await ws.send_bytes(b"\x00\x01")
        assert "binary" in (await _receive(ws, "error"))["message"]
  asyncio.run(main())
  after = _state(srv)
  assert after["version"] == before["version"] and after["robots"] == before["robots"]
  assert all(r.done == [] for r in robots)


def test_two_browsers_are_serialised_and_a_returning_browser_sees_the_session(server):
  srv, session, robots = server

  async def browser(robot, letters):
    async with aiohttp.ClientSession() as http:
      async with http.ws_connect(srv.url + "ws") as ws:
        await _receive(ws, "state")
        for n, letter in enumerate(letters):
          await ws.send_json({"type": "act", "robot": robot, "action": letter, "id": n})
        for n in range(len(letters)):
          await _receive(ws, "ack", lambda msg, n=n: msg.get("id") == n)

  async def main():
    await asyncio.gather(browser(0, "GRRRFF"), browser(1, "GLLB"), browser(0, "BBL"))
  asyncio.run(main())
  assert len(robots[0].done) == 9 and len(robots[1].done) == 4
  assert session.assistant.steps(0) == 9 and int(session.assistant.counts()[0].sum()) == 13

  async def come_back():
    async with aiohttp.ClientSession() as http:
      async with http.ws_connect(srv.url + "ws") as ws:
        first = await _receive(ws, "state")
        await ws.send_json({"type": "hello"})
        again = await _receive(ws, "state")
        return first, again
  first, again = asyncio.run(come_back())
  assert first["tally"]["manual"] == 13 and [r["steps"] for r in first["robots"]] == [9, 4]
  assert first["robots"] == again["robots"] and first["robots"][0]["suggestions"] is not None


def test_stopping_the_server_halts_autonomous_execution(server):
  srv, session, robots = server
  session.pace_s = 30.0                                   # the second action would come much later

  async def main():
    async with aiohttp.ClientSession() as http:
      async with http.ws_connect(srv.url + "ws") as ws:
        for letter in "GRR":
          await ws.send_json({"type": "act", "robot": 0, "action": letter})
        snap = await _receive(ws, "state", lambda m: m["robots"][0]["suggestions"] is not None)
        await ws.send_json({"type": "accept", "robot": 0, "row": 0, "list": snap["robots"][0]["suggestions"]["list"]})
        await _receive(ws, "state", lambda m: m["robots"][0]["progress"] is not None and m["robots"][0]["progress"]["done"] == 1)
        srv.stop()
        closed = await asyncio.wait_for(ws.receive(), 10)
        while closed.type == aiohttp.WSMsgType.TEXT:        # states broadcast before the stop may still be queued
          closed = await asyncio.wait_for(ws.receive(), 10)
        assert closed.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING)
  asyncio.run(main())
  assert session.closed and all(r.closed for r in robots)
  assert session.assistant.mode(0) == "manual" and len(robots[0].done) == 4


# --- the command -----------------------------------------------------------------------------------


def test_cli_rejects_bad_input_before_loading_a_model(capsys, tmp_path):
  assert cli.main(["console", "--robot-link", "nowhere"]) == 2
  assert "HOST:PORT" in capsys.readouterr().err
  assert cli.main(["console", "--checkpoint", str(tmp_path / "none")]) == 2
  assert "config.json" in capsys.readouterr().err
  with pytest.raises(SystemExit):
    cli.main(["console", "--robots", "0"])
  assert launch.parse_link("[::1]:5005") == ("::1", 5005) and launch.is_loopback("127.0.0.1")
  assert not launch.is_loopback("0.0.0.0")


def test_the_assistants_options_travel_as_one_config_and_the_flags_replace_its_fields():
  from sats_jax.assist.assistant import AssistConfig  # pylint: disable=g-import-not-at-top
  session = launch.build_session(1, predictor=PersistPredictor(), warm_up=False, log=lambda text: None,
                                 assist=AssistConfig(k=3, confidence=0.7), confidence=0.8)
  try:
    assert session.assistant.config == AssistConfig(k=3, confidence=0.8)
  finally:
    session.close()
  with pytest.raises(ValueError, match="--coverage needs a calibrated model"):   # the config's coverage counts
    launch.build_session(1, predictor=PersistPredictor(), warm_up=False, log=lambda text: None,
                         assist=AssistConfig(coverage=0.9))


def test_a_console_on_the_robot_link_drives_the_emulator():
  from sats_jax.robot import controller as C  # pylint: disable=g-import-not-at-top
  from sats_jax.robot import emulator as EM  # pylint: disable=g-import-not-at-top
  with EM.Emulator(config=C.ControllerConfig(dof=4, time_scale=0.001), backend=EM.ToyWorld()) as emu:
    host, port = emu.address
    session = launch.build_session(links=[f"{host}:{port}"], predictor=PersistPredictor(), warm_up=False,
                                   log=lambda text: None)
    snap = session.snapshot()
    assert snap["robots"][0]["link"] == f"crane {host}:{port}" and snap["robots"][0]["frame"]
    assert session.assistant.observation(0).frame.shape == (SIZE, SIZE, 3)   # 48x64 fitted to the model
    for letter in "GRRR":
      send(session, type="act", robot=0, action=letter)
    snap = session.snapshot()
    assert snap["robots"][0]["steps"] == 4 and snap["robots"][0]["error"] is None
    assert session.assistant.observation(0).state.x == pytest.approx(3 * 0.025, abs=1e-3)
    assert session.close() == [] and not session.assistant.robots[0].robot.connected


def test_rows_show_the_probability_passed_and_mark_the_steps_not_run():
  actions = np.array([[ACTION_INDEX[a] for a in "GRDRRR"], [ACTION_INDEX[a] for a in "RRRRRR"]], np.int32)
  shown = ShownSuggestions(
      robot=0, step=0, actions=actions, probs=np.array([0.6, 0.3], np.float32), valid=np.array([True, True]),
      images=np.zeros((2, 6, SIZE, SIZE), np.float32), waypoints=np.full((2, 6, 2), 3.0, np.float32),
      action_probs=np.zeros((6, NUM_ACTIONS), np.float32), executable=tuple(executable_actions(a) for a in actions),
      frame=np.zeros((SIZE, SIZE, 3), np.uint8))
  rows = views.suggestion_rows(shown, probs=np.array([0.25, 0.125]), prob_label="p cal")
  assert [(r["rank"], r["prob"], r["prob_label"], r["letters"], r["steps"]) for r in rows] == [
      (1, 0.25, "p cal", "GRD", 3), (2, 0.125, "p cal", "RRRRRR", 6)]
  assert rows[0]["colour"] == views.css_rgb(0.25)
  # six columns (the longest run), numbered; the first row's steps after its D are shown but not run
  assert [c["step"] for c in rows[0]["columns"]] == [1, 2, 3, 4, 5, 6]
  assert "".join(c["letter"] for c in rows[0]["columns"]) == "GRDRRR"
  assert [c["runs"] for c in rows[0]["columns"]] == [True] * 3 + [False] * 3
  assert [r["plan"] for r in rows] == ["G R D", "R\u00d76"]     # what accepting runs, in runs of one letter
  with pytest.raises(ValueError, match="one per row"):
    views.suggestion_rows(shown, probs=np.array([0.5]))
  # without step probabilities a plain accept runs the whole row; nothing to fill the confidence cells with
  assert [(r["accept_steps"], r["accept_prob"], r["step_probs"], r["handover"]) for r in rows] == [
      (3, None, None, None), (6, None, None, None)]
  assert all(c["p"] is None and c["accept"] == c["runs"] for c in rows[0]["columns"])
  assert views.handover(shown, 0, 3) == "accept #1 to its drop, 3 steps"            # the log's words, then

  # with them: n* (theta 0.9) is 2 of row 0's 3 steps and 0 of row 1's 6
  steps = np.zeros((2, 6))
  steps[0, :3], steps[1] = [0.97, 0.92, 0.4], [0.8, 0.7, 0.6, 0.5, 0.4, 0.3]
  shown = dataclasses.replace(shown, step_probs=steps, step_probs_raw=steps / 2, accept_steps=np.array([2, 0]),
                              confidence=0.9, calibrated=True, probs_raw=np.array([0.5, 0.2]))
  rows = views.suggestion_rows(shown)
  assert [(r["accept_steps"], r["steps"]) for r in rows] == [(2, 3), (0, 6)]
  assert rows[0]["accept_prob"] == pytest.approx(0.92) and rows[1]["accept_prob"] is None
  assert rows[0]["accept_colour"] == views.css_rgb(0.92) and rows[1]["accept_colour"] == views.css_rgb(0.0)
  assert rows[0]["step_probs"] == pytest.approx([0.97, 0.92, 0.4])             # the executable steps only
  assert rows[0]["step_probs_raw"] == pytest.approx([0.485, 0.46, 0.2])
  assert [(c["accept"], c["runs"], c["p"]) for c in rows[0]["columns"]] == [
      (True, True, 0.97), (True, True, 0.92), (False, True, 0.4)] + [(False, False, None)] * 3
  assert rows[0]["handover"] == "accept #1 for 2 steps: P 0.92 that all 2 are yours"
  assert rows[1]["handover"] == "#2: no step reaches P 0.9"
  assert views.handover(shown, 0, 3) == "accept #1 to its drop, 3 steps: P 0.40 that all 3 are yours"
  assert views.handover(shown, 1, 1) == "accept #2 for 1 step: P 0.80 that it is yours"
