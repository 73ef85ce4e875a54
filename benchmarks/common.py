"""Shared helpers for the benchmark scripts: device facts, timing, results JSON.

Timing rule (brax's): compile time and run time apart; every output
``block_until_ready``; the median of repeats after a warm-up; MJX rollouts
timed from the third call (the second can recompile on weak types).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import re
import statistics
import time

import jax
import jax.numpy as jnp

from sats_jax import fileio
from sats_jax import provenance


device_kind = provenance.device_kind
device_slug = provenance.device_slug
git_commit = provenance.git_commit
header = provenance.header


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


def tile_batch(pool: jax.Array, size: int) -> jax.Array:
  """``size`` items (robots) from a pool of them along axis 0, on the device (one copy, no slice of a
  full batch)."""
  reps = -(-size // pool.shape[0])
  batch = jnp.tile(pool, (reps,) + (1,) * (pool.ndim - 1))
  return batch if batch.shape[0] == size else batch[:size]


def write_results(path: str, results: dict) -> None:
  os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
  fileio.write_json(path, results)
  print(f"wrote {path}")


# HBM peak bandwidth by device slug, GB/s (datasheets).
BANDWIDTH_GBS = {"nvidia_h100_80gb_hbm3": 3350.0, "nvidia_h200": 4800.0}


def cost_analysis(compiled, bandwidth_gbs: float | None = None) -> dict:
  """``bytes_accessed`` and ``flops`` of a compiled program (XLA's estimate; a loop body counts once).

  With ``bandwidth_gbs`` also ``memory_bound_robots_per_s`` = bandwidth / bytes (one robot per program).
  """
  analysis = compiled.cost_analysis()
  analysis = analysis[0] if isinstance(analysis, (list, tuple)) else analysis
  out = {"bytes_accessed": float(analysis.get("bytes accessed", 0.0)), "flops": float(analysis.get("flops", 0.0))}
  if bandwidth_gbs and out["bytes_accessed"]:
    out["memory_bound_robots_per_s"] = bandwidth_gbs * 1e9 / out["bytes_accessed"]
  return out


def unrolled_decoder(config, transitions_shape, init_states_shape):
  """The one-robot decoder of ``config`` (a ``DecodeConfig``) with every step inlined, jitted, for XLA's cost
  analysis (a loop body counts once): ``fn(transitions, init_states, eps, threshold)``."""
  import dataclasses  # pylint: disable=g-import-not-at-top
  from sats_jax.decode import beam  # pylint: disable=g-import-not-at-top   (the world benchmarks need none of it)
  static = beam.static_config(dataclasses.replace(config, unroll=True), transitions_shape, init_states_shape)
  return jax.jit(functools.partial(beam._decode, config=static))  # pylint: disable=protected-access


_SOLVER_SPEC = re.compile(r"^i(\d+)l(\d+)([pe])$")


def solver_variant(scene, spec: str | None):
  """``scene`` with the solver ``spec`` "i<iterations>l<ls_iterations><p|e>" (e: elliptic cones);
  None or "" keeps the scene's own.  Raises ValueError naming the bad spec."""
  if not spec:
    return scene
  m = _SOLVER_SPEC.match(spec)
  if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
    raise ValueError(f"solver spec {spec!r}: expected i<iterations>l<ls_iterations><p|e>, e.g. i4l4p or i3l2e")
  return dataclasses.replace(scene, iterations=int(m.group(1)), ls_iterations=int(m.group(2)),
                             cone="elliptic" if m.group(3) == "e" else "pyramidal")


def solver_spec(scene) -> str:
  """The spec of ``scene``'s own solver settings (the inverse of ``solver_variant``)."""
  return f"i{scene.iterations}l{scene.ls_iterations}{'e' if scene.cone == 'elliptic' else 'p'}"
