"""Tests of the calibration of the suggestion probabilities: the events, the map, the conformal list, the storage.

Synthetic looks with a known truth make the checks exact or statistical with
fixed seeds; the assistant's use of a calibration runs on the fake robot and
the shared-rows predictor of ``test_assist.py``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil

import numpy as np
import pytest

from sats_jax.actions import ACTION_INDEX, NUM_ACTIONS
from sats_jax.assist import assistant as AS
from sats_jax.assist import bundle as BU
from sats_jax.assist import calibration as CAL
from sats_jax.assist import evaluate as E
from sats_jax.assist import operators as O
from test_assist import FakeRobot, RowsPredictor

G, F, B, L, R, D = (ACTION_INDEX[a] for a in "GFBLRD")


def synthetic_steps(rng, n: int, k: int = 5, length: int = 12):
  """Rows of raw P(first m right) whose truth is P = raw ** (0.25 + m / 4): the same raw p means more at small m
  (nested events: a row is right for its first T actions, P(T >= m) the true curve), all steps counted."""
  forks = rng.uniform(0.55, 1.0, (n, k, length))
  raw = np.cumprod(forks, -1)
  m = np.arange(1, length + 1)
  true = np.minimum.accumulate(raw ** (0.25 + m / 4), axis=-1)
  right_for = (rng.uniform(size=(n, k, 1)) < true).sum(-1, keepdims=True)
  return raw, m <= right_for, np.ones(raw.shape, bool)


def synthetic_looks(rng, n: int, k: int = 5) -> CAL.Looks:
  """Looks whose raw p under-states the truth: a row comes true with probability sqrt(p / mass) * 0.9 (< 1)."""
  raw = np.sort(rng.dirichlet(np.ones(k + 3), n)[:, :k] * rng.uniform(0.1, 0.6, (n, 1)), -1)[:, ::-1]
  share = raw / raw.sum(-1, keepdims=True)
  true_p = 0.9 * share                                   # the rows' chances sum to 0.9: one at most comes true
  pick = np.array([rng.choice(k + 1, p=np.r_[row, 1 - row.sum()]) for row in true_p])
  whole = np.arange(k)[None, :] == pick[:, None]
  prefix = whole | (rng.uniform(size=(n, k)) < 0.3)
  steps_raw, steps, counted = synthetic_steps(rng, n, k)
  return CAL.Looks(whole_raw=raw, prefix_raw=np.minimum(raw * 3, 1), valid=np.ones((n, k), bool), whole=whole,
                   prefix=prefix, steps_raw=steps_raw, steps=steps, steps_valid=counted)


def test_outcomes_by_hand():
  ex = [np.array([F, F, D]), np.array([F, R]), np.array([F, F, F, F]), np.zeros(0, np.int32)]
  valid = np.array([True, True, True, False])
  whole, prefix = CAL.outcomes(ex, valid, np.array([F, F, D, G]), m=3)
  np.testing.assert_array_equal(whole, [True, False, False, False])
  np.testing.assert_array_equal(prefix, [True, False, False, False])   # FFF is not FFD
  whole, prefix = CAL.outcomes(ex, valid, np.array([F, F, F, L]), m=3)
  np.testing.assert_array_equal(whole, [False, False, False, False])
  np.testing.assert_array_equal(prefix, [False, False, True, False])
  whole, prefix = CAL.outcomes(ex, valid, np.array([F, R, R]), m=3)   # a 2-action row: its prefix is both
  np.testing.assert_array_equal(whole, [False, True, False, False])
  np.testing.assert_array_equal(prefix, [False, True, False, False])


def test_the_map_is_monotone_and_keeps_the_ranking():
  looks = synthetic_looks(np.random.default_rng(0), 800)
  calibration = CAL.fit(looks, "gm")
  grid = np.geomspace(1e-6, 1.0, 400)
  for event in CAL.EVENTS:
    for mass in (0.05, 0.3, 1.0):
      out = calibration.maps[event](grid, mass)
      assert np.all(np.diff(out) >= 0) and out.min() >= 0 and out.max() <= 1
  whole, _ = calibration.apply(looks.whole_raw, looks.prefix_raw, looks.valid)
  assert np.all(np.diff(whole, axis=-1) <= 1e-12)          # each list stays in the decoder's order
  assert calibration.maps["whole"].weights[0] > 0


def test_the_map_calibrates_held_out_looks():
  rng = np.random.default_rng(1)
  calibration = CAL.fit(synthetic_looks(rng, 3000), "gm")
  held = synthetic_looks(rng, 3000)
  report = CAL.event_report(calibration, held, "whole")
  assert report["ece_raw"] > 0.1 and report["ece"] < 0.03
  assert report["brier"] < report["brier_raw"] and report["n"] == 15000
  assert sum(report["top1_histogram"]) == 3000 and max(report["top1_histogram"]) < 3000 * 0.7   # spread


def test_step_outcomes_by_hand():
  ex = [np.array([F, F, D]), np.array([F, R]), np.zeros(0, np.int32)]
  came_true, counted = CAL.step_outcomes(ex, 4, np.array([F, F, D, G]))
  np.testing.assert_array_equal(came_true, [[1, 1, 1, 0], [1, 0, 0, 0], [0, 0, 0, 0]])
  np.testing.assert_array_equal(counted, [[1, 1, 1, 0], [1, 1, 0, 0], [0, 0, 0, 0]])
  came_true, _ = CAL.step_outcomes(ex, 4, np.array([F]))      # a plan shorter than the row: past it, wrong
  np.testing.assert_array_equal(came_true[:2], [[1, 0, 0, 0], [1, 0, 0, 0]])


def test_the_steps_map_is_monotone_in_p_and_along_the_row():
  calibration = CAL.fit(synthetic_looks(np.random.default_rng(5), 1500), "gm")
  grid = np.geomspace(1e-6, 1.0, 300)
  for m in (1, 2, 3, 4, 8, 9, 20, 25):
    out = calibration.step_map.pointwise(grid, m)
    assert np.all(np.diff(out) >= 0) and out.min() >= 0 and out.max() <= 1
  rows = np.cumprod(np.random.default_rng(6).uniform(0.5, 1.0, (50, 5, 12)), -1)
  rows[:, :, 9:] = 0.0                                      # past the rows' ends
  shown = calibration.step_map(rows)
  assert np.all(np.diff(shown, axis=-1) <= 0) and np.all(shown[:, :, 9:] == 0)


def test_the_steps_map_calibrates_held_out_looks_per_bucket(monkeypatch):
  """The truth's curve changes with m: one map of log p for every m does not fit it, one per m does."""
  rng = np.random.default_rng(7)
  fit_looks, held = synthetic_looks(rng, 2000), synthetic_looks(rng, 2000)
  calibration = CAL.fit(fit_looks, "gm")
  report = CAL.steps_report(calibration, held)
  assert report["ece_raw"] > 0.05 and report["ece"] < 0.02 and report["brier"] < report["brier_raw"]
  assert set(report["buckets"]) == {"1-3", "4-8", "9-20"}
  for bucket in report["buckets"].values():
    assert bucket["ece"] < 0.03 and bucket["n"] > 0
  assert {"ece_raw", "ece", "brier_raw", "brier", "sharpness", "n"} <= set(report)
  monkeypatch.setattr(CAL, "STEP_MAPS", 1)                 # one map for every m
  one = CAL.fit_step_map(fit_looks.steps_raw, fit_looks.steps, fit_looks.steps_valid)
  pooled = CAL.steps_report(dataclasses.replace(calibration, step_map=one), held)
  assert max(b["ece"] for b in pooled["buckets"].values()) > 0.03    # where each of the per-m maps is below


