"""Tests of the assistant loop: fake predictors with known transitions, scripted and simulated operators.

The exact checks use ``FakeRobot`` (a still 8x8 scene, no MuJoCo) and
``RowsPredictor``, whose transitions are the same at every pixel: a branch in
FG state s moves to FG state a with ``rule(window)[j, s, a]``, so the
decoder's suggestions can be worked out on paper.  ``test_assist_model.py``
runs the loop with a real (tiny) model on the simulated crane.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from sats_jax.actions import ACTION_INDEX, FG_OFFSET, NUM_ACSS, NUM_ACTIONS, parse_actions
from sats_jax.assist import assistant as AS
from sats_jax.assist import mission as M
from sats_jax.assist import operators as O
from sats_jax.assist import predictor as PR
from sats_jax.assist.sim_robot import SimObservation
from sats_jax.robot import interface as I

G, F, B, L, R, D, P, N = (ACTION_INDEX[a] for a in "GFBLRDPN")


class FakeRobot:
  """A still scene: an 8x8 frame with a 2x2 FG object in the middle; records what it was told."""

  def __init__(self, size: int = 8, dof: int = 4):
    self.size, self.dof = size, dof
    self.done: list[int] = []
    self.resets = 0

  def _obs(self):
    seg = np.zeros((self.size, self.size), np.uint8)
    seg[3:5, 3:5] = 2
    frame = np.full((self.size, self.size, 3), 10 * (len(self.done) % 20), np.uint8)
    return SimObservation(frame=frame, state=None, seg=seg)

  def reset(self, **_):
    self.resets += 1
    return self._obs()

  def act(self, action, tau=1.0):
    self.done.append(int(action))
    return I.StepResult(self._obs(), int(action), False, False)

  def observe(self):
    return self._obs()

  def close(self):
    pass


class RowsPredictor:
  """Transitions built from ``rule(actions [c]) -> [L, 8, 8]`` FG-to-FG rows, shared by all pixels."""

  def __init__(self, rule, context=3, horizon=4, size=8):
    self.rule, self.context, self.horizon, self.image_size = rule, context, horizon, (size, size)
    self.batches: list[int] = []

  def predict(self, frames, actions, segs):
    PR.check_window_shapes(self, frames, actions, segs)
    self.batches.append(len(frames))
    h, w = self.image_size
    t = np.zeros((len(frames), self.horizon, h, w, NUM_ACSS, NUM_ACSS), np.float32)
    t[..., 0, 0] = t[..., 1, 1] = 1.0
    for b, window in enumerate(np.asarray(actions)):
      t[b, :, :, :, FG_OFFSET:, FG_OFFSET:] = np.asarray(self.rule(window), np.float32)[:, None, None]
    probs = jnp.zeros((len(frames), self.horizon, NUM_ACTIONS))
    return PR.Prediction(probs, jnp.asarray(t), PR.init_states_from(segs, np.asarray(actions)[:, -1]))


def persist(window, horizon=4):
  """Every branch repeats the last action: one suggestion, ``last * L``."""
  return np.broadcast_to(np.eye(NUM_ACTIONS)[window[-1]], (horizon, NUM_ACTIONS, NUM_ACTIONS))


def fixed(letters: str):
  """Every branch does ``letters[j]`` at step j: one suggestion, ``letters``."""
  steps = parse_actions(letters)
  return lambda window: np.stack([np.tile(np.eye(NUM_ACTIONS)[a], (NUM_ACTIONS, 1)) for a in steps])


def task(letters: str, name: str = "toy") -> O.Task:
  plan = np.array(parse_actions(letters), np.int32)
  return O.Task(name, plan, np.ones(len(plan), np.float32), "a", 0.0)


TOY = "G" + "R" * 6 + "F" * 6 + "D"


def test_toy_mission_reaches_the_car_worked_out_by_hand():
  # c = 3, L = 4, m = 3, the persistence predictor, plan G R6 F6 D (14 actions):
  # G R R by hand (window filling); RRRR agrees 4 >= 3: accepted; at F: RRRR agrees 0: F by hand;
  # FFFF agrees 4 (5 F left): accepted; plan F D: FFFF agrees 1 < 2: F by hand; D by hand.
  # Manual G R R F F D = 6, autonomous R4 F4 = 8 per task.
  robot = FakeRobot()
  assistant = AS.Assistant([robot], RowsPredictor(persist))
  result = M.run_mission(assistant, O.SimulatedOperator(O.VISUAL), [[task(TOY), task(TOY)]])
  assert result.car == pytest.approx(16 / 28)
  per = result.to_dict()["car_per_action"]
  assert per["G"] == 0.0 and per["D"] == 0.0 and per["R"] == pytest.approx(4 / 6) and per["F"] == pytest.approx(4 / 6)
  assert result.tasks_completed == 2 and result.accepted == 4 and result.wrong_autonomous == 0
  assert robot.done == parse_actions(TOY) * 2 and robot.resets == 2
  # The simulated clock: 3 manual steps of tau + latency, 4 autonomous of 1 s, ...
  manual_step = 1.0 + O.VISUAL.command_latency_s           # perception 0.8 s overlaps tau 1 s
  assert float(result.sim_time_s) == pytest.approx(2 * (6 * manual_step + 2 * O.VISUAL.command_latency_s + 8 * 1.0))


def test_scripted_operator_and_manual_baseline():
  script = {3: (0, 2), 7: (0, None)}        # at step 3 run 2 of RRRR; at step 7 all of RRRR (4 too many)
  assistant = AS.Assistant([FakeRobot()], RowsPredictor(persist))
  result = M.run_mission(assistant, O.ScriptedOperator(script), [[task(TOY)]])
  # Steps 0-2 manual G R R, 3-4 auto R R, 5-6 manual R R (R6 done), 7-10 auto R R R R: all four are
  # wrong; the operator undoes them with L L L L, then does F6 D by hand.
  assert result.autonomous[R] == 6 and result.wrong_autonomous == 4 and result.undo_commands == 4
  assert result.manual[L] == 4 and result.manual[F] == 6 and result.tasks_completed == 1
  assert result.car == pytest.approx(6 / (6 + 3 + 2 + 4 + 7))
  manual = M.run_mission(AS.Assistant([FakeRobot()], RowsPredictor(persist)), O.SimulatedOperator(O.MANUAL),
                         [[task(TOY)]])
  assert manual.car == 0.0 and manual.looks == 0 and manual.manual.sum() == 14
  assert float(manual.sim_time_s) == pytest.approx(14 * (1.0 + O.MANUAL.command_latency_s))


def _ready(assistant, letters="GRR", i=0):
  assistant.reset(i)
  for a in parse_actions(letters):
    assistant.command(i, a)


def test_the_assistants_options_are_one_config():
  config = AS.AssistConfig(k=3, stop_at_drop=False, eager=True)
  a = AS.Assistant([FakeRobot()], RowsPredictor(fixed("FDRR")), config)
  b = AS.Assistant([FakeRobot()], RowsPredictor(fixed("FDRR")), k=3, stop_at_drop=False, eager=True)
  assert a.config == b.config == config and a.decode_config == b.decode_config == config.decode_config()
  assert a.decode_config.k == 3 and a.decode_config.stop_at is None and a.eager
  assert AS.AssistConfig.of(config, k=4) == AS.AssistConfig(k=4, stop_at_drop=False, eager=True)   # options win
  assert AS.AssistConfig().decode_config().stop_at == AS.DROP
  with pytest.raises(ValueError, match="unknown assistant option.*kk.*AssistConfig has"):
    AS.Assistant([FakeRobot()], RowsPredictor(fixed("FDRR")), kk=3)


def test_accepting_runs_exactly_the_suggestion_up_to_its_drop():
  robot = FakeRobot()
  assistant = AS.Assistant([robot], RowsPredictor(fixed("FDRR")))
  _ready(assistant)
  assert assistant.window_full(0)
  shown = assistant.suggestions(0)
  assert shown.valid.sum() == 1 and float(shown.probs[0]) == pytest.approx(1.0)
  np.testing.assert_array_equal(shown.actions[0], parse_actions("FDDD"))  # stop_at_drop: the branch ends at D
  assert shown.letters(0) == "FD"                          # a drop ends the task
  paper = AS.Assistant([FakeRobot()], RowsPredictor(fixed("FDRR")), stop_at_drop=False)
  _ready(paper)
  np.testing.assert_array_equal(paper.suggestions(0).actions[0], parse_actions("FDRR"))
  assert paper.suggestions(0).letters(0) == "FD"
  np.testing.assert_array_equal(assistant.accept(0, 0), parse_actions("FD"))
  assert assistant.mode(0) == AS.AUTONOMOUS
  results = assistant.run_autonomous(0)
  assert [r.action for r in results] == parse_actions("FD") and robot.done == parse_actions("GRRFD")
  assert assistant.mode(0) == AS.MANUAL
  manual, auto = assistant.counts()
  assert manual.sum() == 3 and auto[F] == 1 and auto[D] == 1
  assert [e.source for e in assistant.events] == ["manual"] * 3 + ["autonomous"] * 2
  assert [e.suggestion for e in assistant.events[3:]] == [0, 0]
  # steps= keeps a prefix; on 3 DoF a turn ends the executable part.
  assistant2 = AS.Assistant([FakeRobot(dof=3)], RowsPredictor(fixed("FFPD")))
  _ready(assistant2)
  assert assistant2.suggestions(0).letters(0) == "FF"
  np.testing.assert_array_equal(assistant2.accept(0, 0, steps=1), [F])


def test_an_interruption_returns_control():
  robot = FakeRobot()
  assistant = AS.Assistant([robot], RowsPredictor(persist))
  _ready(assistant)
  assistant.suggestions(0)
  assistant.accept(0, 0)                                    # RRRR
  assistant.advance(0)
  np.testing.assert_array_equal(assistant.interrupt(0), [R, R, R])
  assert assistant.mode(0) == AS.MANUAL and len(assistant.queued(0)) == 0
  with pytest.raises(ValueError):
    assistant.advance(0)
  assert assistant.suggestions(0) is not None              # fresh suggestions after the stop
  assistant.accept(0, 0)
  assistant.command(0, F)                                   # taking over interrupts too
  assert assistant.mode(0) == AS.MANUAL and robot.done == parse_actions("GRRRF")
  manual, auto = assistant.counts()
  assert manual.sum() == 4 and auto.sum() == 1


def test_suggestions_wait_for_a_full_window_and_go_stale_after_each_step():
  assistant = AS.Assistant([FakeRobot()], RowsPredictor(persist))
  assistant.reset(0)
  for a in parse_actions("GR"):
    assistant.command(0, a)
    assert assistant.suggestions(0) is None
  assistant.command(0, R)
  with pytest.raises(ValueError, match="no current suggestions"):
    assistant.accept(0, 0)
  assert assistant.suggestions(0).step == 3
  assistant.command(0, F)
  with pytest.raises(ValueError, match="no current suggestions"):
    assistant.accept(0, 0)
  assert assistant.suggestions(0).letters(0) == "FFFF"
  assistant.reset(0)                                        # a new task: the window restarts
  assert not assistant.window_full(0) and assistant.suggestions(0) is None


def test_robots_are_predicted_together_in_one_fixed_size_batch():
  predictor = RowsPredictor(persist)
  assistant = AS.Assistant([FakeRobot() for _ in range(3)], predictor)
  for i in range(3):
    _ready(assistant, "GRR" if i != 1 else "GFF", i)
  assert assistant.suggestions(2) is not None
  assert predictor.batches == [3]                           # all three in one call
  assert assistant.suggestions(0).letters(0) == "RRRR" and assistant.suggestions(1).letters(0) == "FFFF"
  assert predictor.batches == [3]                           # nothing stale: no new call
  assistant.command(1, F)
  assistant.suggestions(1)
  assert predictor.batches == [3, 3]                        # one stale robot, still a batch of 3
  eager = AS.Assistant([FakeRobot()], RowsPredictor(persist), eager=True)
  _ready(eager)
  assert eager.predict_calls == 1                           # computed as soon as the window filled
  assert eager.suggestions(0) is not None and eager.predict_calls == 1


def test_decision_rule_by_hand():
  plan = parse_actions("RRRFFD")
  rows = [np.array(parse_actions(s)) for s in ("RRRR", "RRRFFD", "RRF", "FFFF")]
  valid = np.array([True, True, True, True])
  choice = O.choose(rows, valid, plan, O.VISUAL)
  assert (choice.index, choice.steps, choice.agreement) == (1, 6, 6)     # the longest agreement
  assert O.choose(rows, np.array([True, False, True, True]), plan, O.VISUAL).index == 0   # 3 beats 2; a tie keeps rank
  assert O.choose(rows[3:], valid[3:], plan, O.VISUAL) is None           # no agreement
  assert O.choose([np.array([D])], valid[:1], [D], O.VISUAL).steps == 1  # the last action: m shrinks to what is left
  assert O.agreement([R, R, F], [R, R, R]) == 2 and O.agreement([R], []) == 0

  late = O.choose(rows[:1], valid[:1], plan, O.TEXT_ONLY, rng=Draws([0.0, 0.0]))   # an error, late
  assert (late.steps, late.agreement) == (4, 3)                         # one step too many (within the row)
  early = O.choose(rows[:1], valid[:1], plan, O.TEXT_ONLY, rng=Draws([0.0, 0.9]))  # an error, early
  assert early.steps == 2
  assert O.choose(rows[:1], valid[:1], plan, O.TEXT_ONLY, rng=Draws([0.5])).steps == 3  # no error (p = 0.2)


class Draws:
  """A stand-in random generator whose ``uniform()`` returns the given values in turn."""

  def __init__(self, values):
    self.values = list(values)

  def uniform(self):
    return self.values.pop(0)


def test_intent_undoes_wrong_actions():
  intent = O.Intent([task("GRRD")])
  intent.start_next()
  assert intent.executed(G) and intent.executed(R)
  assert not intent.executed(F)                              # wrong: undo with B first
  assert intent.next_manual() == (B, 1.0, True)
  assert not intent.executed(L, noop=True)                   # a wrong no-op needs no undo
  assert intent.executed(B) and intent.executed(R) and not intent.task_done
  assert intent.executed(D) and intent.task_done and intent.completed == 1
  assert intent.start_next() is None


def test_multi_robot_operator_switches_while_robots_run():
  robots = [FakeRobot() for _ in range(2)]
  assistant = AS.Assistant(robots, RowsPredictor(persist))
  one = M.run_mission(AS.Assistant([FakeRobot()], RowsPredictor(persist)), O.SimulatedOperator(O.VISUAL),
                      [[task(TOY)] * 2])
  two = M.run_mission(assistant, O.SimulatedOperator(O.VISUAL), [[task(TOY)], [task(TOY)]])
  assert two.tasks_completed == 2 and two.car == pytest.approx(one.car)
  assert two.sim_time_s < one.sim_time_s                     # the second robot works while the first runs alone
  limited = M.run_mission(AS.Assistant([FakeRobot()], RowsPredictor(persist)), O.SimulatedOperator(O.VISUAL),
                          [[task(TOY)] * 5], time_limit_s=20.0)
  assert limited.tasks_completed == 1 and limited.sim_time_s <= 20.0


def test_mission_tasks_are_fresh_instances_of_the_types():
  from sats_jax.data import autopilot as AP
  from sats_jax.data import sequences as Q
  tasks = O.mission_tasks("gm", 25, seed=0)
  assert len(tasks) == 25 and len({t.name for t in tasks}) == 25
  types = {t.name for t in Q.SEQUENCE_TYPES["gm"]}
  assert {t.name.split("/")[0] for t in tasks} <= types
  train = {(i.key, tuple(i.tau)) for i in AP.plan_instances("gm", 2, seed=0)}   # tau noise tells instances apart
  assert not {(t.name, tuple(t.tau)) for t in tasks} & train
  assert [t.letters for t in O.mission_tasks("gm", 25, seed=0)] == [t.letters for t in tasks]


def test_mission_tasks_with_a_background_change_the_backdrop_only():
  tasks = O.mission_tasks("gm", 6, seed=2)
  unseen = O.mission_tasks("gm", 6, seed=2, background="e", yaw=7.0)
  assert [(t.name, t.letters) for t in unseen] == [(t.name, t.letters) for t in tasks]
  assert {t.background for t in unseen} == {"e"} and {t.yaw for t in unseen} == {7.0}
  assert {t.background for t in tasks} <= {"a", "b"}
  with pytest.raises(ValueError, match="background"):
    O.mission_tasks("gm", 2, background="z")


def test_pad_window_puts_no_action_and_the_first_frame_in_front():
  frames = np.arange(2 * 2 * 2 * 3, dtype=np.uint8).reshape(2, 2, 2, 3)
  padded_frames, padded_actions = PR.pad_window(frames, [G, R], context=4)
  np.testing.assert_array_equal(padded_actions, [PR.NO_ACTION, PR.NO_ACTION, G, R])
  np.testing.assert_array_equal(padded_frames, frames[[0, 0, 0, 1]])
  full_frames, full_actions = PR.pad_window(frames, [G, R], context=2)
  np.testing.assert_array_equal(full_actions, [G, R])
  with pytest.raises(ValueError, match="first frame"):
    PR.pad_window(frames[:0], [], context=4)
  cold_frames, cold_actions = PR.pad_window(None, [], context=3, first_frame=frames[1])
  np.testing.assert_array_equal(cold_actions, [PR.NO_ACTION] * 3)
  np.testing.assert_array_equal(cold_frames, frames[[1, 1, 1]])
  with pytest.raises(ValueError, match="0..1 steps"):
    PR.pad_window(frames, [G, R], context=1)
  state = np.asarray(PR.init_states_from(np.full((1, 1, 1), 2), [PR.NO_ACTION]))   # FG pixel, no action yet
  assert state[0, 0, 0].argmax() == FG_OFFSET + ACTION_INDEX["D"]                   # reads as START_ACTION


def test_warm_start_predictor_suggests_after_the_first_command():
  # c = 3, L = 4, m = 3, persistence predictor, plan G R5 F4 D (11 actions).
  # min_context = 1: G by hand; GGGG agrees 0: R by hand; RRRR (window [-1, G, R]) agrees 4:
  #   accepted; at F: F by hand; FFFF agrees 3 (F3 D left): accepted; D by hand -> 7 / 11.
  # min_context = c = 3: G R R by hand; RRRR agrees 3: accepted; F by hand; FFFF 3; D -> 6 / 11.
  plan = "G" + "R" * 5 + "F" * 4 + "D"
  cars = {}
  for min_context in (1, 3):
    predictor = RowsPredictor(persist)
    predictor.min_context = min_context
    windows = []
    real_predict = predictor.predict

    def spy(frames, actions, segs, real_predict=real_predict, windows=windows):
      windows.append(np.asarray(actions).copy())
      return real_predict(frames, actions, segs)

    predictor.predict = spy
    robot = FakeRobot()
    assistant = AS.Assistant([robot], predictor)
    result = M.run_mission(assistant, O.SimulatedOperator(O.VISUAL), [[task(plan)]])
    assert robot.done == parse_actions(plan) and result.tasks_completed == 1
    cars[min_context] = result.car
    if min_context == 1:
      np.testing.assert_array_equal(windows[0][0], [PR.NO_ACTION, PR.NO_ACTION, G])
      np.testing.assert_array_equal(windows[1][0], [PR.NO_ACTION, G, R])
  assert cars[1] == pytest.approx(7 / 11) and cars[3] == pytest.approx(6 / 11)


def test_cold_start_predictor_suggests_the_grip_from_the_first_frame():
  # c = 3, L = 4, m = 3, plan G R5 F4 D (11 actions); min_context = 0; the rule suggests GRRR for a window
  # with no step (every slot NO_ACTION), else persistence.  Step 0: GRRR agrees 4: accepted (G R R R run
  # autonomously); RRRR vs R R F..: 2 < 3: R by hand; 1: R by hand; 0: F by hand; FFFF vs FFFD agrees 3:
  # accepted; D by hand -> 7 / 11, and the grip is autonomous.
  plan = "G" + "R" * 5 + "F" * 4 + "D"
  cold = fixed("GRRR")
  predictor = RowsPredictor(lambda w: cold(w) if (np.asarray(w) == PR.NO_ACTION).all() else persist(w))
  predictor.min_context = 0
  robot = FakeRobot()
  assistant = AS.Assistant([robot], predictor)
  result = M.run_mission(assistant, O.SimulatedOperator(O.VISUAL), [[task(plan)]])
  assert robot.done == parse_actions(plan) and result.tasks_completed == 1
  assert result.car == pytest.approx(7 / 11)
  assert assistant.events[0].action == G and assistant.events[0].source == AS.AUTONOMOUS
  assert [e.source for e in assistant.events].count(AS.MANUAL) == 4
