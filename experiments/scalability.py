"""Scalability (paper IV-E-7): the 3-DoF world against the 4-DoF world, trained and timed side by side.

  bash benchmarks/gpu_suite.sh scalability              # one GPU: 180 s of training a world, paper-size data
  JAX_PLATFORMS=cpu python experiments/scalability.py   # CPU: 1200 s of training a world, ~50 min on 2 cores
  JAX_PLATFORMS=cpu python experiments/scalability.py --quick                 # CPU, 16x16 `small`, ~1 min

The paper trained on its 3-DoF data in 23 h and on its 4-DoF data in 33 h,
and the 4-DoF prediction took 3 % longer.  Here the 3-DoF world is the
``real`` sequence types (6 types, no rotation, the real robot's look) and the
4-DoF world is ``gm`` (22 types, P/N after the grip).  For each, one run:
generate ``--instances`` per type (``--backend``), train the ``--config``
network at ``--image-size`` for the same wall-clock budget with evaluations on the way, then time a
prediction (network forward + the decoder, the assistant's path) on held-out
windows.  Both runs happen in this process, one after the other, so their
ratios compare like with like; absolute times belong to the device they ran on.

What it can show and what it cannot: the network and the decoder have the
same shapes in both worlds (the action alphabet is always the paper's 8;
the decoder's beam is a fixed size, so more forks cost no time), so step
time and prediction time should not differ (the paper's +3 %); what grows
with the DoF is the data (more types, more actions to learn) and so the
training needed to reach a given accuracy.  That is reported as the
training time to reach ``--threshold`` held-out future-action accuracy (the
first evaluation at or above it), and the accuracy each reaches in the
budget.  Writes ``scalability.json`` and ``scalability.md``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402

NAME = "scalability"
WORLDS = (("3-DoF", "real"), ("4-DoF", "gm"))
PAPER = {"train_hours": {"3-DoF": 23, "4-DoF": 33}, "prediction_time_increase": 0.03}


def eval_curve(workdir: Path) -> list[tuple[float, int, float]]:
  """``(elapsed_s, step, held-out action accuracy)`` of every evaluation in a run's ``metrics.jsonl``."""
  rows = []
  for line in (workdir / "metrics.jsonl").read_text().splitlines():
    record = json.loads(line)
    if record.get("split") == "eval":
      rows.append((float(record["elapsed_s"]), int(record["step"]), float(record["action_accuracy"])))
  return rows


def time_to(curve, threshold: float) -> float | None:
  """Seconds of training until the first evaluation at or above ``threshold`` (None if never)."""
  for elapsed, _, accuracy in curve:
    if accuracy >= threshold:
      return elapsed
  return None


def prediction_latency(predictor, dataset, repeats: int) -> dict:
  """p50 / p99 of one robot's assistant call after a step (``assistant.steady_call``) on held-out frames
  (third call on)."""
  import jax  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import assistant as AS  # pylint: disable=g-import-not-at-top
  c = predictor.context
  ep = dataset.episode(int(np.argmax(dataset.lengths)))
  t = min(c + 1, len(ep["actions"]))    # c + 1 steps: c fill the window, the last is pushed at each call
  frames = ep["rgb"][:t][None] if t > c else np.repeat(ep["rgb"][:1], c + 1, 0)[None]
  actions = ep["actions"][:t][None].astype(np.int32) if t > c else np.zeros((1, c + 1), np.int32)
  seg = ep["seg"][t - 1][None]
  once = AS.steady_call(predictor, frames, actions, seg)

  jax.block_until_ready(once())
  jax.block_until_ready(once())
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(once())
    times.append(time.perf_counter() - t0)
  return {"p50_ms": 1e3 * float(np.median(times)), "p99_ms": 1e3 * float(np.percentile(times, 99)),
          "repeats": repeats}