def test_the_handover_by_hand():
  """Rows' n* at 0.9 under an identity map at the raw values used, and whether their first n* came true."""
  ps = (0.5, 0.92, 0.95)
  steps_map = CAL.StepMap((tuple(math.log(p) for p in ps),) * CAL.STEP_MAPS, (ps,) * CAL.STEP_MAPS)
  calibration = dataclasses.replace(_hand_calibration(), step_map=steps_map)
  raw = np.array([[[0.95, 0.92, 0.5], [0.95, 0.5, 0.5]], [[0.5, 0.5, 0.5], [0.95, 0.95, 0.95]]])
  truth = np.array([[[1, 1, 0], [0, 0, 0]], [[1, 0, 0], [1, 1, 1]]], bool)
  counted = np.ones(raw.shape, bool)
  counted[1, 1] = False                                   # an invalid row counts nowhere
  looks = CAL.Looks(whole_raw=raw[..., -1], prefix_raw=raw[..., -1], valid=counted[..., 0], whole=truth[..., -1],
                    prefix=truth[..., -1], steps_raw=raw, steps=truth, steps_valid=counted)
  h = CAL.handover_report(calibration, looks, 0.9)
  assert (h["rows"], h["handed_over"], h["mean_accept_steps"], h["right"], h["looks_with_handover"]) == (
      3, pytest.approx(2 / 3), 1.5, 0.5, 0.5)
  assert CAL.handover_report(calibration, looks, 0.94)["mean_accept_steps"] == 1.0


