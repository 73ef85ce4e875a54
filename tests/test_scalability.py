"""The scalability runner's pure parts: the evaluation curve of a run and the time to a threshold."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import scalability as SC  # noqa: E402


def test_eval_curve_and_time_to_threshold(tmp_path):
  records = [{"split": "train", "step": 50, "elapsed_s": 5.0, "samples_per_s": 30.0},
             {"split": "eval", "step": 100, "elapsed_s": 11.0, "action_accuracy": 0.55},
             {"split": "eval", "step": 200, "elapsed_s": 23.5, "action_accuracy": 0.71},
             {"split": "eval", "step": 300, "elapsed_s": 35.0, "action_accuracy": 0.69}]
  (tmp_path / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in records) + "\n")
  curve = SC.eval_curve(tmp_path)
  assert curve == [(11.0, 100, 0.55), (23.5, 200, 0.71), (35.0, 300, 0.69)]
  assert SC.time_to(curve, 0.7) == 23.5          # the first evaluation at or above
  assert SC.time_to(curve, 0.55) == 11.0
  assert SC.time_to(curve, 0.8) is None           # never reached in the budget