def markdown(record: dict) -> str:
  r3, r4 = record["worlds"]["3-DoF"], record["worlds"]["4-DoF"]
  lines = ["# Scalability: 3-DoF vs 4-DoF (paper IV-E-7)", "",
           f"Each world: `{record['config']}` network, {record['image_size']}x{record['image_size']}, batch "
           f"{record['batch_size']}, {record['train_seconds']:.0f} s of training on {record['device_kind']} "
           f"(one run after the other in one process); threshold {record['threshold']} held-out future-action "
           "accuracy.", "",
           "| | 3-DoF (`real` types) | 4-DoF (`gm` types) | 4-DoF / 3-DoF | paper |", "|---|---|---|---|---|"]

  def row(label, key, fmt=common.fmt, paper=""):
    a, b = r3[key], r4[key]
    numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (a, b))
    ratio = b / a if numbers and a else None
    lines.append(f"| {label} | {fmt(a)} | {fmt(b)} | {common.fmt(ratio)} | {paper} |")

  row("sequence types", "types", str)
  row("sequences / actions generated", "actions", str)
  row("train steps/s over the budget (compile and evaluations included)", "steps_per_s")
  row(f"training time to {record['threshold']} accuracy, s", "time_to_threshold_s",
      paper="23 h -> 33 h to converge (1.43x)")
  row("held-out accuracy at the end of the budget", "final_accuracy")
  row("steps in the budget", "steps", str)
  row("prediction p50, ms (network + decode, 1 robot)", "prediction_p50_ms", paper="+3 %")
  lines += ["", "Held-out accuracy at each evaluation (elapsed s: accuracy):", ""]
  for label, r in (("3-DoF", r3), ("4-DoF", r4)):
    lines.append(f"- {label}: " + ", ".join(f"{e:.0f} s: {a:.3f}" for e, _, a in r["curve"]))
  firsts = [r["curve"][0][0] if r["curve"] else None for r in (r3, r4)]
  if all(r["time_to_threshold_s"] is not None and r["time_to_threshold_s"] == f for r, f in zip((r3, r4), firsts)):
    lines += ["", f"Both runs were at or above {record['threshold']} at their first evaluation, so the time to "
              "the threshold only says when that evaluation ran: this budget does not separate the two worlds' "
              "training times (the paper's are to convergence, 23 h and 33 h)."]
  lines += ["", "Same shapes in both worlds (8 actions, a fixed beam), so step and prediction times match by "
            "construction; what grows with the DoF is what there is to learn. Held-out accuracy is on full "
            "windows of each world's own test split (the 3-DoF one in the real robot's look)."]
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--train-seconds", type=float, default=1200.0)
  parser.add_argument("--instances", type=int, default=12, help="per sequence type")
  parser.add_argument("--image-size", type=int, default=64)
  parser.add_argument("--config", default="operator", help="the network (sats_jax.model.configs)")
  parser.add_argument("--backend", default="cpu", choices=("cpu", "mjx"), help="dataset generation backend")
  parser.add_argument("--batch-size", type=int, default=16)
  parser.add_argument("--eval-every", type=int, default=200)
  parser.add_argument("--threshold", type=float, default=0.7)
  parser.add_argument("--repeats", type=int, default=20)
  parser.add_argument("--work", default="out/scalability")
  parser.add_argument("--quick", action="store_true",
                      help="2 instances, the small network at 16x16, CPU generation, 20 s each, few evaluations")
  parser.add_argument("--out-dir", default=None)
  args = parser.parse_args(argv)
  if args.train_seconds <= 0 or args.instances < 1 or args.image_size < 8 or args.threshold <= 0:
    parser.error("--train-seconds, --instances, --image-size (>= 8) and --threshold must be positive")
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
  from sats_jax.data import sequences as Q  # pylint: disable=g-import-not-at-top
  from sats_jax.model import configs as C  # pylint: disable=g-import-not-at-top
  from sats_jax.model import train as T  # pylint: disable=g-import-not-at-top
  instances, seconds = (2, 20.0) if args.quick else (args.instances, args.train_seconds)
  size, backend = (16, "cpu") if args.quick else (args.image_size, args.backend)
  config_name = "small" if args.quick else args.config
  eval_every = 10 if args.quick else args.eval_every
  work = Path(args.work + ("_quick" if args.quick else ""))
  worlds = {}
  for label, dataset_name in WORLDS:
    data = work / f"data_{dataset_name}{size}_{backend}_{instances}"   # what it holds: reused only for the same
    dataset, generated_s = common.dataset_or_generate(
        data, G.GenerateConfig(dataset=dataset_name, instances=instances, image_size=size, backend=backend))
    config = C.get_config(config_name, image_size=size, eval_every=eval_every, checkpoint_every=10**9,
                          eval_examples=256 if args.quick else 512, log_every=50)
    run = work / f"run_{dataset_name}"
    if run.exists():
      shutil.rmtree(run)
    print(f"{label}: training on {dataset_name} for {seconds:.0f} s ...", flush=True)
    result = T.train_and_evaluate(config, str(data), str(run), steps=10**6, batch_size=args.batch_size,
                                  time_limit_s=seconds, progress=False)
    curve = eval_curve(run)
    predictor = P.ModelPredictor(result.state.params, config.model, min_context=config.train.min_context)
    latency = prediction_latency(predictor, dataset, 3 if args.quick else args.repeats)
    worlds[label] = {
        "dataset": dataset_name, "types": len(Q.SEQUENCE_TYPES[dataset_name]),
        "actions": f"{len(dataset.lengths)} / {int(np.sum(dataset.lengths))}", "generated_s": generated_s,
        "steps": int(result.state.step), "curve": curve,
        "steps_per_s": int(result.state.step) / seconds,
        "time_to_threshold_s": time_to(curve, args.threshold),
        "final_accuracy": curve[-1][2] if curve else None,
        "prediction_p50_ms": latency["p50_ms"], "prediction": latency}
    print(f"{label}: {worlds[label]['steps']} steps, accuracy {worlds[label]['final_accuracy']}, "
          f"to {args.threshold}: {worlds[label]['time_to_threshold_s']} s, predict {latency['p50_ms']:.1f} ms",
          flush=True)
  record = {**common.header(args.quick), "config": config_name, "image_size": size, "backend": backend,
            "batch_size": args.batch_size, "train_seconds": seconds, "instances_per_type": instances,
            "threshold": args.threshold, "worlds": worlds, "paper": PAPER}
  common.write(NAME, record, markdown(record), args.quick, args.out_dir)
  return 0


if __name__ == "__main__":
  sys.exit(main())
