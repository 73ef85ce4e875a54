"""Prediction latency against the paper's 250 ms and the baselines it cites (IV-E-7): a table of measured files.

  python experiments/runtime.py

Measures nothing itself: it reads what the benchmarks measured and wrote
(``benchmarks/results/decoder_e2e_<device>.json``: the paper network + decode,
one robot, on each GPU measured; ``benchmarks/results/cpu_latency.json``: the
shipped 64x64 gm model + decode on a CPU; ``experiments/results/scalability.json``:
the 3-DoF and 4-DoF models + decode) and puts them beside the paper's figures (section IV-E-7:
SATS ~250 ms per prediction on a GTX 1080 Ti; an HMM motion estimator [14]
< 1 ms; a semi-autonomous teleoperation method [9] every 60 ms; visual
foresight [17] replanning every 200 ms).  Each of our rows names its source
file, command, commit and device.  Writes ``runtime.json`` and ``runtime.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402

PAPER = [
    {"method": "SATS (the paper, GTX 1080 Ti)", "ms": 250.0, "note": "per prediction"},
    {"method": "HMM motion estimation [14]", "ms": 1.0, "note": "under 1 ms"},
    {"method": "semi-autonomous teleoperation [9]", "ms": 60.0, "note": "a prediction every 60 ms"},
    {"method": "visual foresight [17]", "ms": 200.0, "note": "replans every 200 ms"},
]


def _load(path: Path) -> dict | None:
  try:
    return json.loads(path.read_text())
  except (OSError, json.JSONDecodeError):
    return None


CPU_LATENCY = "benchmarks/results/cpu_latency.json"
SCALABILITY = "experiments/results/scalability.json"


def _source(record: dict, path: str) -> dict:
  return {"source": path, **{k: record.get(k) for k in ("command", "git_commit", "device_kind", "date")}}


def ours(root: Path) -> list[dict]:
  """Our measured rows, from the result files that exist: each GPU's end-to-end file, the CPU latency, scalability."""
  rows = []
  for path in sorted((root / "benchmarks" / "results").glob("decoder_e2e_*.json")):
    e2e, rel = _load(path), path.relative_to(root).as_posix()
    if path.stem.endswith("_quick") or not e2e or e2e.get("e2e_p50_ms") is None:
      continue
    # decoder_speed.py times the paper network unless --quick; files from before it named the model lack it.
    model = {"config": "paper", "dtype": "float32", **(e2e.get("e2e_model") or {})}
    rows.append({"method": f"ours, {model['config']} network + decode, {model['dtype']}, one robot",
                 "ms": e2e["e2e_p50_ms"],
                 "p99_ms": e2e.get("e2e_p99_ms"), **_source(e2e, rel)})
    if e2e.get("e2e_bf16_p50_ms") is not None and model["dtype"] != "bfloat16":
      rows.append({"method": "ours, the same in bfloat16", "ms": e2e["e2e_bf16_p50_ms"],
                   "p99_ms": e2e.get("e2e_bf16_p99_ms"), **_source(e2e, rel)})
    if e2e.get("e2e_best_p50_ms") is not None:
      rows.append({"method": f"ours, the same, fastest step variant ({e2e.get('e2e_best_variant')})",
                   "ms": e2e["e2e_best_p50_ms"], "p99_ms": None, **_source(e2e, rel)})
  cpu = _load(root / CPU_LATENCY)
  if cpu and cpu.get("p50_ms") is not None:
    rows.append({"method": f"ours, {cpu.get('checkpoint', 'a model')} ({_network(cpu)}) + decode, one robot, "
                           f"{cpu.get('cpu_count', '?')} CPU cores",
                 "ms": cpu["p50_ms"], "p99_ms": cpu.get("p99_ms"), **_source(cpu, CPU_LATENCY)})
  scal = _load(root / SCALABILITY)
  if scal:
    for name, world in (scal.get("worlds") or {}).items():
      if world.get("prediction_p50_ms") is not None:
        rows.append({"method": f"ours, {_network({'config': 'small', **scal})} + decode, {name} world, one robot",
                     "ms": world["prediction_p50_ms"], **_source(scal, SCALABILITY)})
  return rows


def _network(record: dict) -> str:
  """``operator network at 64x64`` from a record's ``config`` and ``image_size`` (``?`` where one is missing)."""
  size = record.get("image_size")
  return f"{record.get('config', '?')} network at " + (f"{size}x{size}" if size else "? px")


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--out-dir", default=None)
  args = parser.parse_args(argv)
  rows = ours(common.ROOT)
  if not rows:
    print("runtime: no measured latency found (run benchmarks/decoder_speed.py --parts e2e on a GPU, "
          "benchmarks/cpu_latency.py, or experiments/scalability.py)", file=sys.stderr)
    return 1
  table = ["| method | p50, ms | vs the paper's 250 ms | device | source |", "|---|---|---|---|---|"]
  for r in rows:
    table.append(f"| {r['method']} | {r['ms']:.2f} | {250.0 / r['ms']:.0f}x faster | {r.get('device_kind')} | "
                 f"`{r['source']}` ({(r.get('git_commit') or '?')[:7]}) |")
  for p in PAPER:
    table.append(f"| {p['method']} | {p['ms']:.0f} ({p['note']}) | - | (the paper) | IV-E-7 |")
  record = {**common.header(False), "ours": rows, "paper": PAPER,
            "note": "ours are measured latencies read from the files named; the paper's are quoted from IV-E-7"}
  common.write("runtime", record, "# Prediction latency (paper IV-E-7)\n\n" + "\n".join(table) +
               "\n\nOurs are read from the benchmark files named (each with its command, commit and device); "
               "the paper's figures are quoted, on other hardware.", False, args.out_dir)
  return 0


if __name__ == "__main__":
  sys.exit(main())