def test_a_calibrated_handover_is_right_as_often_as_it_says():
  rng = np.random.default_rng(11)
  fit_looks, held = synthetic_looks(rng, 2000), synthetic_looks(rng, 2000)
  h = CAL.steps_report(CAL.fit(fit_looks, "gm"), held, confidence=0.9)["handover"]
  assert h["handed_over"] > 0.2 and h["right"] >= 0.87


def test_accept_steps_by_hand():
  steps = np.array([[0.99, 0.95, 0.93, 0.85, 0.0], [0.95, 0.90, 0.90, 0.90, 0.89], [0.8, 0.7, 0.0, 0.0, 0.0],
                    [0.0, 0.0, 0.0, 0.0, 0.0]])
  np.testing.assert_array_equal(CAL.accept_steps(steps, 0.9), [3, 4, 0, 0])
  np.testing.assert_array_equal(CAL.accept_steps(steps, 0.5), [4, 5, 2, 0])
  np.testing.assert_array_equal(CAL.accept_steps(steps, 0.0), [4, 5, 2, 0])   # never past a row's end
  np.testing.assert_array_equal(CAL.accept_steps(steps, 1.0), [0, 0, 0, 0])
  np.testing.assert_array_equal(CAL.executable_steps(steps[:2], [np.zeros(2), np.zeros(5)])[0], [0.99, 0.95, 0, 0, 0])
  with pytest.raises(ValueError, match="confidence"):
    CAL.check_confidence(1.2)


def test_conformal_threshold_by_hand():
  scores = np.array([-1.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9])   # n = 10
  assert CAL.conformal_threshold(scores, 0.8) == 0.1     # floor(11 * 0.2) = 2nd smallest
  assert CAL.conformal_threshold(scores, 0.5) == 0.4     # floor(11 * 0.5) = 5th smallest
  assert CAL.conformal_threshold(scores, 0.9) == -math.inf   # 1st smallest: a look the list missed
  assert CAL.conformal_threshold(scores[1:], 0.95) == -math.inf   # floor(10 * .05) = 0: too few looks
  with pytest.raises(ValueError, match="coverage"):
    CAL.conformal_threshold(scores, 1.0)
  shown = CAL.listed(np.array([[0.6, 0.3, 0.1], [0.05, 0.01, 0.0]]), np.array([[1, 1, 1], [1, 1, 0]], bool), 0.25)
  np.testing.assert_array_equal(shown, [[True, True, False], [True, False, False]])   # always the top row


@pytest.mark.parametrize("level", CAL.LEVELS)
def test_the_conformal_list_meets_its_coverage_on_held_out_looks(level):
  rng = np.random.default_rng(2)
  fit_looks, held = synthetic_looks(rng, 2000), synthetic_looks(rng, 4000)
  calibration = CAL.fit(fit_looks, "gm")
  whole, _ = calibration.apply(held.whole_raw, held.prefix_raw, held.valid)
  report = CAL.coverage_report(whole, held.valid, held.whole, calibration.threshold(level))
  cap = held.whole.any(-1).mean()                        # about 0.9: the list misses the truth 1 time in 10
  if report["reachable"]:
    assert abs(report["empirical"] - level) <= 0.02 and report["mean_length"] < 5
  else:
    assert level > calibration.coverage_cap() - 0.02 and report["empirical"] == pytest.approx(cap)


