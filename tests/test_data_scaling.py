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


def _run(condition: str, accuracies: list[float]) -> dict:
  evals = [{"step": 100 * (i + 1), "elapsed_s": 100.0 * i + 50.0, "action_accuracy": a} for i, a in enumerate(accuracies)]
  return {"condition": condition, "device_kind": "cpu", "git_commit": "abc", "distinct_episodes": 176, "final_step": 400,
          "time_limit_s": 400.0, "heldout_future_action_accuracy": accuracies[-1], "seconds_to_target": {},
          "stream": None, "evaluations": evals}


def test_merge_joins_runs_made_elsewhere_and_compares_their_plateaus_with_the_ceilings(tmp_path):
  import json
  a, b = tmp_path / "a.json", tmp_path / "b.json"
  a.write_text(json.dumps({"runs": {"stream": _run("stream", [0.5, 0.6, 0.7, 0.8]),
                                    "fixed": _run("fixed", [0.1, 0.1, 0.1, 0.1])}}))
  b.write_text(json.dumps({"runs": {"fixed": _run("fixed", [0.6, 0.7, 0.76, 0.78])}}))   # replaces a's fixed
  assert DS.main(["--merge", str(a), str(b), "--out-dir", str(tmp_path / "out")]) == 0
  record = json.loads((tmp_path / "out" / "data_scaling.json").read_text())
  assert list(record["runs"]) == ["fixed", "stream"]                          # CONDITIONS' order
  plateau = record["bound"]["plateau"]
  assert abs(plateau["fixed"] - 0.77) < 1e-9 and abs(plateau["stream"] - 0.75) < 1e-9   # the evaluations at 250 and 350 s of 400
  assert abs(record["bound"]["plateau_spread"] - 0.02) < 1e-9
  ceil = record["ceilings"]
  assert ceil["context"] == 10 and ceil["background_last_c"] < ceil["perception"] < ceil["type_past"]
  assert abs(record["bound"]["fraction_of_perception"]["fixed"] - 0.77 / ceil["perception"]) < 1e-9
  assert (tmp_path / "out" / "data_scaling.png").stat().st_size > 0
  assert record["git_commit"] == "abc" and record["device_kind"] == "cpu"
  # a later run's write keeps the current conditions and drops a run of a condition no longer defined
  stale = json.loads((tmp_path / "out" / "data_scaling.json").read_text())
  stale["runs"]["50x"] = _run("50x", [0.5])
  (tmp_path / "out" / "data_scaling.json").write_text(json.dumps(stale))
  DS._write(tmp_path / "out", {"stream_fg5": _run("stream_fg5", [0.7, 0.7])}, DS.argparse.Namespace(
      quick=False, out_dir=str(tmp_path / "out")))
  assert list(json.loads((tmp_path / "out" / "data_scaling.json").read_text())["runs"]) == [
      "fixed", "stream", "stream_fg5"]


def test_merge_refuses_a_file_without_runs_and_writes_nothing(tmp_path):
  import json
  import pytest
  bad = tmp_path / "bad.json"
  bad.write_text("[1, 2]")
  with pytest.raises(SystemExit) as e:
    DS.main(["--merge", str(bad), "--out-dir", str(tmp_path / "out")])
  assert e.value.code == 2 and not (tmp_path / "out").exists()
  with pytest.raises(SystemExit):
    DS.main(["--merge", str(bad), "--condition", "stream"])    # one of the two, not both
  for runs in ({"stream": 1}, {"stream": {"evaluations": []}}, {"50x": _run("stream", [0.5])}):
    bad.write_text(json.dumps({"runs": runs}))
    with pytest.raises(SystemExit) as e:
      DS.main(["--merge", str(bad), "--out-dir", str(tmp_path / "out")])
    assert e.value.code == 2 and not (tmp_path / "out").exists()
