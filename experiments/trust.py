"""How much can an operator hand over on the number alone? The ``trusting`` operator's sweep over theta.

  python experiments/trust.py                                      # gm, real, wb, pb: 3 seeds x 40 tasks
  python experiments/trust.py --jobs 12                            # the same missions in 12 processes
  python experiments/trust.py --quick                              # CPU, ~2 min: a copy of the gm bundle

Each suggestion says how many of its steps can be handed over: n*(theta),
the largest m whose calibrated P(first m actions right) >= theta (the
model's ``calibration.json``; ``sats evaluate calibration --fit`` makes it).
The ``trusting`` simulated operator (``sats_jax.assist.operators``) accepts
the row with the largest n* (at least ``match_steps``, or the whole row) and
lets it run n* steps without checking its own plan; what goes wrong it
undoes by hand (manual commands).  For every theta of ``--thetas``, missions
of ``--episodes`` tasks on each of ``--seeds`` (held out: the calibration's
training seeds are >= 10000), the same tasks for every theta; beside them the
``visual`` operator (checks its plan, ignores p) on the same tasks.  Per
theta: CAR (mean over seeds), wrong autonomous commands per 100 commands and
throughput (tasks per simulated hour; the operators' timings are
assumptions), and the hand-over ceiling: the CAR of an operator that hands
over exactly the steps whose true probability under the generator is >=
theta (``sats_jax.data.handover``, exact).

Targets at theta = 0.9: at most 2 wrong autonomous commands per 100, and CAR
>= 0.95 x the ceiling; on wb and pb (exact run lengths) CAR >= 0.95 too.

Writes ``trust.json`` (``results.<dataset>``: rows with ``operator``,
``theta``, ``car``, ``wrong_per_100``, ``tasks_per_h``, ``ceiling_car``),
``trust.md`` and ``trust.png``.  ``--quick`` fits a temporary copy of the gm
bundle on 3 training-seed tasks and sweeps 2 thetas over 2 tasks: it checks
the runner, nothing else.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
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
THETAS = "0.5,0.7,0.8,0.9,0.95,0.99"
TARGET = {"theta": 0.9, "wrong_per_100": 2.0, "ceiling_share": 0.95, "exact_runs_car": 0.95}
COUNTS = ("manual_commands", "autonomous_commands", "wrong_autonomous", "tasks_completed", "tasks_abandoned",
          "accepted", "looks")


def mission(checkpoint: str, dataset: str, theta: float | None, episodes: int, seed: int) -> dict:
  """One mission's counts: the trusting operator at ``theta`` (None: the visual one)."""
  calibration = CAL.load_calibration(checkpoint, dataset)
  operator = O.VISUAL if theta is None else O.operator_config("trusting", trust_theta=theta)
  record = E.evaluate_car(_predictor(checkpoint), dataset, episodes, seed=seed, operator=operator,
                          calibration=calibration)
  return {"car": record["car"], "sim_time_s": record["sim_time_s"], **{k: record[k] for k in COUNTS}}


_PREDICTORS: dict = {}


def _predictor(checkpoint: str):
  if checkpoint not in _PREDICTORS:   # one per process: a worker runs many missions of one model
    _PREDICTORS[checkpoint] = P.load_predictor(checkpoint)
  return _PREDICTORS[checkpoint]


def pooled(missions: list[dict]) -> dict:
  """CAR (mean and spread over the missions), wrong autonomous commands per 100 commands and tasks per
  simulated hour, pooled over the missions."""
  import numpy as np  # pylint: disable=g-import-not-at-top
  total = {k: sum(m[k] for m in missions) for k in COUNTS + ("sim_time_s",)}
  commands = total["manual_commands"] + total["autonomous_commands"]
  cars = [m["car"] for m in missions]
  return {"car": float(np.mean(cars)), "car_std": float(np.std(cars)), "seeds": len(missions),
          "wrong_per_100": 100.0 * total["wrong_autonomous"] / max(commands, 1),
          "tasks_per_h": 3600.0 * total["tasks_completed"] / max(total["sim_time_s"], 1e-9), "commands": commands,
          **{k: total[k] for k in COUNTS}}


