"""Fine-tuning on recorded `real`-look missions: does the real stand-in's CAR rise above the synthetic-only model's?

  python experiments/finetune.py                 # the shipped 64x64 gm model (the committed result): CPU, 2 cores, ~13 min
  python experiments/finetune.py --checkpoint sats_jax/assets/gm_small   # the 16x16 test model: a few minutes
  python experiments/finetune.py --quick         # CPU, a few minutes: checks the runner, means nothing

The paper's loop (Fig. 1) is record -> train -> assist.  Here a simulated
operator works ``--record-tasks`` tasks of the ``real`` stand-in (the 3-DoF
crane's sequence types with the real look) with the shipped synthetic-only
64x64 gm model (``sats_jax/assets/gm``, or ``--checkpoint``) in the loop,
recorded through the console's recorder (``sats_jax.data.recording``); the
model is fine-tuned on that recording alone (``sats train --init``'s path,
``--steps`` steps); and the ``real`` CAR of both models is measured on
held-out missions (``--eval-seeds``, disjoint from the recorded one).  The
defaults are the recipe of the committed result: a recording of 48 tasks
(~1,500 actions) and a small step (1e-4), so that 300 steps of batch 16
(~3 passes over the recording) move the model little from the synthetic one.
``sats_jax.assist.finetune.finetune_experiment`` does the work.  Writes ``finetune_real.json`` (``car_before``, ``car_after``,
``recorded_tasks``, ``finetune_steps``, the seeds, command, commit) and
``finetune_real.md``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402
from sats_jax.assist import bundle as BU  # noqa: E402
from sats_jax.assist import finetune as F  # noqa: E402

SHIPPED = BU.ASSETS / "gm"   # the shipped 64x64 gm model (gm's and real's)


def markdown(record: dict) -> str:
  before, after = record["before"], record["after"]
  lines = ["# Fine-tuning on recorded `real`-look missions", "",
           f"{record['recorded_tasks']} tasks ({record['recorded_actions']} actions) recorded by a simulated "
           f"operator with the synthetic-only model in the loop (seed {record['record_seed']}); fine-tuned "
           f"{record['finetune_steps']} steps (batch {record['batch_size']}, learning rate "
           f"{record['learning_rate']:g}). CAR on held-out `real` missions, seeds {record['eval_seeds']}, "
           f"{record['eval_episodes']} tasks each:", "",
           "| model | CAR (mean) | CAR per seed | accepted | autonomous / all commands |", "|---|---|---|---|---|"]
  for name, r in (("synthetic only (shipped gm)", before), ("fine-tuned on the recording", after)):
    lines.append(f"| {name} | {common.fmt(r['car'])} | {', '.join(common.fmt(c) for c in r['car_per_seed'])} | "
                 f"{r['accepted']} | {r['autonomous_commands']} / {r['autonomous_commands'] + r['manual_commands']} |")
  lines += ["", f"Time (s): {', '.join(f'{k} {v:.0f}' for k, v in record['seconds'].items())}.", "",
            "Operators are simulated (`sats_jax/assist/operators.py`); the labels of the recorded frames are the "
            "simulator's, as a calibrated palette would give them on the real crane."]
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--checkpoint", default=None,
                      help="the synthetic-only model (default: the shipped 64x64 gm bundle, sats_jax/assets/gm)")
  parser.add_argument("--record-tasks", type=int, default=48)
  parser.add_argument("--record-seed", type=int, default=1000)
  parser.add_argument("--eval-seeds", default="0,1,2,3", help="held-out missions, comma-separated seeds")
  parser.add_argument("--eval-episodes", type=int, default=20)
  parser.add_argument("--steps", type=int, default=300)
  parser.add_argument("--batch-size", type=int, default=16)
  parser.add_argument("--learning-rate", type=float, default=1e-4)
  parser.add_argument("--quick", action="store_true", help="2 recorded tasks, 5 steps, 2 held-out tasks")
  parser.add_argument("--out-dir", default=None, help="default: experiments/results (quick: out/experiments)")
  args = parser.parse_args(argv)
  checkpoint = args.checkpoint or str(SHIPPED)
  if not BU.is_bundle(checkpoint) and args.checkpoint is None:
    parser.error("no shipped bundle at sats_jax/assets/gm: pass --checkpoint")
  try:
    config = F.FinetuneConfig(
        record_tasks=2 if args.quick else args.record_tasks, record_seed=args.record_seed,
        eval_seeds=(0,) if args.quick else tuple(int(s) for s in args.eval_seeds.split(",")),
        eval_episodes=2 if args.quick else args.eval_episodes, steps=5 if args.quick else args.steps,
        batch_size=args.batch_size, learning_rate=args.learning_rate)
  except ValueError as e:
    parser.error(str(e))
  with tempfile.TemporaryDirectory() as work:
    result = F.finetune_experiment(checkpoint, work, config, log=lambda line: print(line, flush=True))
  model = {"checkpoint": "sats_jax/assets/gm" if args.checkpoint is None else str(checkpoint)}
  if BU.is_bundle(checkpoint):
    info = BU.bundled_info(checkpoint) or {}
    model["bundle"] = {k: info.get(k) for k in ("git_commit", "date", "step", "params_sha256")}
  record = {**common.header(args.quick), "model": model, **result}
  common.write("finetune_real", record, markdown(record), args.quick, args.out_dir)
  return 0


if __name__ == "__main__":
  sys.exit(main())
