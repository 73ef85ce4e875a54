"""The ``sats train`` subcommand: parse, call ``train.train_and_evaluate``, print the result.

``add_model_commands(subparsers)`` registers it on the main ``sats`` parser
(``func`` returns the exit code: 0 success, 2 bad input: data, config,
workdir or ``--init``, 1 training failed: a non-finite loss).  Errors are
printed as ``sats train: error: <cause>`` on stderr.

``--data`` may be repeated (the folders are mixed, ``--weights`` gives each
one's share of an epoch); ``--stream DATASET`` trains on fresh episodes
generated on the device as the run goes (``sats_jax.data.stream``), with
``--data`` as the held-out evaluation; ``--init BUNDLE_OR_WORKDIR`` fine-tunes a shipped
bundle or an earlier run, and without ``--config`` the run takes that
model's config (architecture and training settings; the flags override the
latter).
"""

from __future__ import annotations

import dataclasses
import json

from sats_jax.cli_args import fail, non_negative_int, positive_float, positive_int


def _fail(message: str, code: int) -> int:
  return fail("train", message, code)


def _weights(text: str) -> list[float]:
  import argparse  # pylint: disable=g-import-not-at-top
  try:
    weights = [float(v) for v in text.split(",")]
  except ValueError:
    weights = []
  if not weights or any(not w >= 0 for w in weights):
    raise argparse.ArgumentTypeError(f"expected comma-separated weights >= 0 (one per --data), got {text!r}")
  return weights


def _base_config(args):
  """The named --config, or the --init model's own config."""
  from sats_jax.model import checkpoints as ckpt  # pylint: disable=g-import-not-at-top
  from sats_jax.model import train  # pylint: disable=g-import-not-at-top
  if args.config is not None:
    return args.config
  if args.init is None:
    raise ValueError("give --config (paper, small) or --init BUNDLE_OR_WORKDIR to fine-tune")
  config, _, min_context = ckpt.load_params(args.init, lambda c: train.abstract_state(c, train.make_mesh()))
  return dataclasses.replace(config, train=dataclasses.replace(config.train, min_context=min_context))


def _cmd_train(args) -> int:
  from sats_jax.data import store  # pylint: disable=g-import-not-at-top
  from sats_jax.model import configs, train  # pylint: disable=g-import-not-at-top
  overrides = {}
  if args.bf16:
    overrides["dtype"] = "bfloat16"
  if args.image_size is not None:
    overrides["image_size"] = args.image_size
  for name in ("min_context", "fg_weight", "learning_rate", "eval_every", "checkpoint_every", "eval_examples",
               "test_fraction"):
    if getattr(args, name) is not None:
      overrides[name] = getattr(args, name)
  try:
    weights, stream = args.weights, None
    if args.stream is not None:
      from sats_jax.data import stream as S  # pylint: disable=g-import-not-at-top
      share = 1.0
      if weights is not None:
        if len(weights) != len(args.data) + 1:
          raise ValueError(f"with --stream, --weights takes one weight per --data folder and one for the stream "
                           f"(last): {len(args.data) + 1}, got {len(weights)}")
        if sum(weights) <= 0 or weights[-1] <= 0:
          raise ValueError(f"with --stream, the stream's weight (the last of --weights) must be > 0, got {weights}")
        share = weights[-1] / sum(weights)
        weights = weights[:-1] if sum(weights[:-1]) > 0 else None
      stream = S.StreamConfig(dataset=args.stream, instances=args.stream_instances, refresh_steps=args.stream_refresh,
                              share=share, backend=args.stream_backend).validate()
    elif weights is not None and len(weights) != len(args.data):
      raise ValueError(f"{len(args.data)} --data folders but {len(weights)} --weights: give one per folder")
    config = configs.get_config(_base_config(args), **overrides)
    result = train.train_and_evaluate(config, args.data, args.workdir, steps=args.steps,
                                      batch_size=args.batch_size, seed=args.seed,
                                      distributed=args.distributed, progress=not args.quiet,
                                      time_limit_s=args.time_limit, init=args.init, data_weights=weights,
                                      stream=stream)
  except (ValueError, store.DatasetError, FileNotFoundError, NotADirectoryError, PermissionError) as e:
    return _fail(str(e), 2)
  except train.TrainingError as e:
    return _fail(str(e), 1)
  summary = {"step": int(result.state.step), "train": result.train_metrics, "eval": result.eval_metrics}
  print(json.dumps({k: v for k, v in summary.items() if v}, indent=None, default=float))
  print(f"wrote checkpoints, metrics.jsonl and training_curve.png to {args.workdir}")
  return 0


