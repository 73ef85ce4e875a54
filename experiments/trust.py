"""How much can an operator hand over on the number alone? The ``trusting`` operator's sweep over theta.

  python experiments/trust.py --datasets gm --episodes 20          # CPU, ~10-15 min: the shipped gm model
  python experiments/trust.py --quick                              # CPU, ~2 min: a copy of the gm bundle

The ``trusting`` simulated operator (``sats_jax.assist.operators``) accepts
the top suggestion whenever its calibrated whole-sequence p (the model's
``calibration.json``; ``sats evaluate calibration --fit`` makes it) is at
least theta and lets it run to its drop without checking its own plan; what
goes wrong it undoes by hand (manual commands).  For every theta of
``--thetas`` a mission of ``--episodes`` tasks on ``--seed`` (a held-out
seed: the calibration's training seeds are >= 10000), the same tasks for
every theta; beside them the ``visual`` operator (checks the plan, ignores p)
on the same tasks.  Per theta: CAR, wrong autonomous commands per 100
commands, and throughput (tasks per simulated hour; the operators' timings
are assumptions).

Writes ``trust.json``, ``trust.md`` and ``trust.png`` (the three against theta).
``--quick`` fits a temporary copy of the gm bundle on 3 training-seed tasks
and sweeps 3 thetas over 2 tasks: it checks the runner, nothing else.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import calibration as CR  # noqa: E402
from experiments import common  # noqa: E402
from sats_jax import plots  # noqa: E402
from sats_jax.assist import bundle as BU  # noqa: E402
from sats_jax.assist import calibration as CAL  # noqa: E402
from sats_jax.assist import evaluate as E  # noqa: E402
from sats_jax.assist import operators as O  # noqa: E402
from sats_jax.assist import predictor as P  # noqa: E402

NAME = "trust"
THETAS = "0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9,1"


def summary(record: dict) -> dict:
  """CAR, wrong autonomous commands per 100 commands and tasks per simulated hour of one mission."""
  commands = record["manual_commands"] + record["autonomous_commands"]
  return {"car": record["car"], "wrong_per_100": 100.0 * record["wrong_autonomous"] / max(commands, 1),
          "throughput_per_hour": 3600.0 * record["tasks_completed"] / max(record["sim_time_s"], 1e-9),
          "tasks_completed": record["tasks_completed"], "tasks_abandoned": record["tasks_abandoned"],
          "commands": commands, "wrong_autonomous": record["wrong_autonomous"], "accepted": record["accepted"],
          "looks": record["looks"], "mean_accepted_prob": record["mean_accepted_prob"]}


def sweep(predictor, calibration, dataset: str, thetas, episodes: int, seed: int) -> dict:
  """The trusting operator at each theta, and the visual one, on the same mission."""
  rows = []
  for theta in thetas:
    operator = O.operator_config("trusting", trust_theta=theta)
    record = E.evaluate_car(predictor, dataset, episodes, seed=seed, operator=operator, calibration=calibration)
    rows.append({"theta": theta, **summary(record)})
    print(f"{dataset} theta {theta:.2f}: CAR {rows[-1]['car']:.3f}, wrong/100 {rows[-1]['wrong_per_100']:.1f}, "
          f"{rows[-1]['throughput_per_hour']:.0f} tasks/h", flush=True)
  visual = summary(E.evaluate_car(predictor, dataset, episodes, seed=seed, operator=O.VISUAL, calibration=calibration))
  return {"thetas": list(thetas), "trusting": rows, "visual": visual}


def markdown(record: dict) -> str:
  f = common.fmt
  lines = ["# The trusting operator: handing over on the calibrated number alone (beyond the paper)", "",
           f"Simulated operators (assumptions in trust.json); {record['episodes']} tasks on seed {record['seed']} "
           "per theta (the same tasks). `trusting` accepts the top suggestion when its calibrated p >= theta and "
           "runs it to its drop unchecked; `visual` checks its plan and ignores p.", ""]
  for name, r in record["results"].items():
    lines += [f"## {name}", "", "| operator | theta | CAR | wrong autonomous / 100 commands | tasks / h | accepted |",
              "|---|---|---|---|---|---|"]
    for row in r["trusting"]:
      lines.append(f"| trusting | {row['theta']:.2f} | {f(row['car'])} | {f(row['wrong_per_100'], 1)} | "
                   f"{f(row['throughput_per_hour'], 0)} | {row['accepted']} |")
    v = r["visual"]
    lines += [f"| visual | - | {f(v['car'])} | {f(v['wrong_per_100'], 1)} | {f(v['throughput_per_hour'], 0)} | "
              f"{v['accepted']} |", ""]
  lines.append("`trust.png`: CAR and wrong commands per 100 (left axis), throughput (right axis) against theta.")
  return "\n".join(lines)


def figure(record: dict):
  names = list(record["results"])
  fig, axes = plots.grid(1, len(names), size=(5.0, 3.8))
  for i, name in enumerate(names):
    r = record["results"][name]
    x = [row["theta"] for row in r["trusting"]]
    plots.curves(axes[0, i], x, {"CAR": [row["car"] for row in r["trusting"]],
                                 "wrong autonomous / 100 commands (/100)":
                                     [row["wrong_per_100"] / 100 for row in r["trusting"]]},
                 "theta (trust threshold on the calibrated p)", f"{name}: the trusting operator",
                 twin={"tasks per simulated hour": [row["throughput_per_hour"] for row in r["trusting"]]})
  return fig


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--datasets", default="gm", help="comma-separated: gm, real, wb, pb")
  parser.add_argument("--checkpoint", action="append", default=[], help="DIR, or NAME=DIR (default: shipped)")
  parser.add_argument("--thetas", default=THETAS, help="comma-separated thresholds in [0, 1]")
  parser.add_argument("--episodes", type=int, default=20)
  parser.add_argument("--seed", type=int, default=0, help="the missions' seed (held out: < 10000)")
  parser.add_argument("--quick", action="store_true", help="a fitted copy of the gm bundle, 3 thetas, 2 tasks")
  parser.add_argument("--out-dir", default=None, help="default: experiments/results (quick: out/experiments)")
  args = parser.parse_args(argv)
  try:
    thetas = [float(t) for t in args.thetas.split(",")]
  except ValueError:
    parser.error(f"--thetas must be comma-separated numbers, got {args.thetas!r}")
  if args.seed >= CAL.TRAINING_SEED_BASE:
    parser.error(f"--seed {args.seed} is a calibration training seed; use one < {CAL.TRAINING_SEED_BASE}")
  datasets = [d.strip() for d in args.datasets.split(",") if d.strip()]
  scratch = tempfile.TemporaryDirectory()
  try:
    if args.quick:
      datasets, thetas, args.episodes = ["gm"], [0.0, 0.5, 1.0], 2
      copy = CR.quick_copy(scratch.name)
      CAL.save_calibration(copy, E.fit_calibration(P.load_predictor(copy), "gm", 3,
                                                     params_sha256=CAL.params_sha256(copy)))
      checkpoints = {"gm": copy}
    else:
      checkpoints = CR.checkpoints_for(args.checkpoint, datasets)
    results = {}
    for name in datasets:
      calibration = CAL.load_calibration(checkpoints[name], name)
      if calibration is None:
        raise SystemExit(f"trust.py: error: {checkpoints[name]} has no {name} calibration: run "
                         f"`python experiments/calibration.py --fit --datasets {name}` first")
      results[name] = {"checkpoint": BU.display_path(checkpoints[name]),
                       **sweep(P.load_predictor(checkpoints[name]), calibration, name, thetas, args.episodes,
                               args.seed)}
  finally:
    scratch.cleanup()
  record = {**common.header(args.quick), **E.operator_record(O.operator_config("trusting")),
            "episodes": args.episodes, "seed": args.seed, "results": results}
  common.write_with_figures(NAME, record, markdown(record), {f"{NAME}.png": figure(record)}, args.quick, args.out_dir)
  return 0


if __name__ == "__main__":
  sys.exit(main())
