"""``experiments/report.py``: the committed docs are what it writes, and each row reads its own JSON."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
  sys.path.insert(0, str(ROOT))

from experiments import report  # noqa: E402  pylint: disable=g-import-not-at-top


def test_committed_docs_are_what_the_report_writes():
  for rel, text in report.render().items():
    assert (ROOT / rel).read_text() == text, f"{rel} is stale: run python experiments/report.py"


def test_an_absent_json_is_not_measured_yet_with_the_command_that_measures_it(tmp_path):
  docs = report.render(tmp_path)
  car_gm = next(line for line in docs["docs/results.md"].splitlines() if line.startswith("| CAR, `gm`"))
  assert "not measured yet" in car_gm and "python experiments/car.py" in car_gm
  assert "Not measured yet" in docs["docs/benchmarks.md"]


def test_a_row_gives_its_jsons_number_command_commit_and_device(tmp_path):
  (tmp_path / "experiments" / "results").mkdir(parents=True)
  results = {n: {"car": 0.5 + i / 10, "car_std": 0.01} for i, n in enumerate(("gm", "wb", "pb", "real"))}
  (tmp_path / "experiments" / "results" / "car.json").write_text(json.dumps(
      {"results": results, "command": "python experiments/car.py --seed 9", "git_commit": "abcdef0123-dirty",
       "device_kind": "cpu"}))
  lines = [line for line in report.render(tmp_path)["docs/results.md"].splitlines() if line.startswith("| CAR, `")]
  assert lines[0] == ("| CAR, `gm`: mean ± std over 5 missions of 40 tasks (target ≥ 0.95) | "
                      "[0.500 ± 0.010](../experiments/results/car.json) | 0.9342 (mean of its datasets) | "
                      "cpu | abcdef0-dirty | `python experiments/car.py --seed 9` |")
  assert [line.split(" | ")[1].split("]")[0] for line in lines] == [
      "[0.500 ± 0.010", "[0.600 ± 0.010", "[0.700 ± 0.010", "[0.800 ± 0.010"]


def test_check_fails_on_a_stale_doc(tmp_path, monkeypatch):
  monkeypatch.setattr(report, "ROOT", tmp_path)
  assert report.main(["--check"]) == 1
  assert report.main([]) == 0 and report.main(["--check"]) == 0


def test_a_row_falls_back_to_the_file_that_holds_its_number(tmp_path):
  results = tmp_path / "benchmarks" / "results"
  results.mkdir(parents=True)
  (results / f"world_throughput_{report.H200}.json").write_text(json.dumps(
      {"best": {"gm_frames_per_s": None}, "physics": [{"batch": 8, "physics_steps_per_s": 2e6}], "device_kind": "X"}))
  render = lambda: next(line for line in report.render(tmp_path)["docs/benchmarks.md"].splitlines()  # noqa: E731
                        if line.startswith("| rendered") and report.H200 in line)
  (results / f"world_render_{report.H200}.json").write_text(json.dumps({"best": {"gm_frames_per_s": 1.5e6},
                                                                         "device_kind": "X"}))
  assert f"[1.50M](../benchmarks/results/world_render_{report.H200}.json)" in render()
  (results / f"world_throughput_{report.H200}.json").write_text(json.dumps({"best": {"gm_frames_per_s": 2.5e6},
                                                                             "device_kind": "X"}))
  assert f"[2.50M](../benchmarks/results/world_throughput_{report.H200}.json)" in render()
