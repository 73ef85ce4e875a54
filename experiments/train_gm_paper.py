"""The ``paper`` network trained on ``gm`` at 64x64 against the clock, then scored.

  python experiments/train_gm_paper.py --time-limit 450 --bf16 --car-episodes 40   # one H100, < 10 min
  JAX_PLATFORMS=cpu python experiments/train_gm_paper.py --quick         # the runner on the CPU

Steps, each timed:

1. ``gm`` at the paper's size (100 instances x 22 types, 64x64), generated
   with MJX (``sats generate``'s library call) unless ``--data`` holds it.
2. ``sats train --config paper`` (``train.train_and_evaluate``) on the 80%
   training split, evaluated every ``--eval-every`` steps on the held-out 20%
   (full windows, t >= c), stopped by ``--time-limit`` (evaluated and
   checkpointed there).  ``seconds_to_target`` maps each of a few held-out
   future-action accuracies ("0.75" ... "0.82") to the training clock
   (``elapsed_s``, compile included) at the first evaluation that reached it,
   or null.  The target is 0.81 within 480 s: 97 % of the 0.838 that no
   predictor can exceed on this metric (``experiments/accuracy_ceiling.py``).
   That bound knows the sequence type, the operator's intent; a predictor
   that watches the whole episode without it cannot pass 0.798
   (``accuracy_ceiling.py --memory 64``), so the target is out of reach of
   any model of this input: ``experiments/data_scaling.py`` measures where
   the network stands against both.
3. With ``--car-episodes N``: the trained model in the loop (``evaluate_car``,
   a simulated ``visual`` operator, N gm tasks) and the HMM baseline on the
   same held-out windows (``evaluate_hmm``), written as ``car_gm_paper.json``
   and ``hmm_gm_paper.json`` beside the training result (``car.json`` is
   ``experiments/car.py``'s, with the shipped models).

Writes ``train_gm_paper.json`` (+ ``.md`` and the training curve PNG) under
``experiments/results/`` (``out/experiments`` with ``--quick``).  The
accuracy ceiling of the metric (``experiments/accuracy_ceiling.py``) is copied
in when its JSON exists, so the number reads against what is attainable.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402

THRESHOLDS = ("0.75", "0.78", "0.80", "0.81", "0.82")
TARGET, TARGET_S = "0.81", 480.0


def _first_at(evals: list[dict], threshold: float):
  for r in evals:
    if r.get("action_accuracy", 0.0) >= threshold:
      return r["elapsed_s"]
  return None


def summarize(workdir: Path, batch_size: int) -> dict:
  """The training numbers from a workdir's ``metrics.jsonl``."""
  from sats_jax.model import report  # pylint: disable=g-import-not-at-top
  records = report.read_metrics(workdir)
  evals = [r for r in records if r["split"] == "eval"]
  rates = sorted(r["samples_per_s"] for r in records if r["split"] == "train" and r.get("samples_per_s"))
  rate = rates[len(rates) // 2] if rates else None
  last = evals[-1] if evals else {}
  return {
      "heldout_future_action_accuracy": last.get("action_accuracy"),
      "heldout_future_action_accuracy_per_step": last.get("action_accuracy_per_step"),
      "heldout_acss_pixel_accuracy": last.get("acss_pixel_accuracy"),
      "heldout_fg_dice": last.get("fg_dice"),
      "heldout_examples": last.get("examples"),
      "final_step": last.get("step"),
      "train_seconds": last.get("elapsed_s"),
      "seconds_to_target": {t: _first_at(evals, float(t)) for t in THRESHOLDS},
      "samples_per_s": rate,
      "step_ms": 1e3 * batch_size / rate if rate else None,
      "evaluations": [{k: r.get(k) for k in ("step", "elapsed_s", "action_accuracy", "acss_pixel_accuracy",
                                              "fg_dice", "loss")} for r in evals],
  }


def peak_memory_gb():
  import jax  # pylint: disable=g-import-not-at-top
  stats = jax.local_devices()[0].memory_stats() or {}
  peak = stats.get("peak_bytes_in_use")
  return peak / 2**30 if peak else None


def markdown(record: dict) -> str:
  f = common.fmt
  lines = ["# The paper network on gm, 64x64, against the clock", "",
           f"Device: {record['device_kind']}; config `{record['config']}` ({record['dtype']} compute), batch "
           f"{record['batch_size']}, lr {record['learning_rate']}, time limit {record['time_limit_s']} s.", "",
           "| quantity | ours | paper |", "|---|---|---|",
           f"| held-out future-action accuracy | {f(record['heldout_future_action_accuracy'])} | ~0.95 (see note) |",
           f"| seconds to {TARGET} (target: {TARGET_S:.0f}) | {f(record['seconds_to_target'][TARGET], 0)} "
           "| 30-35 h to train (GTX 1080 Ti) |",
           f"| training samples/s | {f(record['samples_per_s'], 1)} | - |",
           f"| step (ms) | {f(record['step_ms'], 1)} | - |",
           f"| peak GPU memory (GB) | {f(record['peak_memory_gb'], 2)} | - |",
           f"| held-out ACSS pixel accuracy | {f(record['heldout_acss_pixel_accuracy'])} | - |",
           f"| held-out FG Dice | {f(record['heldout_fg_dice'])} | - |"]
  ceiling = record.get("accuracy_ceiling")
  if ceiling:
    lines.append(f"| ceiling of the metric (oracle upper bound) | {f(ceiling.get('oracle_upper_bound_accuracy'))} | - |")
  lines += ["", "Seconds (training clock, compile included) to reach each held-out accuracy: "
            + ", ".join(f"{t}: {f(s, 0)}" for t, s in record["seconds_to_target"].items()) + ".", "",
            "Note: the paper's ~95% (IV-E-2) points at the last column of its Table 1, the command "
            "automation rate; our metric is the argmax of the predicted action at each of the L future "
            "steps against the ground truth, over held-out windows."]
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--data", default="out/data/gm_paper", help="gm dataset folder (generated if missing)")
  parser.add_argument("--workdir", default="out/runs/gm_paper")
  parser.add_argument("--time-limit", type=float, default=420.0, help="training seconds (compile included)")
  parser.add_argument("--steps", type=int, default=100_000)
  parser.add_argument("--batch-size", type=int, default=64)
  parser.add_argument("--learning-rate", type=float, default=None, help="default: the config's (paper 1e-4)")
  parser.add_argument("--bf16", action="store_true")
  parser.add_argument("--eval-every", type=int, default=500)
  parser.add_argument("--eval-examples", type=int, default=2048)
  parser.add_argument("--car-episodes", type=int, default=0, help="then run the CAR mission and the HMM (0: skip)")
  parser.add_argument("--quick", action="store_true", help="the small config on a tiny 16x16 gm set (CPU)")
  parser.add_argument("--out-dir", default=None)
  args = parser.parse_args(argv)

  from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
  from sats_jax.model import configs as C  # pylint: disable=g-import-not-at-top
  from sats_jax.model import train as T  # pylint: disable=g-import-not-at-top

  name, size, instances = ("small", 16, 2) if args.quick else ("paper", 64, None)
  overrides = {"image_size": size, "eval_every": args.eval_every, "eval_examples": args.eval_examples,
               "checkpoint_every": 10**9}
  if args.bf16:
    overrides["dtype"] = "bfloat16"
  if args.learning_rate is not None:
    overrides["learning_rate"] = args.learning_rate
  config = C.get_config(name, **overrides)

  data = Path(args.data if not args.quick else "out/data/gm_quick16")
  dataset, generated_s = common.dataset_or_generate(
      data, G.GenerateConfig(dataset="gm", instances=instances, image_size=size,
                             backend="cpu" if args.quick else "mjx"))
  stats = dataset.stats()

  workdir = Path(args.workdir if not args.quick else "out/runs/gm_quick16")
  if workdir.exists():
    shutil.rmtree(workdir)   # a fresh run: the clock must start at step 0
  steps = 6 if args.quick else args.steps
  T.train_and_evaluate(config, str(data), str(workdir), steps=steps, batch_size=args.batch_size,
                       time_limit_s=args.time_limit, progress=True)

  record = {**common.header(args.quick), "config": name, "dtype": config.model.dtype,
            "batch_size": args.batch_size, "learning_rate": config.train.learning_rate,
            "min_context": config.train.min_context, "time_limit_s": args.time_limit,
            "dataset": {"name": "gm", "dir": str(data), "generated_s": generated_s,
                        **{k: stats[k] for k in ("sequences", "sequence_types", "actions_total") if k in stats}},
            **summarize(workdir, args.batch_size), "peak_memory_gb": peak_memory_gb()}
  ceiling = common.RESULTS / "accuracy_ceiling_gm.json"
  if ceiling.is_file():
    c = json.loads(ceiling.read_text())
    record["accuracy_ceiling"] = {k: v for k, v in c.items() if "accuracy" in k and not isinstance(v, list)}
  folder = common.write("train_gm_paper", record, markdown(record), args.quick, args.out_dir)
  curve = workdir / "training_curve.png"
  if curve.is_file():
    shutil.copyfile(curve, folder / "train_gm_paper_curve.png")

  if args.car_episodes:
    from sats_jax.assist import evaluate as E  # pylint: disable=g-import-not-at-top
    from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
    predictor = P.load_predictor(workdir)
    t1 = time.perf_counter()
    car = E.evaluate_car(predictor, "gm", episodes=args.car_episodes, seed=0)
    car.update({"checkpoint": str(workdir), "seconds": time.perf_counter() - t1, "operators": "simulated"})
    common.write("car_gm_paper", {**common.header(args.quick), **car}, f"# CAR on gm\n\nCAR {common.fmt(car['car'])} "
                 f"(paper: 0.9342 over its datasets), {args.car_episodes} tasks, simulated visual operator.",
                 args.quick, args.out_dir)
    hmm = E.evaluate_hmm(str(data), predictor=predictor, max_windows=4096, batch_size=64)
    common.write("hmm_gm_paper", {**common.header(args.quick), **hmm},
                 f"# HMM vs SATS on gm held-out windows\n\nHMM {common.fmt(hmm['hmm_accuracy'])} (paper 0.3687), "
                 f"SATS argmax {common.fmt(hmm.get('sats_argmax_accuracy'))}, top-1 suggestion "
                 f"{common.fmt(hmm.get('sats_top1_accuracy'))}.", args.quick, args.out_dir)
  return 0


if __name__ == "__main__":
  sys.exit(main())
