"""JAX's persistent compilation cache for the ``sats`` commands.

The batched MJX rollout of ``sats generate`` (and the model and decoder
programs of the other commands) take seconds to compile and are the same
programs every time a command runs with the same shapes.  JAX can keep
compiled programs on disk (``jax_compilation_cache_dir``); the CLI turns that
on, so a command pays its compile once per machine, JAX version and shapes.

``SATS_XLA_CACHE`` chooses:
  unset       ``$XDG_CACHE_HOME/sats_jax/xla`` (``~/.cache/sats_jax/xla``)
  a path      that folder
  ``off``     no persistent cache (also ``0``, ``none``, ``false``, ``no``)

A program's cache key covers its HLO, the compile options, the JAX/XLA
versions and the device, so a stale entry is never used; entries under
``MIN_COMPILE_S`` of compile time are not written.  The folder is not capped
(JAX's ``jax_compilation_cache_max_size`` needs the ``filelock`` package, which
the GPU image lacks, and turns the cache off without it): delete it to clear it.
"""

from __future__ import annotations

import os
from pathlib import Path
import sys

ENV = "SATS_XLA_CACHE"
OFF = ("off", "0", "none", "false", "no")
MIN_COMPILE_S = 1.0


def cache_dir(environ=None) -> Path | None:
  """The folder ``SATS_XLA_CACHE`` names (or the default), None when it is off."""
  environ = os.environ if environ is None else environ
  value = environ.get(ENV, "").strip()
  if value.lower() in OFF:
    return None
  if value:
    return Path(value).expanduser()
  base = environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
  return Path(base) / "sats_jax" / "xla"


def enable(environ=None, min_compile_s: float = MIN_COMPILE_S) -> Path | None:
  """Points JAX's persistent compilation cache at ``cache_dir()``; returns it (None: off).

  Call before the first compile of the process (JAX reads the setting when it
  first compiles).  A folder that cannot be made or written leaves the cache
  off and says so on stderr (stdout may be a command's JSON).
  """
  path = cache_dir(environ)
  if path is None:
    return None
  try:
    path.mkdir(parents=True, exist_ok=True)
    if not os.access(path, os.W_OK | os.X_OK):
      raise PermissionError("not writable")
  except OSError as e:
    print(f"sats: compilation cache off: cannot write to {path} ({e}); set {ENV}=off or another folder",
          file=sys.stderr, flush=True)
    return None
  import jax  # pylint: disable=g-import-not-at-top
  jax.config.update("jax_compilation_cache_dir", str(path))
  jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_s))
  return path
