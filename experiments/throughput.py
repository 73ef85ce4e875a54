"""Table 2 (operator throughput, OT) with simulated operators, and the prediction time (IV-E-7).

  python experiments/throughput.py --checkpoint runs/gm_paper                # 20 simulated minutes per row
  python experiments/throughput.py --quick                                   # untrained tiny model, 60 s rows

OT is the number of tasks completed in a 20-minute window (simulated time;
``sats_jax.assist.mission``).  Rows, as in the paper's Table 2: one robot
driven by hand (no SATS); one robot with SATS; three robots with SATS (one
operator switching between them); and SATS with text-only suggestions.
Operators are simulated (``sats_jax.assist.operators``): the OT depends on
their assumed perception, reaction and context-switch times, which the JSON
records.  Each robot's tasks are gm tasks from the mission seed.

Also timed: one prediction (network + decoder, batch of 1 and of 3 robots),
compile apart, median of repeats, ``block_until_ready`` (the paper: 250 ms).

The paper's Table 2 cells are not in the text we have; its headline is an OT
increase of 92.05 % with three robots over manual control, and a "dramatic"
decrease for text-only suggestions.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402
from sats_jax.assist import evaluate as E  # noqa: E402
from sats_jax.assist import mission as M  # noqa: E402
from sats_jax.assist import operators as O  # noqa: E402
from sats_jax.assist import predictor as P  # noqa: E402
from sats_jax.assist.assistant import Assistant  # noqa: E402
from sats_jax.assist.sim_robot import SimRobot, SimRobotConfig  # noqa: E402

ROWS = (("manual, 1 robot", "manual", 1), ("SATS, 1 robot", "visual", 1), ("SATS, 3 robots", "visual", 3),
        ("SATS text-only, 1 robot", "text-only", 1))
PAPER = {"ot_increase_3_robots": 0.9205}


def prediction_time(predictor, robots: int, repeats: int = 5) -> dict:
  """Seconds of the assistant's call for ``robots`` robots after a step (``assistant.steady_call``: one push
  each, then the batch's predictions and decode; compile apart, median of repeats)."""
  import jax  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import assistant as AS  # pylint: disable=g-import-not-at-top
  h, w = predictor.image_size
  rng = np.random.default_rng(0)
  frames = rng.integers(0, 256, (robots, predictor.context + 1, h, w, 3), dtype=np.uint8)
  actions = rng.integers(0, 8, (robots, predictor.context + 1)).astype(np.int32)
  segs = rng.integers(0, 3, (robots, h, w)).astype(np.uint8)

  once = AS.steady_call(predictor, frames, actions, segs)

  t0 = time.perf_counter()
  jax.block_until_ready(once())
  first = time.perf_counter() - t0
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(once())
    times.append(time.perf_counter() - t0)
  return {"robots": robots, "first_call_s": first, "median_s": statistics.median(times), "repeats": repeats}


def run_row(predictor, operator: O.OperatorConfig, robots: int, minutes: float, seed: int) -> dict:
  size = predictor.image_size[0]
  per_robot = int(minutes * 60 / 10) + 2          # more tasks than fit in the window (a task takes > 10 s)
  missions = [O.mission_tasks("gm", per_robot, seed=seed + 100 * r) for r in range(robots)]
  sims = [SimRobot(SimRobotConfig(scene="gm", image_size=size, background=m[0].background)) for m in missions]
  assistant = Assistant(sims, predictor)
  result = M.run_mission(assistant, O.SimulatedOperator(operator, seed), missions, time_limit_s=minutes * 60)
  return {"operator": operator.name, "robots": robots, "ot": result.tasks_completed, **result.to_dict()}


