"""The ``sats`` command: parse, call one library function per subcommand, print.

Exit codes: 0 success, 2 bad input (what was wrong, where, what to do is
printed on stderr; nothing already written is touched), 1 anything else.
"""

from __future__ import annotations

import argparse
import sys

from sats_jax import actions as A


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
    print(f"step {entry['step']:3d}  {entry['action']}  held={held:10s} fg={entry['fg_centroid']}{flags}")
  print(f"wrote {len(trace) + 1} frames, contact_sheet.png and trace.json to {args.out}")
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

  for register in _plugins():
    register(sub)
  return parser


def _plugins():
  """Subcommands that live beside their library code (registered if present)."""
  import importlib  # pylint: disable=g-import-not-at-top
  out = []
  for module, fn in (("sats_jax.robot.cli", "add_robot_commands"),):
    try:
      out.append(getattr(importlib.import_module(module), fn))
    except ModuleNotFoundError:
      continue
  return out


def main(argv=None) -> int:
  parser = build_parser()
  args = parser.parse_args(argv)
  try:
    return int(args.func(args) or 0)
  except UsageError as e:
    print(f"sats {args.command}: error: {e}", file=sys.stderr)
    return 2


if __name__ == "__main__":
  sys.exit(main())