def sweep(checkpoints: dict, thetas, episodes: int, seeds, jobs: int = 1) -> dict:
  """Per dataset, the trusting operator at each theta and the visual one, pooled over ``seeds``."""
  work = [(name, theta, seed) for name in checkpoints for theta in [*thetas, None] for seed in seeds]
  if jobs > 1:
    with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
      futures = [pool.submit(mission, checkpoints[n], n, t, episodes, s) for n, t, s in work]
      done = [f.result() for f in futures]
  else:
    done = [mission(checkpoints[n], n, t, episodes, s) for n, t, s in work]
  by = {}
  for (name, theta, _), record in zip(work, done):
    by.setdefault((name, theta), []).append(record)
  results = {}
  for name in checkpoints:
    ceiling = _ceilings(name, thetas)
    rows = []
    for theta in thetas:
      upper, scene = ceiling[theta]["type_past"], ceiling[theta]["scene_past"]
      rows.append({"operator": "trusting", "theta": theta, **pooled(by[(name, theta)]),
                   "ceiling_car": upper["car"], "ceiling_wrong_per_100": upper["wrong_per_100"],
                   "ceiling_car_scene": scene["car"], "ceiling_wrong_per_100_scene": scene["wrong_per_100"]})
      r = rows[-1]
      print(f"{name} theta {theta:.2f}: CAR {r['car']:.3f} (ceiling {r['ceiling_car']:.3f}), wrong/100 "
            f"{r['wrong_per_100']:.2f}, {r['tasks_per_h']:.0f} tasks/h", flush=True)
    rows.append({"operator": "visual", "theta": None, **pooled(by[(name, None)]), "ceiling_car": None,
                 "ceiling_car_scene": None})
    results[name] = rows
  return results


def _ceilings(dataset: str, thetas) -> dict:
  """Per theta, the hand-over ceiling with the type and the past known (``type_past``: the upper bound, the
  targets' reference) and with only what perfect perception of the frames and the past give (``scene_past``)."""
  from sats_jax.data import handover  # pylint: disable=g-import-not-at-top
  return {theta: {info: handover.handover_ceiling(dataset, theta, information=info)
                  for info in ("type_past", "scene_past")} for theta in thetas}


def verdict(rows: list[dict], dataset: str) -> dict:
  """Whether the theta = 0.9 row meets its targets (``TARGET``)."""
  row = next((r for r in rows if r["operator"] == "trusting" and r["theta"] == TARGET["theta"]), None)
  if row is None:
    return {"checked": False}
  out = {"checked": True, "wrong_ok": row["wrong_per_100"] <= TARGET["wrong_per_100"],
         "ceiling_ok": row["car"] >= TARGET["ceiling_share"] * row["ceiling_car"]}
  if dataset in ("wb", "pb"):
    out["exact_runs_ok"] = row["car"] >= TARGET["exact_runs_car"]
  out["met"] = all(v for k, v in out.items() if k.endswith("_ok"))
  return out


def markdown(record: dict) -> str:
  f = common.fmt
  t = TARGET
  lines = ["# Handing over on the number alone: the trusting operator against the hand-over ceiling (beyond the paper)",
           "",
           f"Simulated operators (assumptions in trust.json); {record['episodes']} tasks on each of seeds "
           f"{', '.join(map(str, record['seeds']))} per theta (the same tasks). `trusting` runs the row with the "
           "longest accept length n*(theta) (the most steps whose calibrated P(all right) >= theta, at least "
           "match_steps or the whole row) for n* steps, unchecked; `visual` checks its plan and ignores p. The "
           "ceiling is the CAR of an operator that hands over exactly the steps whose true probability under the "
           "generator is >= theta (exact, `sats_jax.data.handover`): knowing the sequence type and the past (the "
           "upper bound the targets use), and knowing only what perfect perception of the frames and the past give "
           "(background, builder slot; `scene`).", "",
           f"Target at theta = {t['theta']}: at most {t['wrong_per_100']:g} wrong autonomous commands per 100 "
           f"commands and CAR >= {t['ceiling_share']} x the ceiling (wb, pb: also CAR >= {t['exact_runs_car']}).", ""]
  for name, rows in record["results"].items():
    v = record["verdicts"][name]
    lines += [f"## {name}" + ("" if not v.get("checked") else (" (target met)" if v["met"] else " (target not met)")),
              "", "| operator | theta | CAR | ceiling CAR (type + past / scene + past) | wrong autonomous / 100 commands "
              "(ceiling) | tasks / h | accepted |", "|---|---|---|---|---|---|---|"]
    for row in rows:
      theta = "-" if row["theta"] is None else f"{row['theta']:.2f}"
      ceiling = "-" if row["ceiling_car"] is None else f"{f(row['ceiling_car'])} / {f(row['ceiling_car_scene'])}"
      wrong = f(row["wrong_per_100"], 2) + ("" if row["ceiling_car"] is None else
                                            f" ({f(row['ceiling_wrong_per_100'], 2)})")
      lines.append(f"| {row['operator']} | {theta} | {f(row['car'])} ± {f(row['car_std'])} | {ceiling} | {wrong} | "
                   f"{f(row['tasks_per_h'], 0)} | {row['accepted']} |")
    lines.append("")
  lines.append("`trust.png`: per dataset, CAR and its ceiling, and wrong commands per 100, against theta.")
  return "\n".join(lines)