def add_model_commands(subparsers) -> None:
  """Registers ``sats train`` on the main parser's subparsers."""
  p = subparsers.add_parser("train", help="train the network N on a dataset (resumes from --workdir by itself)")
  p.add_argument("--data", required=True, action="append", metavar="DIR",
                 help="dataset folder (sats generate --out, or a recording: sats console --record); repeat to mix")
  p.add_argument("--weights", type=_weights, default=None, metavar="W1,W2,...",
                 help="each --data folder's share of an epoch, in order (default: equal); with --stream, one more "
                      "last: the stream's share of each batch")
  p.add_argument("--stream", default=None, choices=("real", "gm", "wb", "pb"), metavar="DATASET",
                 help="train on fresh episodes of this dataset's generator, rolled out on the device as the run "
                      "goes (never stored; each pool planned at a seed of its own); --data is then the held-out evaluation, and its "
                      "training split joins the batches only with --weights (one per --data, the stream's last)")
  p.add_argument("--stream-instances", type=positive_int, default=8, metavar="N",
                 help="with --stream: episodes per sequence type in each pool (default 8)")
  p.add_argument("--stream-refresh", type=positive_int, default=100, metavar="STEPS",
                 help="with --stream: train steps on one pool before the next (default 100)")
  p.add_argument("--stream-backend", default="mjx", choices=("mjx", "cpu"),
                 help="with --stream: the MJX world on the device (default) or MuJoCo C on the host")
  p.add_argument("--config", default=None, choices=("paper", "small"),
                 help="the architecture and training settings (default with --init: the --init model's)")
  p.add_argument("--init", default=None, metavar="BUNDLE_OR_WORKDIR",
                 help="fine-tune: start from this model bundle or `sats train` run (same image size and context)")
  p.add_argument("--test-fraction", type=float, default=None,
                 help="held-out share of each folder's sequence instances, in [0, 1) (0: none; default 0.2)")
  p.add_argument("--workdir", required=True, help="checkpoints, metrics.jsonl, training_curve.png")
  p.add_argument("--steps", type=positive_int, default=None, help="total steps (default: the config's)")
  p.add_argument("--batch-size", type=positive_int, default=None, help="global batch (default: the config's)")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--bf16", action="store_true", help="bfloat16 compute (params stay float32)")
  p.add_argument("--image-size", type=positive_int, default=None,
                 help="frame size the model is built for (default: the config's: paper 64, small 32)")
  p.add_argument("--min-context", type=non_negative_int, default=None,
                 help="train on windows from t >= M (0: cold start, suggestions from a task's first frame; "
                      "1: after the first command; c: full windows only); default: the config's (0)")
  p.add_argument("--learning-rate", type=float, default=None, help="Adam's step size (default: the config's)")
  p.add_argument("--fg-weight", type=positive_float, default=None,
                 help="weight of an FG pixel in the transition loss (1: the paper's eq. 3; default: the config's)")
  p.add_argument("--eval-every", type=positive_int, default=None, help="steps between held-out evaluations")
  p.add_argument("--checkpoint-every", type=positive_int, default=None, help="steps between checkpoints")
  p.add_argument("--eval-examples", type=positive_int, default=None, help="held-out windows per evaluation")
  p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                 help="stop after this many seconds (evaluated and checkpointed; rerun to resume)")
  p.add_argument("--distributed", action="store_true", help="jax.distributed.initialize() first (multi-host)")
  p.add_argument("--quiet", action="store_true", help="no progress bar")
  p.set_defaults(func=_cmd_train)
