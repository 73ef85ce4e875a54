"""Argument types and the error exit shared by the ``sats`` subcommands (model, assist, console, robot).

``sats_jax.cli`` builds the parser and imports the plugins' ``add_*_commands``,
so the plugins cannot import it back; what they share lives here.
"""

from __future__ import annotations

import argparse
import sys


def positive_int(text: str, least: int = 1) -> int:
  """argparse type: an integer >= 1 (>= ``least``)."""
  try:
    value = int(text)
  except ValueError:
    value = least - 1
  if value < least:
    raise argparse.ArgumentTypeError(f"expected an integer >= {least}, got {text!r}")
  return value


def non_negative_int(text: str) -> int:
  """argparse type: an integer >= 0."""
  return positive_int(text, least=0)


def positive_float(text: str) -> float:
  """argparse type: a finite number > 0."""
  try:
    value = float(text)
  except ValueError:
    value = float("nan")
  if not 0 < value < float("inf"):
    raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
  return value


def coverage_level(text: str) -> float:
  """argparse type: a coverage level in (0, 1)."""
  try:
    value = float(text)
  except ValueError:
    value = float("nan")
  if not 0 < value < 1:
    raise argparse.ArgumentTypeError(f"expected a coverage level in (0, 1), got {text!r}")
  return value


def port(text: str, allow_zero: bool = False) -> int:
  """argparse type: a TCP port, 1..65535 (0 too with ``allow_zero``: bind a free one)."""
  try:
    value = int(text)
  except ValueError:
    value = -1
  low = 0 if allow_zero else 1
  if not low <= value <= 65535:
    raise argparse.ArgumentTypeError(f"a TCP port is an integer in [{low}, 65535], got {text!r}")
  return value


def bind_port(text: str) -> int:
  """argparse type: a port to listen on, 0 for a free one."""
  return port(text, allow_zero=True)


def fail(command: str, message: str, code: int = 2) -> int:
  """Prints ``sats <command>: error: <message>`` on stderr and returns the exit code."""
  print(f"sats {command}: error: {message}", file=sys.stderr)
  return code


def confidence_level(text: str) -> float:
  """argparse type: a confidence theta in [0, 1]."""
  try:
    value = float(text)
  except ValueError:
    value = float("nan")
  if not 0.0 <= value <= 1.0:
    raise argparse.ArgumentTypeError(f"expected a confidence in [0, 1], got {text!r}")
  return value


def add_confidence(parser) -> None:
  """``--confidence theta``: a row's accept length n* is the largest m whose shown P(first m right) >= theta."""
  parser.add_argument("--confidence", type=confidence_level, default=None,
                      help="theta of each suggestion's accept length n*: the most steps whose calibrated "
                           "P(all right) >= theta (default 0.9)")