def test_fitted_on_training_seeds_only(monkeypatch):
  seen = []

  def fake_collect(predictor, dataset, episodes, seed, k=5, **_):
    seen.append(seed)
    return synthetic_looks(np.random.default_rng(seed), 200), {"fork_at": "segment", "stop_at_drop": True,
                                                               "distinct_steps": 3, "operator": {"name": "visual"}}

  monkeypatch.setattr(E, "collect_looks", fake_collect)
  with pytest.raises(ValueError, match="training seeds only"):
    E.fit_calibration(None, "gm", 3, seed=0)
  calibration = E.fit_calibration(None, "gm", 3, seed=CAL.TRAINING_SEED_BASE + 4)
  assert seen == [CAL.TRAINING_SEED_BASE + 4] and calibration.seeds == (CAL.TRAINING_SEED_BASE + 4,)
  for seed in (CAL.TRAINING_SEED_BASE + 4, CAL.TRAINING_SEED_BASE + 99):
    with pytest.raises(ValueError, match="training seed"):
      E.evaluate_calibration(None, calibration, "gm", 3, seed)
  record = E.evaluate_calibration(None, calibration, "gm", 3, 7)
  assert seen[-1] == 7 and set(record["events"]) == set(CAL.ALL_EVENTS)
  for event in CAL.ALL_EVENTS:
    assert {"ece_raw", "ece", "brier_raw", "brier", "sharpness", "n"} <= set(record["events"][event])
  assert set(record["coverage"]) == {"0.8", "0.9", "0.95"}


def uncalibrated_copy(tmp_path):
  """The shipped gm bundle, copied without the calibration it ships with."""
  return shutil.copytree(BU.bundled_for("gm"), tmp_path / "gm_small", ignore=shutil.ignore_patterns(CAL.CALIBRATION_FILE))


def test_round_trips_with_the_bundle(tmp_path):
  bundle = uncalibrated_copy(tmp_path)
  assert CAL.load_calibration(bundle, "gm") is None
  sha = CAL.params_sha256(bundle)
  looks = synthetic_looks(np.random.default_rng(3), 300)
  calibration = CAL.fit(looks, "gm", {"seeds": [CAL.TRAINING_SEED_BASE], "params_sha256": sha})
  path = CAL.save_calibration(bundle, calibration, {"command": "test"})
  CAL.save_calibration(bundle, CAL.fit(looks, "real", {"params_sha256": sha}))   # a second dataset beside it
  assert path == bundle / CAL.CALIBRATION_FILE and sorted(json.loads(path.read_text())["datasets"]) == ["gm", "real"]
  loaded = CAL.load_calibration(bundle, "gm")
  for a, b in zip(loaded.apply(looks.whole_raw, looks.prefix_raw, looks.valid),
                  calibration.apply(looks.whole_raw, looks.prefix_raw, looks.valid)):
    np.testing.assert_allclose(a, b, atol=1e-9)
  assert loaded.threshold(0.8) == pytest.approx(calibration.threshold(0.8), abs=1e-6)
  assert loaded.seeds == (CAL.TRAINING_SEED_BASE,) and loaded.info["command"] == "test"
  assert CAL.load_calibration(bundle, "wb") is None
  record = json.loads(path.read_text())
  record["datasets"]["gm"]["params_sha256"] = "0" * 64            # fitted on other params
  path.write_text(json.dumps(record))
  with pytest.raises(CAL.CalibrationError, match="other params"):
    CAL.load_calibration(bundle, "gm")
  path.write_text("{")
  with pytest.raises(CAL.CalibrationError, match="unreadable"):
    CAL.load_calibration(bundle, "gm")


