"""Calibrated suggestion probabilities (beyond the paper): the fit, and its held-out reliability and coverage.

  python experiments/calibration.py --fit --datasets gm,wb,pb,real     # fit each shipped model's map, then evaluate
  python experiments/calibration.py --datasets gm,wb,pb,real           # evaluate the stored maps (held out)
  python experiments/calibration.py --quick                            # CPU, ~1 min: a copy of the gm bundle

A dataset's fit runs 240 tasks of simulated missions, its held-out evaluation 120.

What a shown p means (``sats_jax.assist.calibration``): ``whole``, the
chance that a suggestion's executable actions (up to its first D) are what
the operator intends next; ``prefix``, that its first min(3, len) are (the
next move: the list's rows are distinct in it); ``steps``, for every step m
of every row, that its first m are (what an accept length n* is read from,
reported per bucket of m: 1-3, 4-8, 9-20).  Per
dataset, with its shipped model (``bundle.bundled_for``; ``real``: the gm
one) or ``--checkpoint NAME=DIR``:

1. ``--fit``: a ``visual`` simulated operator's mission of ``--fit-episodes``
   tasks on a training seed (``--fit-seed``, >= 10000), every list it looked
   at and what came true; the monotone map of each event and the conformal
   scores are fitted on it and stored in the model's ``calibration.json``
   (``sats evaluate calibration --fit``, the same function).
2. The held-out mission: ``--episodes`` tasks on a fresh seed (``--seed``,
   < 10000), the same operator: ECE (10 bins) and Brier score of each event
   before and after the map, sharpness (the std of the shown p), the top
   suggestion's p histogram, and for coverage 0.8 / 0.9 / 0.95 the
   empirical coverage and mean / 95th-percentile list length of the
   conformal lists (``sats evaluate calibration``, the same function).

Writes ``calibration.json`` (per dataset the ``sats evaluate calibration``
record: ``events.whole``, ``events.prefix``, ``events.steps``, ``coverage``),
``calibration.md`` and ``calibration_reliability.png`` (per dataset, a
reliability diagram per event, raw and calibrated).  ``--quick`` fits and evaluates a temporary copy
of the gm bundle on 3 tasks each (the shipped bundle is not touched); it
checks the runner, nothing else.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402
from sats_jax import plots  # noqa: E402
from sats_jax.assist import bundle as BU  # noqa: E402
from sats_jax.assist import calibration as CAL  # noqa: E402
from sats_jax.assist import evaluate as E  # noqa: E402
from sats_jax.assist import operators as O  # noqa: E402
from sats_jax.assist import predictor as P  # noqa: E402

NAME = "calibration"
TARGET_ECE = 0.05
TARGET_STEPS_ECE, TARGET_STEPS_BUCKET_ECE = 0.03, 0.05
TARGET_NEXT_MOVE = {"level": 0.9, "tolerance": 0.02, "mean_length": 3.0}   # the prefix event's conformal list


def checkpoints_for(values, datasets) -> dict:
  """``NAME=DIR`` flags (or one DIR for all) over the shipped bundles of ``datasets``."""
  given = dict(v.split("=", 1) for v in values if "=" in v)
  single = [v for v in values if "=" not in v]
  out = {}
  for name in datasets:
    path = given.get(name) or (single[0] if single else BU.bundled_for(name))
    if path is None:
      raise SystemExit(f"calibration.py: error: no shipped model for {name}: pass --checkpoint {name}=DIR")
    out[name] = str(path)
  return out


def quick_copy(scratch) -> str:
  """A copy of the shipped gm bundle under ``scratch`` (``--quick`` fits it; the shipped one is not touched)."""
  copy = Path(scratch) / "gm_copy"
  shutil.copytree(BU.bundled_for("gm"), copy)
  return str(copy)


def run_dataset(name: str, checkpoint: str, args, header: dict) -> dict:
  """Fits (with ``--fit``) and evaluates one dataset; returns its record.

  ``header``: the run's provenance, taken before anything is written: a fit writes the model's
  calibration.json, which a later ``git status`` would count as a change of the tree (``-dirty``).
  """
  predictor = P.load_predictor(checkpoint)
  timings = {}
  if args.fit:
    t0 = time.perf_counter()
    calibration = E.fit_calibration(predictor, name, args.fit_episodes, seed=args.fit_seed, k=args.k,
                                      params_sha256=CAL.params_sha256(checkpoint))
    CAL.save_calibration(checkpoint, calibration, header)
    timings["fit_s"] = time.perf_counter() - t0
    print(f"{name}: fitted on seed {args.fit_seed} ({calibration.info['looks']} looks) in {timings['fit_s']:.0f} s; "
          f"wrote {BU.display_path(CAL.calibration_path(checkpoint))}", flush=True)
  calibration = CAL.load_calibration(checkpoint, name)
  if calibration is None:
    raise SystemExit(f"calibration.py: error: {checkpoint} has no {name} calibration: run with --fit")
  t0 = time.perf_counter()
  record = E.evaluate_calibration(predictor, calibration, name, args.episodes, args.seed, k=args.k,
                                    levels=args.levels)
  timings["evaluate_s"] = time.perf_counter() - t0
  for event in CAL.ALL_EVENTS:
    r = record["events"][event]
    print(f"{name} {event:6s}: ECE {r['ece_raw']:.3f} -> {r['ece']:.3f}, Brier {r['brier_raw']:.3f} -> "
          f"{r['brier']:.3f}, sharpness {r['sharpness']:.3f} ({r['n']} rows)", flush=True)
  buckets = record["events"][CAL.STEP_EVENT]["buckets"]
  print(f"{name} steps per bucket of m: " + ", ".join(f"{b} ECE {v['ece']:.3f} ({v['n']})" for b, v in buckets.items()))
  h = record["events"][CAL.STEP_EVENT]["handover"]
  print(f"{name} hand-over at {h['confidence']:g}: {h['handed_over']:.3f} of the rows, mean n* "
        f"{h['mean_accept_steps']:.2f}, all right {h['right']:.3f}")
  return {"checkpoint": BU.display_path(checkpoint), **record, "timings_s": timings}


def markdown(record: dict) -> str:
  lines = ["# Calibrated suggestion probabilities (beyond the paper)", "",
           f"Simulated `visual` operator (assumptions in calibration.json); held-out missions of "
           f"{record['episodes']} tasks on seed {record['seed']}; maps fitted on training seeds "
           f"(>= {CAL.TRAINING_SEED_BASE}). Top-{record['k']} lists; ECE over {CAL.BINS} equal bins; "
           "sharpness: the std of the shown p.", "",
           "whole: a suggestion's actions up to its first drop are what the operator intends next; "
           "prefix: its first min(3, len) are; steps: for every row and step m, its first m are (one event per "
           "row and step: what a row's accept length n* is read from).", "",
           "| dataset | event | rows | base rate | ECE raw | ECE | Brier raw | Brier | sharpness | top-1 ECE |",
           "|---|---|---|---|---|---|---|---|---|---|"]
  f = common.fmt
  for name, r in record["results"].items():
    for event in CAL.ALL_EVENTS:
      e = r["events"][event]
      lines.append(f"| {name} | {event} | {e['n']} | {f(e['base_rate'])} | {f(e['ece_raw'])} | {f(e['ece'])} | "
                   f"{f(e['brier_raw'])} | {f(e['brier'])} | {f(e['sharpness'])} | {f(e.get('ece_top1'))} |")
  lines += ["", f"The steps event per bucket of m (target: pooled ECE <= {TARGET_STEPS_ECE}, each bucket <= "
            f"{TARGET_STEPS_BUCKET_ECE}):", "", "| dataset | m | events | base rate | ECE raw | ECE |", "|---|---|---|---|---|---|"]
  for name, r in record["results"].items():
    for bucket, b in r["events"][CAL.STEP_EVENT]["buckets"].items():
      lines.append(f"| {name} | {bucket} | {b['n']} | {f(b['base_rate'])} | {f(b['ece_raw'])} | {f(b['ece'])} |")
  lines += ["", "The hand-over an operator who trusts the number meets on the same looks: the rows whose accept "
            "length n*(theta) is at least 1, their mean n*, and how often all n* of their actions came true (a "
            "number that does not mislead keeps it at theta or above):", "",
            "| dataset | theta | rows handing over | mean n* | all n* right | looks with one |", "|---|---|---|---|---|---|"]
  for name, r in record["results"].items():
    h = r["events"][CAL.STEP_EVENT]["handover"]
    lines.append(f"| {name} | {h['confidence']:g} | {f(h['handed_over'])} | {f(h['mean_accept_steps'], 2)} | "
                 f"{f(h['right'])} | {f(h['looks_with_handover'])} |")
  lines += ["", f"Target: held-out ECE <= {TARGET_ECE} for the whole and prefix events. What bounds the top suggestion's p: "
            "calibrated, its mean is the share of looks whose top row came true, at most the share whose list "
            "holds the truth at all:", ""]
  for name, r in record["results"].items():
    lines.append(f"- {name}: the top-{record['k']} list holds the whole event's truth in "
                 f"{f(r['events']['whole']['coverage_cap'])} of held-out looks, the prefix event's in "
                 f"{f(r['events']['prefix']['coverage_cap'])}; top-1 p histogram (10 bins) whole "
                 f"{r['events']['whole']['top1_histogram']}, prefix {r['events']['prefix']['top1_histogram']}.")
  t = TARGET_NEXT_MOVE
  lines += ["",
            "Conformal lists (split conformal, threshold fitted on the training-seed looks; at least the top row). "
            f"Target for the prefix event (the next move) on gm and real: coverage {t['level']} within "
            f"{t['tolerance']}, mean length <= {t['mean_length']:g} rows of at most {record['k']}; the capped list's "
            "coverage bounds what any threshold reaches:", "",
            "| dataset | level | event | empirical coverage | mean length | p95 length | capped list's coverage |",
            "|---|---|---|---|---|---|---|"]
  for name, r in record["results"].items():
    for key, c in r["coverage"].items():
      for event in ("whole", "prefix"):
        entry = r["events"][event]["coverage"][key]
        lines.append(f"| {name} | {key} | {event} | {f(entry['empirical'])} | {f(entry['mean_length'], 2)} | "
                     f"{f(entry['p95_length'], 0)} | {f(r['events'][event]['coverage_cap'])}"
                     + ("" if entry["reachable"] else " (level unreachable: the whole capped list)") + " |")
  lines += ["", "What the generator allows on the same held-out looks (exact, `sats_jax.data.handover`): the smallest "
            "mean list that holds the next move at each level, uncapped / with at most k rows, and the best coverage "
            f"of any {record['k']}-row list, knowing the sequence type and the past, or only the scene and the past:",
            "", "| dataset | information | level | smallest mean length | capped | best k-row coverage |",
            "|---|---|---|---|---|---|"]
  for name, r in record["results"].items():
    ref = r.get("next_move_reference", {})
    for information in ("type_past", "scene_past"):
      for key, o in ref.get(information, {}).items():
        capped = "unreachable" if o["smallest_mean_length_capped"] is None else f(o["smallest_mean_length_capped"], 2)
        lines.append(f"| {name} | {information} | {key} | {f(o['smallest_mean_length'], 2)} | {capped} | "
                     f"{f(o['capped_coverage'])} |")
  lines += ["", "`calibration_reliability.png`: per dataset and event, the share of rows that came true per bin of "
            "the raw (grey) and calibrated (blue) p; orange: rows per calibrated bin."]
  return "\n".join(lines)


def figure(record: dict):
  names = list(record["results"])
  fig, axes = plots.grid(len(names), len(CAL.ALL_EVENTS), size=(4.2, 4.0))
  for i, name in enumerate(names):
    for j, event in enumerate(CAL.ALL_EVENTS):
      e = record["results"][name]["events"][event]
      plots.reliability(axes[i, j], e["bins_raw"], e["bins"],
                        f"{name}, {event}: ECE {e['ece_raw']:.3f} raw -> {e['ece']:.3f}")
  return fig


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--datasets", default="gm,wb,pb,real", help="comma-separated: gm, real, wb, pb")
  parser.add_argument("--checkpoint", action="append", default=[], help="DIR, or NAME=DIR per dataset "
                                                                        "(default: the shipped bundles)")
  parser.add_argument("--fit", action="store_true", help="fit each model's map first (writes its calibration.json)")
  parser.add_argument("--fit-episodes", type=int, default=240, help="tasks of the training-seed mission")
  parser.add_argument("--fit-seed", type=int, default=CAL.TRAINING_SEED_BASE)
  parser.add_argument("--episodes", type=int, default=120, help="tasks of the held-out mission")
  parser.add_argument("--seed", type=int, default=1, help="the held-out mission's seed (< 10000)")
  parser.add_argument("--k", type=int, default=5, help="suggestions per list (the conformal list's cap)")
  parser.add_argument("--levels", default=",".join(f"{v:g}" for v in CAL.LEVELS),
                      help="coverage levels of the conformal lists, comma-separated in (0, 1)")
  parser.add_argument("--quick", action="store_true", help="a copy of the gm bundle, 3 tasks each (plumbing only)")
  parser.add_argument("--out-dir", default=None, help="default: experiments/results (quick: out/experiments)")
  args = parser.parse_args(argv)
  if args.episodes < 1 or args.fit_episodes < 1:
    parser.error("--episodes and --fit-episodes must be >= 1")
  try:
    args.levels = tuple(sorted({float(v) for v in args.levels.split(",")}))
  except ValueError:
    parser.error(f"--levels must be comma-separated numbers, got {args.levels!r}")
  if not all(0 < v < 1 for v in args.levels):
    parser.error(f"--levels must be in (0, 1), got {args.levels}")
  datasets = [d.strip() for d in args.datasets.split(",") if d.strip()]
  header = common.header(args.quick)   # before the fits write the models' calibration.json
  scratch = tempfile.TemporaryDirectory()
  try:
    if args.quick:
      datasets, args.fit, args.episodes, args.fit_episodes = ["gm"], True, 3, 3
      checkpoints = {"gm": quick_copy(scratch.name)}
    else:
      checkpoints = checkpoints_for(args.checkpoint, datasets)
    results = {name: run_dataset(name, checkpoints[name], args, header) for name in datasets}
  finally:
    scratch.cleanup()
  record = {**header, **E.operator_record(O.VISUAL), "episodes": args.episodes,
            "seed": args.seed, "fit": args.fit, "fit_episodes": args.fit_episodes if args.fit else None,
            "fit_seed": args.fit_seed if args.fit else None, "k": args.k, "target_ece": TARGET_ECE,
            "target_steps_ece": TARGET_STEPS_ECE, "target_steps_bucket_ece": TARGET_STEPS_BUCKET_ECE,
            "target_next_move": TARGET_NEXT_MOVE,
            "results": results}
  common.write_with_figures(NAME, record, markdown(record), {f"{NAME}_reliability.png": figure(record)}, args.quick,
                      args.out_dir)
  return 0


if __name__ == "__main__":
  sys.exit(main())