def figure(record: dict):
  names = list(record["results"])
  fig, axes = plots.grid(1, len(names), size=(4.6, 3.8))
  for i, name in enumerate(names):
    rows = [r for r in record["results"][name] if r["operator"] == "trusting"]
    x = [r["theta"] for r in rows]
    plots.curves(axes[0, i], x, {"CAR (trusting)": [r["car"] for r in rows],
                                 "ceiling (type + past)": [r["ceiling_car"] for r in rows],
                                 "ceiling (scene + past)": [r["ceiling_car_scene"] for r in rows]},
                 "theta (confidence of the accept length)", f"{name}",
                 twin={"wrong autonomous / 100 commands": [r["wrong_per_100"] for r in rows]})
  return fig


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--datasets", default="gm,real,wb,pb", help="comma-separated: gm, real, wb, pb")
  parser.add_argument("--checkpoint", action="append", default=[], help="DIR, or NAME=DIR (default: shipped)")
  parser.add_argument("--thetas", default=THETAS, help="comma-separated confidences in [0, 1]")
  parser.add_argument("--episodes", type=int, default=40, help="tasks per mission")
  parser.add_argument("--seeds", default="0,1,2", help="the missions' seeds (held out: < 10000)")
  parser.add_argument("--jobs", type=int, default=1, help="missions run in this many processes at once")
  parser.add_argument("--quick", action="store_true", help="a fitted copy of the gm bundle, 2 thetas, 2 tasks")
  parser.add_argument("--out-dir", default=None, help="default: experiments/results (quick: out/experiments)")
  args = parser.parse_args(argv)
  try:
    thetas = [float(t) for t in args.thetas.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
  except ValueError:
    parser.error(f"--thetas and --seeds must be comma-separated numbers, got {args.thetas!r}, {args.seeds!r}")
  if not all(0.0 <= t <= 1.0 for t in thetas):
    parser.error(f"--thetas must be in [0, 1], got {thetas}")
  if any(s >= CAL.TRAINING_SEED_BASE or s < 0 for s in seeds):
    parser.error(f"--seeds must be held out: 0 <= seed < {CAL.TRAINING_SEED_BASE}, got {seeds}")
  if args.episodes < 1 or args.jobs < 1:
    parser.error("--episodes and --jobs must be >= 1")
  datasets = [d.strip() for d in args.datasets.split(",") if d.strip()]
  scratch = tempfile.TemporaryDirectory()
  try:
    if args.quick:
      datasets, thetas, seeds, args.episodes = ["gm"], [0.5, 0.9], [0], 2
      copy = CR.quick_copy(scratch.name)
      CAL.save_calibration(copy, E.fit_calibration(P.load_predictor(copy), "gm", 3,
                                                     params_sha256=CAL.params_sha256(copy)))
      checkpoints = {"gm": copy}
    else:
      checkpoints = CR.checkpoints_for(args.checkpoint, datasets)
    for name in datasets:
      if CAL.load_calibration(checkpoints[name], name) is None:
        raise SystemExit(f"trust.py: error: {checkpoints[name]} has no {name} calibration: run "
                         f"`python experiments/calibration.py --fit --datasets {name}` first")
    results = sweep(checkpoints, thetas, args.episodes, seeds, args.jobs)
  finally:
    scratch.cleanup()
  record = {**common.header(args.quick), **E.operator_record(O.operator_config("trusting")),
            "episodes": args.episodes, "seeds": seeds, "thetas": thetas, "target": TARGET,
            "checkpoints": {n: BU.display_path(checkpoints[n]) for n in datasets},
            "results": results, "verdicts": {n: verdict(results[n], n) for n in results}}
  common.write_with_figures(NAME, record, markdown(record), {f"{NAME}.png": figure(record)}, args.quick, args.out_dir)
  return 0


if __name__ == "__main__":
  sys.exit(main())
