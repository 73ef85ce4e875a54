"""The ``sats`` command: parse, call one library function per subcommand, print.

JAX's persistent compilation cache is on for every command (``sats_jax.xla_cache``:
``SATS_XLA_CACHE`` names the folder, ``off`` turns it off).

Exit codes: 0 success, 2 bad input (what was wrong, where, what to do is
printed on stderr; nothing already written is touched), 1 anything else.
"""

from __future__ import annotations

import argparse
import sys

from sats_jax import actions as A
from sats_jax import platform
from sats_jax import xla_cache


class UsageError(Exception):
  """Bad input: printed without a traceback, exit code 2."""


def _cmd_play(args) -> int:
  from sats_jax.world import play as P  # pylint: disable=g-import-not-at-top
  from sats_jax.world import camera as K  # pylint: disable=g-import-not-at-top
  try:
    A.parse_actions(args.actions)
    K.background_index(args.background)
    if args.image_size < 8:
      raise ValueError(f"--image-size must be at least 8, got {args.image_size}")
    if not 0.5 <= args.tau <= 1.1:
      raise ValueError(f"--tau must be within [0.5, 1.1] s (the physics budget per action), got {args.tau}")
  except ValueError as e:
    raise UsageError(str(e)) from e
  config = P.PlayConfig(scene=args.scene, backend=args.backend, yaw=args.yaw, background=args.background,
                        image_size=args.image_size, tau=args.tau)
  try:
    trace = P.play(args.actions, args.out, config, force=args.force)
  except (FileExistsError, PermissionError, NotADirectoryError) as e:
    raise UsageError(f"cannot write --out {args.out}: {e}") from e
  except OSError as e:
    raise UsageError(f"cannot write --out {args.out}: {e}") from e
  for entry in trace:
    held = entry["held"] or "-"
    flags = " (clamped)" if entry["clamped"] else " (no-op)" if entry["noop"] else ""
    at = entry["held_centroid"]
    at = "-" if at is None else f"({at[0]:.2f}, {at[1]:.2f})"
    print(f"step {entry['step']:3d}  {entry['action']}  held={held:10s} at={at:16s} fg={entry['fg_centroid']}{flags}")
  print(f"wrote {len(trace) + 1} frames, contact_sheet.png and trace.json to {args.out}")
  return 0


def _cmd_generate(args) -> int:
  from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
  from sats_jax.data import store  # pylint: disable=g-import-not-at-top
  if args.instances is not None and args.instances <= 0:
    raise UsageError(f"--instances must be positive, got {args.instances}")
  if args.image_size < 8:
    raise UsageError(f"--image-size must be at least 8, got {args.image_size}")
  sizes = {k: v for k, v in (("batch_size", args.batch_size), ("shard_size", args.shard_size)) if v is not None}
  if any(v < 1 for v in sizes.values()):
    raise UsageError("--batch-size and --shard-size must be positive")
  try:
    yaws = tuple(float(y) for y in args.yaws.split(","))
  except ValueError as e:
    raise UsageError(f"--yaws must be comma-separated degrees, got {args.yaws!r}") from e
  config = G.GenerateConfig(dataset=args.dataset, instances=args.instances, seed=args.seed, backend=args.backend,
                            image_size=args.image_size, unseen=args.unseen, yaws=yaws, fixed_yaw=args.fixed_yaw,
                            **sizes)
  try:
    stats = G.generate(config, args.out)
  except (ValueError, store.DatasetError) as e:
    raise UsageError(str(e)) from e
  print(f"{args.out}: {stats['sequences']} sequences, {stats['actions_total']} actions, "
        f"{stats['sequence_types']} types")
  return 0


def _cmd_datasets(args) -> int:
  from sats_jax.data import cli as D  # pylint: disable=g-import-not-at-top
  from sats_jax.data import store  # pylint: disable=g-import-not-at-top
  try:
    if args.datasets_command == "stats":
      print(D.stats_command(args.dir, as_json=args.json))
    elif args.datasets_command == "show":
      print(D.show_command(args.dir, args.episode, args.out))
    else:
      print(D.patterns_command(args.dataset, args.out))
  except (ValueError, OSError, store.DatasetError) as e:
    raise UsageError(str(e)) from e
  return 0


