"""Section IV-E-2: the HMM baseline's future-action accuracy, and SATS's on the same windows.

  python experiments/hmm_baseline.py --data data/gm                                  # HMM only, CPU, seconds
  python experiments/hmm_baseline.py --data data/gm --checkpoint runs/gm_paper       # + SATS (GPU)
  python experiments/hmm_baseline.py --quick                                         # a tiny gm set, CPU

The HMM (``sats_jax.assist.hmm``: add-one counts, Viterbi over c observed +
L unobserved steps) is fitted on the training split (80 %, by sequence
instance) and scored on every held-out window (or ``--max-windows`` of them).
With ``--checkpoint``, SATS is scored on the same windows: the decoder's top
suggestion and the network's per-step argmax.  No operators are involved.

The paper reports 36.87 % for its HMM over 61,450 predicted sequences and
compares it with SATS's ~95 % -- which is its CAR (Table 1's last column), not
an accuracy on the same windows; ``hmm_baseline.md`` says so beside ours.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402
from sats_jax.assist import evaluate as E  # noqa: E402

PAPER = {"hmm_accuracy": 0.3687, "hmm_sequences": 61450, "sats": 0.95}


def markdown(r: dict) -> str:
  rows = [("HMM, future-action accuracy", common.fmt(r["hmm_accuracy"]), f"{PAPER['hmm_accuracy']:.4f}")]
  if "sats_top1_accuracy" in r:
    rows.append(("SATS top suggestion, same windows", common.fmt(r["sats_top1_accuracy"]), "-"))
    rows.append(("SATS network argmax, same windows", common.fmt(r["sats_argmax_accuracy"]), "-"))
  rows.append(("SATS (paper: its CAR, Table 1)", "see car.md", f"~{PAPER['sats']:.2f}"))
  lines = ["# HMM baseline (paper IV-E-2)", "",
           f"{r['dataset']}: {r['windows']} held-out windows of {r['test_episodes']} episodes "
           f"(train {r['train_episodes']}), c={r['context']}, L={r['horizon']}. "
           f"Paper: {PAPER['hmm_sequences']} sequences.", "",
           "| what | ours | paper |", "|---|---|---|"]
  lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
  lines += ["", "The top suggestion is the single most probable whole sequence (the decoder's MAP path), "
            "not the most probable action at each step: with runs of ~10 equal actions the MAP path tends to "
            "repeat the current action, as the HMM's Viterbi path does, so the two can score alike. The "
            "network's per-step argmax is the comparison with the HMM's per-step accuracy."]
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--data", default=None, help="dataset folder (sats generate --out)")
  parser.add_argument("--checkpoint", default=None, help="also score SATS (a sats train workdir)")
  parser.add_argument("--context", type=int, default=10)
  parser.add_argument("--horizon", type=int, default=20)
  parser.add_argument("--max-windows", type=int, default=None)
  parser.add_argument("--seed", type=int, default=0, help="the train/test split's seed")
  parser.add_argument("--quick", action="store_true", help="generate 3 gm instances per type (8x8, CPU) and score them")
  parser.add_argument("--out-dir", default=None)
  args = parser.parse_args(argv)
  tmp = None
  data = args.data
  if data is None:
    if not args.quick:
      parser.error("--data is required (or --quick)")
    from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
    tmp = tempfile.TemporaryDirectory()
    data = str(Path(tmp.name) / "gm")
    G.generate(G.GenerateConfig(dataset="gm", instances=3, backend="cpu", image_size=8), data)
  predictor = None
  if args.checkpoint:
    from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
    predictor = P.load_predictor(args.checkpoint)
  result = E.evaluate_hmm(data, args.context, args.horizon, predictor=predictor, seed=args.seed,
                          max_windows=args.max_windows)
  print(f"HMM accuracy {result['hmm_accuracy']:.4f} on {result['windows']} windows"
        + (f"; SATS top-1 {result['sats_top1_accuracy']:.4f}" if predictor else ""))
  record = {**common.header(args.quick), "operators": "none", "checkpoint": args.checkpoint, **result,
            "paper": PAPER}
  common.write("hmm_baseline", record, markdown(record), args.quick, args.out_dir)
  if tmp is not None:
    tmp.cleanup()
  return 0


if __name__ == "__main__":
  sys.exit(main())
