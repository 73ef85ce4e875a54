"""experiments/car.py --seeds: how the per-seed missions are pooled into Table 1's mean and std."""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

import pytest

ROOT = str(Path(__file__).resolve().parent.parent)
if ROOT not in sys.path:
  sys.path.insert(0, ROOT)

from experiments import car  # noqa: E402  pylint: disable=g-import-not-at-top
from sats_jax.actions import ACTIONS  # noqa: E402


def _run(seed, manual, autonomous, per_action):
  return {"seed": seed, "car": autonomous / (manual + autonomous), "manual_commands": manual,
          "autonomous_commands": autonomous, "wrong_autonomous": 0, "tasks_completed": 3, "accepted": 2,
          "looks": 4, "car_per_action": {a: per_action.get(a) for a in ACTIONS}}


def test_pool_seeds_mean_std_and_per_action_over_the_seeds_that_had_the_action():
  runs = [_run(1, 1, 9, {"F": 1.0, "D": 0.5}), _run(2, 3, 7, {"F": 0.5}), _run(3, 0, 10, {"F": 0.75, "D": 1.0})]
  pooled = car.pool_seeds(runs)
  assert pooled["car"] == pytest.approx((0.9 + 0.7 + 1.0) / 3)
  assert pooled["car_std"] == pytest.approx(statistics.pstdev([0.9, 0.7, 1.0]))
  assert pooled["car_per_seed"] == pytest.approx([0.9, 0.7, 1.0]) and pooled["seeds"] == [1, 2, 3]
  assert pooled["car_per_action"]["F"] == pytest.approx(0.75)
  assert pooled["car_per_action"]["D"] == pytest.approx(0.75)        # seed 2 had no D: not a zero
  assert pooled["car_per_action"]["P"] is None
  assert pooled["manual_commands"] == 4 and pooled["autonomous_commands"] == 26 and pooled["tasks_completed"] == 9
  assert [r["seed"] for r in pooled["per_seed"]] == [1, 2, 3]


def test_markdown_shows_the_std_and_seed_range():
  pooled = car.pool_seeds([_run(4, 1, 9, {"F": 1.0}), _run(5, 2, 8, {"F": 0.8})])
  record = {"operator": {"name": "visual"}, "episodes": 10, "seed": 4, "seeds": 2,
            "results": {"gm": pooled}, "car_mean": pooled["car"]}
  text = car.markdown(record)
  assert "seeds 4..5" in text and "0.850 +- 0.050 (2 seeds)" in text
