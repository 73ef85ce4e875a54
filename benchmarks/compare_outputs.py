"""Do two runs of the same one-robot step agree?  ``decoder_speed.py --e2e-outputs`` files side by side.

The same variant run in two processes (under other XLA flags, say) is compiled
twice, so its outputs need not be equal bit for bit; this checks the actions
and valid flags for equality and the probabilities, images and waypoints
within ``--atol``, for every variant both files hold.  Exits 1 when any
variant is not within it (the JSON is written either way).

  python benchmarks/compare_outputs.py default.npz pdl.npz --out benchmarks/results/e2e_pdl_vs_default.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import decoder_speed  # noqa: E402
from sats_jax import fileio, provenance  # noqa: E402


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("a", type=Path, help="--e2e-outputs file of the baseline run")
  parser.add_argument("b", type=Path, help="--e2e-outputs file of the run to check")
  parser.add_argument("--atol", type=float, default=1e-3)
  parser.add_argument("--out", type=Path, required=True, help="results JSON")
  args = parser.parse_args(argv)
  for path in (args.a, args.b):
    if not path.is_file():
      parser.error(f"{path}: no such file (write it with decoder_speed.py --e2e-outputs)")
  with np.load(args.a) as a, np.load(args.b) as b:
    report = decoder_speed.compare_outputs(dict(a), dict(b), atol=args.atol)
  if not report:
    parser.error(f"{args.a} and {args.b} share no variant")
  command = "python " + " ".join([sys.argv[0]] + (argv if argv is not None else sys.argv[1:]))
  fileio.write_json(args.out, {**provenance.header(), "command": command, "a": str(args.a), "b": str(args.b),
                               "variants": report, "all_within_tolerance": all(
                                   r["within_tolerance"] for r in report.values())})
  for name, row in report.items():
    print(f"{name}: {'within' if row['within_tolerance'] else 'NOT within'} atol {args.atol}; actions/valid equal "
          f"{row['actions_and_valid_equal']}, max |diff| " + ", ".join(f"{f} {v:.2e}" for f, v in row["max_abs_diff"].items()))
  print(f"wrote {args.out}")
  return 0 if all(r["within_tolerance"] for r in report.values()) else 1   # the JSON is written either way


if __name__ == "__main__":
  sys.exit(main())