def build_parser() -> argparse.ArgumentParser:
  parser = argparse.ArgumentParser(prog="sats", description="SATS: stochastic assistive teleoperation, in JAX.")
  sub = parser.add_subparsers(dest="command", required=True)

  from sats_jax.world.play import default_script  # pylint: disable=g-import-not-at-top
  play = sub.add_parser("play", help="run an action script in the crane world and write frames + trace.json")
  play.add_argument("--actions", default=default_script(),
                    help=f"comma-separated letters from {' '.join(A.ACTIONS)} (default: %(default)s)")
  play.add_argument("--backend", choices=("cpu", "mjx"), default="cpu")
  play.add_argument("--scene", choices=("gm", "real", "wb", "pb"), default="gm")
  play.add_argument("--yaw", type=float, default=0.0, help="camera yaw, degrees")
  play.add_argument("--background", default="a", help="backdrop: a, b (training) or c, d, e, f (unseen)")
  play.add_argument("--image-size", type=int, default=64)
  play.add_argument("--tau", type=float, default=1.0, help="seconds per action")
  play.add_argument("--out", required=True, help="output folder (must be new or empty, unless --force)")
  play.add_argument("--force", action="store_true", help="replace a non-empty --out once the new one is complete")
  play.set_defaults(func=_cmd_play)

  gen = sub.add_parser("generate", help="generate an autopilot dataset (batched MJX rollouts, or the CPU backend)")
  gen.add_argument("--dataset", required=True, choices=("real", "gm", "wb", "pb"))
  gen.add_argument("--instances", type=int, default=None, help="per sequence type (default: the paper's)")
  gen.add_argument("--unseen", action="store_true", help="unseen yaws (-5..25 but 0/10/20) and backgrounds")
  gen.add_argument("--yaws", default="0", help="training camera yaws to draw from, e.g. 0,10,20")
  gen.add_argument("--fixed-yaw", type=float, default=None, metavar="DEG",
                   help="every episode at this yaw, instead of the one drawn from --yaws or by --unseen "
                        "(--unseen still draws the unseen backgrounds): one viewport's test set")
  gen.add_argument("--seed", type=int, default=0)
  gen.add_argument("--backend", choices=("mjx", "cpu"), default="mjx")
  gen.add_argument("--image-size", type=int, default=64)
  gen.add_argument("--batch-size", type=int, default=None,
                   help="episodes per device call (mjx; default GenerateConfig's, 1024: the next call rolls out "
                        "while the host stores this one)")
  gen.add_argument("--shard-size", type=int, default=None,
                   help="episodes per shard (the unit of resume; default GenerateConfig's, 64)")
  gen.add_argument("--out", required=True)
  gen.set_defaults(func=_cmd_generate)

  ds = sub.add_parser("datasets", help="inspect datasets and sequence types")
  ds_sub = ds.add_subparsers(dest="datasets_command", required=True)
  st = ds_sub.add_parser("stats", help="counts, lengths, backgrounds, yaws")
  st.add_argument("dir")
  st.add_argument("--json", action="store_true")
  sh = ds_sub.add_parser("show", help="contact sheet of one episode")
  sh.add_argument("dir")
  sh.add_argument("--episode", type=int, required=True)
  sh.add_argument("--out", required=True)
  pt = ds_sub.add_parser("patterns", help="Fig. 7-style X-Z plot of the sequence types")
  pt.add_argument("--dataset", default="gm")
  pt.add_argument("--out", required=True)
  ds.set_defaults(func=_cmd_datasets)

  for register in _plugins():
    register(sub)
  return parser


def _plugins():
  """Subcommands that live beside their library code (registered if present)."""
  import importlib  # pylint: disable=g-import-not-at-top
  out = []
  for module, fn in (("sats_jax.robot.cli", "add_robot_commands"),
                     ("sats_jax.model.cli", "add_model_commands"),
                     ("sats_jax.assist.cli", "add_assist_commands"),
                     ("sats_jax.console.cli", "add_console_commands"),
                     ("sats_jax.console.camera_cli", "add_camera_commands")):
    try:
      out.append(getattr(importlib.import_module(module), fn))
    except ModuleNotFoundError as e:
      if not (module == e.name or module.startswith(f"{e.name}.")):
        raise                # the plugin exists but something it imports is missing: say so
      continue
  return out


def main(argv=None) -> int:
  xla_cache.enable()   # before anything compiles: programs kept on disk (SATS_XLA_CACHE; "off" turns it off)
  platform.keep_host_memory()   # freed host buffers stay in the process: a CPU prediction is not re-faulted in
  parser = build_parser()
  args = parser.parse_args(argv)
  try:
    return int(args.func(args) or 0)
  except UsageError as e:
    print(f"sats {args.command}: error: {e}", file=sys.stderr)
    return 2


if __name__ == "__main__":
  sys.exit(main())
