"""The hand-over ceiling: the CAR of an operator who hands over exactly what the generator makes >= theta likely.

  python experiments/handover_ceiling.py                              # 4 datasets x 6 thetas x 2 information sets
  python experiments/handover_ceiling.py --datasets gm --thetas 0.9 --information type_past

``sats_jax.data.handover.handover_ceiling`` plays, exactly (every run-length
vector of every type, the rails test included), the ``trusting`` operator's
rule with TRUE probabilities in place of the model's calibrated ones: before
each manual command, hand over the most probable next n* actions, n* the
largest m <= L whose probability is >= theta, when n* >= match_steps or they
reach the drop; wrong actions are undone by hand as the mission does.  The
CAR and the wrong autonomous commands per 100 commands it reaches bound what
the trusting operator can reach with any model at that theta
(``type_past``: type + whole past, the information of the accuracy ceiling's
upper bound); ``scene_past`` (background, builder slot + whole past, no type)
is the tighter bound a model that sees every frame of the task could reach.
CPU, NumPy; about a minute for everything.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402
from sats_jax.data import handover as H  # noqa: E402

NAME = "handover_ceiling"


def markdown(record: dict) -> str:
  f = common.fmt
  s = record["settings"]
  lines = [
      "# Hand-over ceiling: CAR and wrong autonomous commands of the exact-probability trusting operator", "",
      f"Exact expectation over the generator (no Monte Carlo): before each manual command the operator hands over "
      f"the most probable next n* actions, n* the largest m <= {s['horizon']} (the model's L) whose TRUE "
      f"probability is >= theta, when n* >= {s['match_steps']} or they reach the drop; the first "
      f"{s['min_context']} actions of a task by hand; wrong actions undone by hand (the mission's accounting). "
      "CAR = E[autonomous] / E[commands]; wrong per 100 = 100 E[wrong autonomous] / E[commands]. "
      f"Worst prior mass outside the enumerated run lengths: {max(r['dropped'] for r in record['rows']):.1e}. "
      f"Total {record['seconds_total']:.0f} s on one CPU core.", "",
  ]
  for info in record["information"]:
    rows = [r for r in record["rows"] if r["information"] == info]
    thetas = sorted({r["theta"] for r in rows})
    lines += [f"## `{info}`: {H.DESCRIPTION[info]}", "",
              "| dataset | " + " | ".join(f"theta {t:g}" for t in thetas) + " | seconds |",
              "|---|" + "---|" * (len(thetas) + 1)]
    for ds in record["datasets"]:
      cells = {r["theta"]: r for r in rows if r["dataset"] == ds}
      seconds = sum(r["seconds"] for r in cells.values())
      lines.append(f"| {ds} | " + " | ".join(f"{f(cells[t]['car'])} / {f(cells[t]['wrong_per_100'], 2)}"
                                             for t in thetas) + f" | {seconds:.1f} |")
    lines += ["", "Cells: CAR / wrong autonomous commands per 100 commands.", ""]
  return "\n".join(lines)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--datasets", default="gm,real,wb,pb")
  p.add_argument("--thetas", default="0.5,0.7,0.8,0.9,0.95,0.99")
  p.add_argument("--information", default=",".join(H.INFORMATION))
  p.add_argument("--match-steps", type=int, default=3)
  p.add_argument("--horizon", type=int, default=H.MODEL_HORIZON)
  p.add_argument("--min-context", type=int, default=0)
  p.add_argument("--out", default=None, help="folder for handover_ceiling.json / .md (default experiments/results)")
  args = p.parse_args(argv)
  datasets = args.datasets.split(",")
  thetas = [float(t) for t in args.thetas.split(",")]
  information = args.information.split(",")
  rows, start = [], time.perf_counter()
  for info in information:
    for ds in datasets:
      for theta in thetas:
        t0 = time.perf_counter()
        r = H.handover_ceiling(ds, theta, args.match_steps, information=info, horizon=args.horizon,
                               min_context=args.min_context)
        r["seconds"] = time.perf_counter() - t0
        rows.append(r)
        print(f"{info} {ds} theta {theta:g}: CAR {r['car']:.4f}, wrong/100 {r['wrong_per_100']:.3f} "
              f"({r['seconds']:.1f} s)", flush=True)
  record = {
      **common.header(False),
      "datasets": datasets,
      "thetas": thetas,
      "information": information,
      "settings": {"match_steps": args.match_steps, "horizon": args.horizon, "min_context": args.min_context},
      "rows": rows,
      "seconds_total": time.perf_counter() - start,
      "method": ("exact: run lengths = rounded normals (mu +- 6 sigma) conditioned on sequences._inside, as a "
                 "Markov chain over (run, start position, steps done, length bounds); values of knowledge states "
                 "memoised; the ceiling operator's rule and the mission's undo accounting (handover module "
                 "docstring)"),
  }
  common.write(NAME, record, markdown(record), False, args.out)
  return 0


if __name__ == "__main__":
  sys.exit(main())
