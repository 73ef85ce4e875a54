"""Trains a model that ships with the package (``sats_jax/assets/<dataset>``) and exports it as a bundle.

  python experiments/train_bundled.py --dataset gm --time-limit 330    # one GPU, ~7 min with generation
  JAX_PLATFORMS=cpu python experiments/train_bundled.py --quick --out out/bundle_quick

The ``operator`` network (warm-start windows, c = 10, L = 20) at 64x64 on the
paper-size dataset (100 instances per sequence type, MJX), trained against the
clock, then ``sats_jax.assist.bundle.export_bundle``: params and config only,
with this command, the commit, the device and the held-out metrics in
``bundle.json``.  ``sats demo``, ``sats console``, ``sats suggest`` and
``sats evaluate car`` use the bundle of their dataset when no ``--checkpoint``
is given (``gm``'s for ``real``).  ``benchmarks/gpu_suite.sh bundles`` trains
the three at once on one GPU.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--dataset", default="gm", choices=("gm", "real", "wb", "pb"),
                      help="what to train on (the package ships gm; wb/pb bundles serve the builder runs)")
  parser.add_argument("--min-context", type=int, default=None,
                      help="training windows from t >= M (default: the config's, 0: cold start)")
  parser.add_argument("--fg-weight", type=float, default=None,
                      help="FG pixel weight of the transition loss (default: the config's; 1 is the paper's eq. 3)")
  parser.add_argument("--config", default="operator", help="the network (sats_jax.model.configs)")
  parser.add_argument("--data", default=None, help="dataset folder (default: out/data/<dataset><size>)")
  parser.add_argument("--workdir", default=None, help="training folder (default: out/runs/<dataset><size>)")
  parser.add_argument("--out", default=None, help="bundle folder (default: the package's sats_jax/assets/<dataset>)")
  parser.add_argument("--time-limit", type=float, default=330.0)
  parser.add_argument("--batch-size", type=int, default=64)
  parser.add_argument("--learning-rate", type=float, default=None, help="Adam's (default: the config's)")
  parser.add_argument("--image-size", type=int, default=64)
  parser.add_argument("--instances", type=int, default=None, help="per gm type (default: the paper's 100)")
  parser.add_argument("--backend", default="mjx", choices=("mjx", "cpu"), help="dataset generation backend")
  parser.add_argument("--yaws", default=None,
                      help="training camera yaws, e.g. 0,10,20 (experiments/unseen.py's model; default: the dataset's)")
  parser.add_argument("--steps", type=int, default=10**6, help="at most this many steps (the time limit stops first)")
  parser.add_argument("--quick", action="store_true", help="2 instances per type, 16x16, 4 steps (CPU)")
  args = parser.parse_args(argv)

  import shutil  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
  from sats_jax.model import configs as C  # pylint: disable=g-import-not-at-top
  from sats_jax.model import train as T  # pylint: disable=g-import-not-at-top

  size = 16 if args.quick else args.image_size
  try:
    yaws = None if args.yaws is None else tuple(float(y) for y in args.yaws.split(","))
  except ValueError:
    parser.error(f"--yaws takes comma-separated degrees, e.g. 0,10,20; got {args.yaws!r}")
  tag = "" if yaws is None else "_yaws" + "-".join(f"{y:g}" for y in yaws)
  data = Path((args.data or f"out/data/{args.dataset}{size}{tag}") + ("_quick" if args.quick else ""))
  _, generated_s = common.dataset_or_generate(
      data, G.GenerateConfig(dataset=args.dataset, instances=2 if args.quick else args.instances, image_size=size,
                             backend="cpu" if args.quick else args.backend, **({} if yaws is None else {"yaws": yaws})))
  overrides = {} if args.min_context is None else {"min_context": args.min_context}
  if args.fg_weight is not None:
    overrides["fg_weight"] = args.fg_weight
  if args.learning_rate is not None:
    overrides["learning_rate"] = args.learning_rate
  config = C.get_config(args.config, image_size=size, eval_every=10**9, checkpoint_every=10**9, eval_examples=4096,
                        log_every=100, **overrides)
  workdir = Path((args.workdir or f"out/runs/{args.dataset}{size}{tag}") + ("_quick" if args.quick else ""))
  if workdir.exists():
    shutil.rmtree(workdir)
  result = T.train_and_evaluate(config, str(data), str(workdir), steps=4 if args.quick else args.steps,
                                batch_size=args.batch_size, time_limit_s=args.time_limit, progress=True)
  ev = result.eval_metrics
  info = {"command": "python experiments/train_bundled.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:])),
          "dataset": args.dataset, "image_size": size, "config": args.config,
          "learning_rate": config.train.learning_rate, "min_context": config.train.min_context,
          **({} if yaws is None else {"yaws": list(yaws)}),
          "instances_per_type": 2 if args.quick else args.instances,
          "generation_backend": "cpu" if args.quick else args.backend,
          "generated_s": generated_s, "train_seconds": ev.get("elapsed_s"), "step": int(result.state.step),
          "batch_size": args.batch_size,
          "heldout_future_action_accuracy": ev.get("action_accuracy"),
          "heldout_acss_pixel_accuracy": ev.get("acss_pixel_accuracy"), "heldout_fg_dice": ev.get("fg_dice"),
          "quick": args.quick}
  out = bundle.export_bundle(workdir, args.out or bundle.ASSETS / args.dataset, info=info)
  size_kb = sum(p.stat().st_size for p in out.iterdir()) / 1024
  print(f"wrote the bundle {out} ({size_kb:.0f} KiB): step {info['step']}, held-out action accuracy "
        f"{info['heldout_future_action_accuracy']}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
