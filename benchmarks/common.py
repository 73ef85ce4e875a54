"""Shared helpers for the benchmark scripts: device facts, timing, results JSON.

Timing rule (brax's): compile time and run time apart; every output
``block_until_ready``; the median of repeats after a warm-up; MJX rollouts
timed from the third call (the second can recompile on weak types).
"""

from __future__ import annotations

import datetime
import os
import statistics
import subprocess
import sys
import time

import jax

from sats_jax import fileio


def device_kind() -> str:
  d = jax.devices()[0]
  return d.device_kind if d.platform != "cpu" else "cpu"


def device_slug() -> str:
  return "".join(c if c.isalnum() else "_" for c in device_kind().lower()).strip("_")


def git_commit() -> str:
  """HEAD (with -dirty for modified tracked files), or $SATS_GIT_COMMIT where the tree has no .git."""
  if os.environ.get("SATS_GIT_COMMIT"):
    return os.environ["SATS_GIT_COMMIT"]
  try:
    out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                         cwd=os.path.dirname(os.path.abspath(__file__)))
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                           text=True, cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip()
    return out.stdout.strip() + ("-dirty" if dirty else "")
  except (OSError, subprocess.CalledProcessError):
    return os.environ.get("SATS_GIT_COMMIT", "unknown")


def timed(fn, *args, repeats: int = 5, warmup: int = 2):
  """(first-call seconds incl. compile, median seconds of ``repeats`` later calls, last output)."""
  t0 = time.perf_counter()
  out = jax.block_until_ready(fn(*args))
  first = time.perf_counter() - t0
  for _ in range(warmup):
    out = jax.block_until_ready(fn(*args))
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    times.append(time.perf_counter() - t0)
  return first, statistics.median(times), out


def header() -> dict:
  return {
      "command": " ".join(["python"] + sys.argv),
      "git_commit": git_commit(),
      "device_kind": device_kind(),
      "device_count": jax.device_count(),
      "jax_version": jax.__version__,
      "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
  }


def write_results(path: str, results: dict) -> None:
  os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
  fileio.write_json(path, results)
  print(f"wrote {path}")
