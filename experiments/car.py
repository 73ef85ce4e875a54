"""Table 1 (command automation rate, CAR) with simulated operators: one mission per dataset.

  python experiments/car.py --checkpoint runs/gm_paper --datasets gm --episodes 100       # GPU, minutes
  python experiments/car.py --quick                                                      # CPU, ~1 min
  python experiments/car.py --datasets gm,wb,pb,real --seed 2 --seeds 5 --episodes 40 \
      --checkpoint gm=sats_jax/assets/gm --checkpoint wb=sats_jax/assets/wb \
      --checkpoint pb=sats_jax/assets/pb --checkpoint real=sats_jax/assets/gm   # CPU, ~20 min: Table 1 with std

For each dataset a ``visual`` simulated operator (``sats_jax.assist.operators``,
assumptions recorded in the JSON) runs ``--episodes`` tasks of its sequence
types with SATS in the loop (``sats_jax.assist.evaluate.evaluate_car``).
With ``--seeds N`` each dataset runs N missions (seeds ``--seed`` .. ``--seed`` +
N - 1, each a simulated operator's own tasks): ``car`` is their mean and
``car_std`` the standard deviation over them (the paper's Table 1 gives mean
and std over its volunteers), ``car_per_action`` the per-action mean over the
seeds that had the action; the command counts are summed.
``--checkpoint`` may be given once per dataset (``--checkpoint gm=DIR``) or
once for all.  ``--quick`` uses an UNTRAINED tiny model on 2 gm tasks: it
checks the runner, nothing else.  Writes ``car.json`` and ``car.md``.

The paper's Table 1 gives CAR per dataset and action for five volunteers; the
per-cell values are not in the text we have, only the headline figures
(93.42 % overall; wall builder 96.27 %; pyramid builder 96.14 %), so those are
what ``car.md`` sets beside ours.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402
from sats_jax.actions import ACTIONS  # noqa: E402
from sats_jax.assist import evaluate as E  # noqa: E402
from sats_jax.assist import operators as O  # noqa: E402
from sats_jax.assist import predictor as P  # noqa: E402

PAPER_CAR = {"all datasets (mean)": 0.9342, "wb": 0.9627, "pb": 0.9614}


def _checkpoints(values, datasets) -> dict:
  if not values:
    return {}
  if len(values) == 1 and "=" not in values[0]:
    return {d: values[0] for d in datasets}
  out = dict(v.split("=", 1) for v in values)
  missing = [d for d in datasets if d not in out]
  if missing:
    raise SystemExit(f"car.py: error: no --checkpoint for {', '.join(missing)} (give NAME=DIR per dataset)")
  return out


def pool_seeds(runs: list[dict]) -> dict:
  """One dataset's per-seed ``evaluate_car`` records -> mean/std CAR, per-action means, summed counts."""
  cars = [r["car"] for r in runs]
  per_action = {}
  for a in ACTIONS:
    vals = [r["car_per_action"][a] for r in runs if r["car_per_action"].get(a) is not None]
    per_action[a] = sum(vals) / len(vals) if vals else None
  out = {"car": sum(cars) / len(cars), "car_std": statistics.pstdev(cars) if len(cars) > 1 else 0.0,
         "car_per_seed": cars, "seeds": [r["seed"] for r in runs], "car_per_action": per_action}
  for key in ("manual_commands", "autonomous_commands", "wrong_autonomous", "tasks_completed", "accepted", "looks"):
    out[key] = sum(r[key] for r in runs)
  out["per_seed"] = runs
  return out


def markdown(record: dict) -> str:
  lines = ["# CAR (paper Table 1), simulated operators", "",
           f"Operator: {record['operator']['name']} (simulated; assumptions in car.json). "
           f"Episodes per dataset and seed: {record['episodes']}, seeds {record['seed']}.."
           f"{record['seed'] + record.get('seeds', 1) - 1}.", "",
           "| dataset | " + " | ".join(ACTIONS) + " | CAR (ours) | CAR (paper) |",
           "|---|" + "---|" * (len(ACTIONS) + 2)]
  for name, r in record["results"].items():
    per = r["car_per_action"]
    paper = PAPER_CAR.get(name)
    ours = common.fmt(r["car"]) + (f" +- {common.fmt(r['car_std'])} ({len(r['seeds'])} seeds)" if "car_std" in r else "")
    lines.append(f"| {name} | " + " | ".join(common.fmt(per[a]) for a in ACTIONS)
                 + f" | {ours} | {common.fmt(paper) if paper else 'n/a (cells not in our text)'} |")
  lines.append("| all datasets (mean) | " + " | ".join("" for _ in ACTIONS)
               + f" | {common.fmt(record['car_mean'])} | {common.fmt(PAPER_CAR['all datasets (mean)'])} |")
  lines += ["", "The paper's CARs are five volunteers; ours come from a simulated operator "
            "(`sats_jax/assist/operators.py`), so they measure the suggestions under stated assumptions, "
            "not people."]
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--checkpoint", action="append", default=[], help="DIR, or NAME=DIR per dataset")
  parser.add_argument("--datasets", default="gm", help="comma-separated: gm, real, wb, pb")
  parser.add_argument("--episodes", type=int, default=100)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--seeds", type=int, default=1, help="missions per dataset, seeds --seed.. (mean and std)")
  parser.add_argument("--yaw", type=float, default=None)
  parser.add_argument("--operator", default="visual", choices=("visual", "text-only"))
  parser.add_argument("--quick", action="store_true", help="untrained tiny model, 2 gm tasks (plumbing only)")
  parser.add_argument("--out-dir", default=None, help="default: experiments/results (quick: out/experiments)")
  args = parser.parse_args(argv)
  if args.seeds < 1:
    parser.error(f"--seeds must be at least 1, got {args.seeds}")
  datasets = ["gm"] if args.quick else [d.strip() for d in args.datasets.split(",") if d.strip()]
  episodes = 2 if args.quick else args.episodes
  checkpoints = _checkpoints(args.checkpoint, datasets)
  tmp = None
  if not checkpoints:
    if not args.quick:
      parser.error("--checkpoint is required (or --quick)")
    tmp = tempfile.TemporaryDirectory()
    checkpoints = {"gm": str(common.untrained_checkpoint(Path(tmp.name) / "tiny"))}
  operator = O.operator_config(args.operator)
  results = {}
  for name in datasets:
    predictor = P.load_predictor(checkpoints[name])
    runs = []
    for seed in range(args.seed, args.seed + args.seeds):
      runs.append(E.evaluate_car(predictor, name, episodes, seed=seed, yaw=args.yaw, operator=operator))
      print(f"{name} seed {seed}: CAR {runs[-1]['car']:.3f} ({runs[-1]['autonomous_commands']} autonomous of "
            f"{runs[-1]['autonomous_commands'] + runs[-1]['manual_commands']})", flush=True)
    results[name] = {"checkpoint": checkpoints[name], **(runs[0] if args.seeds == 1 else pool_seeds(runs))}
    if args.seeds > 1:
      print(f"{name}: CAR {results[name]['car']:.3f} +- {results[name]['car_std']:.3f} over {args.seeds} seeds")
  cars = [r["car"] for r in results.values()]
  record = {**common.header(args.quick), **E.operator_record(operator), "episodes": episodes, "seed": args.seed,
            "seeds": args.seeds,
            "results": results, "car_mean": sum(cars) / len(cars), "paper": PAPER_CAR}
  common.write("car", record, markdown(record), args.quick, args.out_dir)
  if tmp is not None:
    tmp.cleanup()
  return 0


if __name__ == "__main__":
  sys.exit(main())
