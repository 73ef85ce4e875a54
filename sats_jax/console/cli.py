"""``sats console``: parse, call ``launch.run_console``, report errors.

``add_console_commands(subparsers)`` registers it on the main ``sats`` parser
(``func(args)`` returns the exit code: 0 after a clean stop, 2 bad input, 1 a
robot link or the address failed; errors are printed as ``sats console:
error: ...`` on stderr).
"""

from __future__ import annotations

import argparse

from sats_jax.cli_args import add_confidence, bind_port, coverage_level, fail, positive_int


def _pace(text: str) -> float:
  try:
    value = float(text)
  except ValueError:
    value = -1.0
  if not 0 <= value <= 60:
    raise argparse.ArgumentTypeError(f"expected seconds in [0, 60], got {text!r}")
  return value


def _fail(message: str, code: int) -> int:
  return fail("console", message, code)


def _cmd_console(args) -> int:
  from sats_jax.console import launch  # pylint: disable=g-import-not-at-top
  from sats_jax.robot import interface as I  # pylint: disable=g-import-not-at-top
  try:
    for link in args.robot_link:
      launch.parse_link(link)
    launch.camera_setup(args.camera, args.robot_link, args.camera_file)
    return launch.run_console(args.robots, args.checkpoint, args.robot_link, host=args.host, port=args.port,
                              token=args.robot_token, pace_s=args.pace, cameras=args.camera,
                              camera_file=args.camera_file, record=args.record, sequence_type=args.sequence_type,
                              coverage=args.coverage, confidence=args.confidence)
  except (ValueError, FileNotFoundError, NotADirectoryError) as e:   # DatasetError is a ValueError
    return _fail(str(e), 2)
  except I.RobotError as e:
    return _fail(f"robot link: {e}", 1)
  except OSError as e:
    return _fail(f"cannot serve on {args.host}:{args.port}: {e}", 1)


def add_console_commands(subparsers) -> None:
  """Registers ``sats console`` on the main parser's subparsers."""
  c = subparsers.add_parser("console", help="the browser operator console: drive robots with SATS suggestions")
  c.add_argument("--robots", type=positive_int, default=1, help="simulated gm robots (default 1)")
  c.add_argument("--checkpoint", default=None,
                 help="a `sats train` workdir or a model bundle (default: the model sats demo uses: the bundled "
                      "one, else the demo's own, trained and cached on first use)")
  c.add_argument("--robot-link", action="append", default=[], metavar="HOST:PORT",
                 help="drive this crane controller (`sats robot emulate` or the real one) instead of simulated "
                      "robots; repeat for several")
  c.add_argument("--robot-token", default=None, help="the robot link's shared token, if it needs one")
  c.add_argument("--host", default="127.0.0.1", help="address to serve on (default: %(default)s, this machine only)")
  c.add_argument("--port", type=bind_port, default=8000, help="TCP port, 0 for a free one (default: %(default)s)")
  c.add_argument("--pace", type=_pace, default=0.5,
                 help="seconds between two autonomous actions of a robot (default: %(default)s)")
  c.add_argument("--camera", action="append", default=[], metavar="SRC",
                 help="a host camera watching the crane of the matching --robot-link: a device index (0), a video "
                      "file or a stream URL (OpenCV VideoCapture); repeat once per link")
  c.add_argument("--camera-file", default=None, metavar="FILE",
                 help="the camera's region of interest and colours (`sats camera calibrate --out FILE`)")
  c.add_argument("--record", default=None, metavar="DIR",
                 help="append every finished task to this dataset folder (read by sats datasets / sats train)")
  c.add_argument("--sequence-type", default=None, metavar="NAME",
                 help="the sequence type of the recorded tasks (default: recorded)")
  c.add_argument("--coverage", type=coverage_level, default=None,
                 help="show the fewest suggestions that hold the next intended sequence with this probability "
                      "(the model's conformal threshold; at most 5)")
  add_confidence(c)   # a number key runs a row's n* steps
  c.set_defaults(func=_cmd_console)
