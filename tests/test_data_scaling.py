"""``experiments/data_scaling.py``'s bookkeeping: how many distinct episodes a condition's run saw."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import data_scaling as DS  # noqa: E402


def test_distinct_episodes_count_a_stream_up_to_its_cycle():
  record = {"pools": [0, 109], "episodes_per_pool": 176}
  assert DS.distinct_episodes(record, None, None, None) == 110 * 176      # fresh: every pool new
  assert DS.distinct_episodes(record, 10, None, None) == 10 * 176         # 1x: ten pools again and again
  assert DS.distinct_episodes(record, 250, None, None) == 110 * 176       # 25x: the cycle not reached
  assert DS.distinct_episodes({"pools": [3, 4], "episodes_per_pool": 22}, None, None, None) == 44   # resumed at 3


def test_the_scaled_conditions_are_multiples_of_the_stored_split():
  for cond, multiple in (("1x", 1), ("5x", 5), ("25x", 25)):
    pools, overrides = DS.CONDITIONS[cond]
    assert pools * DS._stream_config(pools, quick=False).instances * 22 == multiple * DS.TRAIN_EPISODES
    assert overrides == {}
  assert DS.CONDITIONS["fixed"][0] == 0 and DS.CONDITIONS["stream"][0] is None
