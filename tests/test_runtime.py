"""``experiments/runtime.py`` reads the measured latencies it reports, with their provenance."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = str(Path(__file__).resolve().parent.parent)
if ROOT not in sys.path:
  sys.path.insert(0, ROOT)

from experiments import runtime as R  # noqa: E402  pylint: disable=g-import-not-at-top


def test_rows_come_from_the_files_with_their_provenance(tmp_path):
  assert R.ours(tmp_path) == []                                  # nothing measured: no row
  bench = tmp_path / "benchmarks" / "results"
  bench.mkdir(parents=True)
  (bench / "decoder_e2e_x.json").write_text(json.dumps(
      {"e2e_p50_ms": 2.5, "e2e_p99_ms": 3.0, "command": "c", "git_commit": "abc", "device_kind": "X", "date": "d",
       "e2e_model": {"config": "paper", "dtype": "float32"}, "e2e_best_p50_ms": 2.0, "e2e_best_variant": "v"}))
  (bench / "decoder_e2e_x_quick.json").write_text(json.dumps({"e2e_p50_ms": 0.1}))   # a smoke run: no row
  (tmp_path / R.CPU_LATENCY).write_text(json.dumps(
      {"p50_ms": 90.0, "p99_ms": 120.0, "config": "operator", "image_size": 64, "cpu_count": 2,
       "git_commit": "cpu1", "device_kind": "cpu"}))
  (tmp_path / "experiments" / "results").mkdir(parents=True)
  (tmp_path / R.SCALABILITY).write_text(json.dumps(
      {"config": "operator", "image_size": 64, "git_commit": "def", "device_kind": "cpu",
       "worlds": {"3-DoF": {"prediction_p50_ms": 8.0}, "4-DoF": {"prediction_p50_ms": 7.0}}}))
  (bench / "decoder_e2e_y.json").write_text(json.dumps({"e2e_p50_ms": 4.0, "e2e_bf16_p50_ms": 3.5}))  # no provenance
  rows = R.ours(tmp_path)
  assert [r["ms"] for r in rows] == [2.5, 2.0, 4.0, 3.5, 90.0, 8.0, 7.0]
  assert "paper network + decode, float32" in rows[2]["method"] and "bfloat16" in rows[3]["method"]
  rows = [r for r in rows if r["source"] != "benchmarks/results/decoder_e2e_y.json"]
  assert rows[0]["git_commit"] == "abc" and rows[0]["device_kind"] == "X" and "paper network" in rows[0]["method"]
  assert "(v)" in rows[1]["method"] and rows[2]["source"] == R.CPU_LATENCY and "operator network at 64x64" in rows[2]["method"]
  assert rows[3]["source"] == R.SCALABILITY and "operator network at 64x64" in rows[3]["method"]


def test_the_table_is_written_from_files_without_provenance(tmp_path, monkeypatch):
  (tmp_path / "benchmarks" / "results").mkdir(parents=True)
  (tmp_path / R.CPU_LATENCY).write_text(json.dumps({"p50_ms": 90.0}))    # no commit, device or model: "?"
  monkeypatch.setattr(R.common, "ROOT", tmp_path)
  assert R.main(["--out-dir", str(tmp_path / "out")]) == 0
  table = (tmp_path / "out" / "runtime.md").read_text()
  assert "| 90.00 |" in table and "(?)" in table and "? network at ? px" in table
  (tmp_path / R.CPU_LATENCY).unlink()
  assert R.main(["--out-dir", str(tmp_path / "out")]) == 1              # nothing measured: an error, not a table