def _fork_f_or_r(window, horizon=4):
  """Step 0 forks F .6 / R .4 from any state; then every branch repeats its action: FFFF .6, RRRR .4."""
  rows = np.tile(np.eye(NUM_ACTIONS), (horizon, 1, 1))
  rows[0] = 0
  rows[0][:, F], rows[0][:, R] = 0.6, 0.4
  return rows


def _hand_calibration() -> CAL.Calibration:
  """.4 -> .2, .6 -> .9 for both events; 19 fitting looks whose truth had p .9 (coverage 0.9: t = .9)."""
  m = CAL.EventMap((1.0, 0.0), (math.log(0.4), math.log(0.6)), (0.2, 0.9))
  steps = CAL.StepMap(((math.log(0.4), math.log(0.6)),) * CAL.STEP_MAPS, ((0.2, 0.9),) * CAL.STEP_MAPS)
  return CAL.Calibration("gm", {"whole": m, "prefix": m}, {e: np.full(19, 0.9) for e in CAL.EVENTS}, {}, steps)


def test_the_assistant_shows_calibrated_probabilities_and_the_conformal_list():
  predictor = RowsPredictor(_fork_f_or_r)
  raw = AS.Assistant([FakeRobot()], predictor, k=3, stop_at_drop=False)
  raw.reset(0)
  for a in (G, F, F):
    raw.command(0, a)
  plain = raw.suggestions(0)
  np.testing.assert_allclose(plain.probs[:2], [0.6, 0.4], rtol=1e-6)
  assert not plain.calibrated
  shown_by = {}
  for coverage in (None, 0.9):
    a = AS.Assistant([FakeRobot()], predictor, k=3, stop_at_drop=False, calibration=_hand_calibration(),
                     coverage=coverage)
    a.reset(0)
    for action in (G, F, F):
      a.command(0, action)
    shown_by[coverage] = a.suggestions(0)
  full, cut = shown_by[None], shown_by[0.9]
  np.testing.assert_allclose(full.probs[:2], [0.9, 0.2], rtol=1e-6)
  np.testing.assert_allclose(full.probs_raw[:2], [0.6, 0.4], rtol=1e-6)
  np.testing.assert_allclose(full.prefix_probs_raw[:2], [0.6, 0.4], rtol=1e-6)
  np.testing.assert_allclose(full.step_probs_raw[:2], [[0.6] * 4, [0.4] * 4], rtol=1e-6)
  np.testing.assert_allclose(full.step_probs[:2], [[0.9] * 4, [0.2] * 4], rtol=1e-6)
  np.testing.assert_array_equal(full.accept_steps[:2], [4, 0])          # theta 0.9: all of FFFF, nothing of RRRR
  assert full.handover_text(0) == "accept #1 for 4 steps: P 0.90 that all 4 are yours"
  assert full.accept_prob(0) == pytest.approx(0.9) and full.accept_prob(1) == 0.0
  assert full.calibrated and list(full.valid[:2]) == [True, True]
  assert list(cut.valid) == [True, False, False] and len(cut.executable[1]) == 0 and cut.coverage == 0.9
  assert cut.probs_raw[1] == pytest.approx(0.4) and cut.probs[1] == 0
  with pytest.raises(ValueError, match="calibration"):
    AS.Assistant([FakeRobot()], predictor, coverage=0.9)


def test_the_trusting_rule_by_hand():
  ex = [np.array([F, F, F, F, D]), np.array([R, R, R, R, D]), np.array([R, D])]
  valid = np.array([True, True, True])
  choice = O.trust(ex, np.array([3, 4, 0]), valid, np.array([F, F, R, R, D]), match_steps=3)
  assert choice == O.Choice(1, 4, 0)                      # the longest n*, run for n* steps, unchecked
  assert O.trust(ex, np.array([4, 4, 0]), valid, np.array([F, F]), match_steps=3) == O.Choice(0, 4, 2)   # tie: rank
  assert O.trust(ex, np.array([2, 2, 1]), valid, np.array([F, F, D]), match_steps=3) is None   # too short to click
  assert O.trust(ex, np.array([2, 0, 2]), valid, np.array([R, D]), match_steps=3) == O.Choice(2, 2, 2)   # whole row
  assert O.trust(ex, np.array([4, 4, 2]), valid, np.array([F, F, D]), match_steps=3, correcting=True) is None
  assert O.trust(ex, np.array([4, 4, 2]), np.array([False, False, True]), np.array([R, D]), match_steps=3) == \
      O.Choice(2, 2, 2)
  assert O.operator_config("trusting", trust_theta=0.3).trust_theta == 0.3
  with pytest.raises(ValueError, match="theta"):
    O.operator_config("trusting", trust_theta=1.5)


