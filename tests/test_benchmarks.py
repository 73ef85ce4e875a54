"""The benchmark scripts' own logic that a GPU result leans on (what they time is timed on the GPU)."""

import numpy as np

from benchmarks import decoder_speed


def _outputs(name, actions, probs):
  return {f"{name}/actions": np.asarray(actions), f"{name}/probs": np.asarray(probs, np.float32),
          f"{name}/images": np.zeros((2, 3, 4, 4), np.float32), f"{name}/waypoints": np.zeros((2, 3, 2), np.float32),
          f"{name}/valid": np.array([True, True])}


def test_compare_outputs_checks_actions_exactly_and_the_rest_within_tolerance():
  name = "bfloat16/unroll_1_cast_slots"   # variant names hold a slash
  base = _outputs(name, [[1, 2, 3], [1, 2, 4]], [0.6, 0.3])
  close = _outputs(name, [[1, 2, 3], [1, 2, 4]], [0.6004, 0.3])
  far = _outputs(name, [[1, 2, 3], [1, 2, 4]], [0.61, 0.3])
  other_actions = _outputs(name, [[1, 2, 3], [1, 2, 5]], [0.6, 0.3])
  assert decoder_speed.compare_outputs(base, close)[name]["within_tolerance"]
  assert not decoder_speed.compare_outputs(base, far)[name]["within_tolerance"]
  report = decoder_speed.compare_outputs(base, other_actions)[name]
  assert not report["actions_and_valid_equal"] and not report["within_tolerance"]
  assert decoder_speed.compare_outputs(base, _outputs("float32/unroll_1", [[0, 0, 0]] * 2, [0, 0])) == {}
