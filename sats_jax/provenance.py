"""Where a number came from: the command, git commit, device kind and date of a run.

Every results JSON (benchmarks and experiments) starts with ``header()``.
"""

from __future__ import annotations

import datetime
import os
import subprocess
import sys
from pathlib import Path

import jax

ROOT = Path(__file__).resolve().parent.parent


def device_kind() -> str:
  d = jax.devices()[0]
  return d.device_kind if d.platform != "cpu" else "cpu"


def device_slug() -> str:
  """``device_kind()`` as a file-name part, e.g. ``nvidia_h100_80gb_hbm3``."""
  return "".join(c if c.isalnum() else "_" for c in device_kind().lower()).strip("_")


# What runs write, not what they run: a tree whose only changes are here still runs HEAD's code, so that
# the tables can be regenerated one after another in one checkout.  Everything else counts (the models
# in sats_jax/assets and their calibration.json too).
OUTPUTS = ("experiments/results", "benchmarks/results", "docs", "README.md")


def git_commit() -> str:
  """HEAD, with -dirty where a tracked file outside ``OUTPUTS`` differs from it; $SATS_GIT_COMMIT where the
  tree has no .git."""
  if os.environ.get("SATS_GIT_COMMIT"):
    return os.environ["SATS_GIT_COMMIT"]
  try:
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, cwd=ROOT)
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "."]
                           + [f":(exclude){path}" for path in OUTPUTS],
                           capture_output=True, text=True, cwd=ROOT).stdout.strip()
    return head.stdout.strip() + ("-dirty" if dirty else "")
  except (OSError, subprocess.CalledProcessError):
    return "unknown"


def _portable(arg: str) -> str:
  """An argument without this machine's paths: an absolute path inside the repo made relative, one outside it
  ``.../<its name>`` (where the output went on that machine says nothing about the result).

  The path may follow ``=`` (``--out=/abs``, ``gm=/abs``); anything else is returned as it is.
  """
  head, sep, rest = arg.partition("=/")
  head, sep, value = (head, "=", "/" + rest) if sep else ("", "", arg)
  if not value.startswith("/"):
    return arg
  for path in (Path(os.path.abspath(value)), Path(value).resolve()):
    try:
      return head + sep + str(path.relative_to(ROOT))
    except ValueError:
      pass
  return head + sep + (".../" + Path(value).name if Path(value).name else value)


def command() -> str:
  """The command line without this machine's paths: ``sats ...`` for the entry point, the script and every
  absolute path argument relative to the repo or, outside it, ``.../<name>`` (``_portable``)."""
  program = sys.argv[0] if sys.argv and sys.argv[0] else "python"
  args = [_portable(a) for a in sys.argv[1:]]
  if Path(program).name == "sats":
    return " ".join(["sats"] + args)
  script = program if program.startswith("-") else _portable(os.path.abspath(program))   # python -c / -m
  return " ".join(["python", script] + args)


def header() -> dict:
  """command, git_commit, device_kind, device_count, jax_version, date (UTC)."""
  return {
      "command": command(),
      "git_commit": git_commit(),
      "device_kind": device_kind(),
      "device_count": jax.device_count(),
      "jax_version": jax.__version__,
      "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
  }