def test_cli_fits_then_evaluates_held_out_and_refuses_training_seeds(tmp_path, capsys):
  from sats_jax import cli  # pylint: disable=g-import-not-at-top
  bundle = uncalibrated_copy(tmp_path)
  base = ["evaluate", "calibration", "--dataset", "gm", "--checkpoint", str(bundle), "--episodes", "2"]
  assert cli.main(base + ["--seed", "3", "--fit"]) == 2                      # a held-out seed cannot fit
  assert "training seeds only" in capsys.readouterr().err and CAL.load_calibration(bundle, "gm") is None
  assert cli.main(base + ["--fit"]) == 0
  stored = json.loads((bundle / CAL.CALIBRATION_FILE).read_text())["datasets"]["gm"]
  assert stored["seeds"] == [CAL.TRAINING_SEED_BASE] and stored["command"] and stored["params_sha256"]
  assert cli.main(base + ["--seed", str(CAL.TRAINING_SEED_BASE)]) == 2     # never evaluated on its own seed
  out = tmp_path / "cal.json"
  assert cli.main(base + ["--seed", "1", "--coverage", "0.7", "--confidence", "0.8", "--json", str(out)]) == 0
  record = json.loads(out.read_text())
  assert record["events"]["steps"]["handover"]["confidence"] == 0.8
  assert "hand-over at 0.8:" in capsys.readouterr().out
  for event in CAL.ALL_EVENTS:
    assert {"ece_raw", "ece", "brier_raw", "brier", "sharpness", "n"} <= set(record["events"][event])
  assert set(record["events"]["steps"]["buckets"]) == {"1-3", "4-8", "9-20"}
  assert set(record["coverage"]) == {"0.7", "0.8", "0.9", "0.95"} and record["checkpoint"] == str(bundle)
  car = ["evaluate", "car", "--dataset", "gm", "--checkpoint", str(bundle), "--episodes", "1"]
  assert cli.main(car + ["--operator", "trusting", "--theta", "0.4", "--coverage", "0.8", "--json", str(out)]) == 0
  record = json.loads(out.read_text())
  assert record["operator"]["trust_theta"] == 0.4 and record["calibrated"] and record["coverage"] == 0.8
  assert cli.main(car + ["--theta", "0.4"]) == 2                            # --theta is the trusting operator's


def test_a_calibration_is_used_only_on_lists_of_its_length():
  calibration = CAL.fit(synthetic_looks(np.random.default_rng(4), 100), "gm", {"k": 5})
  with pytest.raises(ValueError, match="top-5"):
    CAL.shown_probabilities(calibration, np.ones((3,)), np.ones((3,)), np.ones((3,), bool))
  with pytest.raises(ValueError, match="top-5"):
    AS.Assistant([FakeRobot()], RowsPredictor(_fork_f_or_r), k=3, calibration=calibration)
  probs, _, valid = CAL.shown_probabilities(calibration, np.full(5, 0.1), np.full(5, 0.2), np.ones(5, bool), 0.8)
  assert valid[0] and probs.shape == (5,)


def test_a_look_knows_its_situation_only_when_its_plan_is_the_rest_of_its_task():
  task = O.Task(name="a0/3", actions=np.array([G, F, F, D], np.int32), tau=np.ones(4, np.float32), background="a",
                yaw=0.0)
  assert E._situation(task, np.array([F, D])) == ("a0", (G, F))
  assert E._situation(task, np.array([G, F, F, D])) == ("a0", ())
  assert E._situation(task, np.array([B, F, D])) is None          # an undo pending: not the task's own past
  assert E._situation(None, np.array([D])) is None