def markdown(record: dict) -> str:
  base = record["rows"][0]["ot"]
  lines = ["# Operator throughput (paper Table 2), simulated operators", "",
           f"Tasks completed in {record['minutes']:g} simulated minutes (gm tasks). Operators are simulated: "
           "see throughput.json for their assumed times.", "",
           "| configuration | OT (ours) | vs manual (ours) | CAR (ours) | paper |", "|---|---|---|---|---|"]
  for row in record["rows"]:
    rel = f"{(row['ot'] / base - 1) * 100:+.1f} %" if base else "-"
    paper = f"+{PAPER['ot_increase_3_robots'] * 100:.2f} % vs manual" if row["name"] == "SATS, 3 robots" else (
        "lower than manual ('dramatic')" if "text-only" in row["name"] else "n/a (cells not in our text)")
    lines.append(f"| {row['name']} | {row['ot']} | {rel} | {common.fmt(row['car'])} | {paper} |")
  if record.get("robots_sweep"):
    lines += ["", "Saturation sweep (visual operator, SATS on every robot):", "",
              "| robots | OT | vs manual | operator busy | CAR |", "|---|---|---|---|---|"]
    for r in record["robots_sweep"]:
      rel = f"{(r['ot'] / base - 1) * 100:+.1f} %" if base else "-"
      lines.append(f"| {r['robots']} | {r['ot']} | {rel} | {common.fmt(r['operator_busy_fraction'])} | "
                   f"{common.fmt(r['car'])} |")
  lines += ["", "| prediction (network + decoder) | median s | first call s | paper |", "|---|---|---|---|"]
  for t in record["prediction_time"]:
    lines.append(f"| batch of {t['robots']} robot(s), {record['device_kind']} | {t['median_s']:.4f} | "
                 f"{t['first_call_s']:.2f} | 0.25 s (GTX 1080 Ti) |")
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--checkpoint", default=None, help="a sats train workdir (gm)")
  parser.add_argument("--minutes", type=float, default=20.0, help="simulated minutes per row")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--quick", action="store_true", help="untrained tiny model, 1-minute rows (plumbing only)")
  parser.add_argument("--sweep", default="1,2,3,4,5,6,7,8",
                      help="robot counts for the saturation sweep (visual operator, SATS); '' to skip")
  parser.add_argument("--out-dir", default=None)
  args = parser.parse_args(argv)
  tmp = None
  checkpoint = args.checkpoint
  if checkpoint is None:
    if not args.quick:
      parser.error("--checkpoint is required (or --quick)")
    tmp = tempfile.TemporaryDirectory()
    checkpoint = str(common.untrained_checkpoint(Path(tmp.name) / "tiny"))
  minutes = 1.0 if args.quick else args.minutes
  predictor = P.load_predictor(checkpoint)
  times = [prediction_time(predictor, n) for n in (1, 3)]   # first: the compile is in first_call_s
  rows = []
  for name, kind, robots in ROWS:
    operator = O.operator_config(kind)
    row = {"name": name, **run_row(predictor, operator, robots, minutes, args.seed),
           "assumptions": E.operator_record(operator)["operator"]}
    print(f"{name}: OT {row['ot']} tasks in {minutes:g} min, CAR {row['car']:.3f}")
    rows.append(row)
  sweep = []
  for robots in ([int(n) for n in args.sweep.split(",") if n.strip()] if not args.quick else [1, 2]):
    row = run_row(predictor, O.operator_config("visual"), robots, minutes, args.seed)
    busy = row.get("operator_busy_s")
    sweep.append({"robots": robots, "ot": row["ot"], "car": row["car"],
                  "operator_busy_fraction": busy / (minutes * 60) if busy is not None else None})
    print(f"sweep: {robots} robot(s): OT {row['ot']}, operator busy {common.fmt(sweep[-1]['operator_busy_fraction'])}")
  record = {**common.header(args.quick), "operators": "simulated", "note": E.SIMULATED_NOTE,
            "checkpoint": checkpoint, "minutes": minutes, "seed": args.seed, "rows": rows,
            "robots_sweep": sweep, "prediction_time": times, "paper": PAPER}
  common.write("throughput", record, markdown(record), args.quick, args.out_dir)
  if tmp is not None:
    tmp.cleanup()
  return 0


if __name__ == "__main__":
  sys.exit(main())
