"""How fast is the fork/beam decoder?  Jitted vs the NumPy/OpenCV reference, and batched.

Measures, on the same model-like inputs (``synthetic.moving_blob``, 64x64,
L=20, k=5): the latency p50/p99 of ``decode`` for one robot and of
``decode_reference`` on the host, and the throughput of ``decode_batch`` for
64 and 1024 robots.  Inputs are on the device before timing; every timed call
ends in ``block_until_ready``; the first call (compile + one run) is reported
apart as compile time.  Writes ``benchmarks/results/decoder_speed_<device>.json``
(``..._quick.json`` with ``--quick``), atomically.

  python benchmarks/decoder_speed.py                 # GPU: about a minute
  JAX_PLATFORMS=cpu python benchmarks/decoder_speed.py --quick   # smoke run, seconds
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from sats_jax import fileio
from sats_jax import provenance
from sats_jax.decode import decode, decode_batch, decode_reference, synthetic

FULL = dict(height=64, width=64, length=20, k=5, robots=(64, 1024))
QUICK = dict(height=16, width=16, length=5, k=5, robots=(4, 16))
POOL = 8  # distinct robots, tiled to the batch sizes on the device


def _timed(fn, repeats: int) -> tuple[float, np.ndarray]:
  """Seconds of the first call, and of ``repeats`` later calls."""
  start = time.perf_counter()
  jax.block_until_ready(fn())
  first = time.perf_counter() - start
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(fn())
    times.append(time.perf_counter() - start)
  return first, np.array(times)


def _tile(pool: jax.Array, robots: int) -> jax.Array:
  """``robots`` robots from a pool of them, on the device (one copy, no slice of a full batch)."""
  reps = -(-robots // pool.shape[0])
  batch = jnp.tile(pool, (reps,) + (1,) * (pool.ndim - 1))
  return batch if batch.shape[0] == robots else batch[:robots]


def _ms(times: np.ndarray, q: float) -> float:
  return float(np.percentile(times, q) * 1e3)


def run(sizes: dict, repeats: int, reference_repeats: int, eps: float) -> dict:
  """Runs the measurements and returns the results dict."""
  rng = np.random.default_rng(0)
  pool = [synthetic.moving_blob(rng, length=sizes["length"], height=sizes["height"],
                                width=sizes["width"], fork_rate=0.5) for _ in range(POOL)]
  transitions_np, init_np = pool[0]
  k = sizes["k"]
  transitions, init = jax.device_put(transitions_np), jax.device_put(init_np)

  compile_s, jax_times = _timed(lambda: decode(transitions, init, k=k, eps=eps), repeats)
  ref_times = []
  for _ in range(reference_repeats):
    start = time.perf_counter()
    reference = decode_reference(transitions_np, init_np, k=k, eps=eps)
    ref_times.append(time.perf_counter() - start)
  ref_times = np.array(ref_times)
  got = jax.tree.map(np.asarray, decode(transitions, init, k=k, eps=eps))
  agree = bool(np.array_equal(got.actions, reference.actions)
               and np.allclose(got.probs, reference.probs, rtol=1e-4))

  pool_t = jnp.stack([p[0] for p in pool])
  pool_s = jnp.stack([p[1] for p in pool])
  batches = {}
  for robots in sizes["robots"]:
    batch_t, batch_s = _tile(pool_t, robots), _tile(pool_s, robots)
    jax.block_until_ready((batch_t, batch_s))
    first, times = _timed(lambda: decode_batch(batch_t, batch_s, k=k, eps=eps), max(3, repeats // 5))
    batches[robots] = dict(compile_s=first - float(np.median(times)), p50_ms=_ms(times, 50),
                           robots_per_s=robots / float(np.median(times)))
    del batch_t, batch_s

  return {
      "sizes": dict(height=sizes["height"], width=sizes["width"], length=sizes["length"], k=k,
                    eps=eps, beam_per_state=k, states=10),
      "jax_p50_ms": _ms(jax_times, 50),
      "jax_p99_ms": _ms(jax_times, 99),
      "jax_compile_s": compile_s - float(np.median(jax_times)),
      "reference_p50_ms": _ms(ref_times, 50),
      "reference_p99_ms": _ms(ref_times, 99),
      "speedup_p50": float(np.median(ref_times) / np.median(jax_times)),
      "jax_matches_reference": agree,
      "batched": {str(r): v for r, v in batches.items()},
      "robots_per_s_1024": batches[1024]["robots_per_s"] if 1024 in batches else None,
      **{f"robots_per_s_{r}": v["robots_per_s"] for r, v in batches.items()},
      "e2e_p50_ms": None,
      "e2e_note": "model -> decode end to end: null until sats_jax.model exists",
      "inputs": f"synthetic.moving_blob(fork_rate=0.5), {POOL} distinct robots tiled to each batch",
      "repeats": repeats,
      "reference_repeats": reference_repeats,
  }


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--repeats", type=int, default=50, help="timed calls of the jitted decoder")
  parser.add_argument("--reference-repeats", type=int, default=5, help="timed calls of the reference")
  parser.add_argument("--eps", type=float, default=0.1)
  parser.add_argument("--out", type=Path, default=None, help="results JSON (default by device)")
  parser.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run on the CPU")
  args = parser.parse_args(argv)
  sizes = QUICK if args.quick else FULL
  results = run(sizes, args.repeats, args.reference_repeats, args.eps)
  out = args.out or Path(__file__).resolve().parent / "results" / (
      f"decoder_speed_{provenance.device_slug()}{'_quick' if args.quick else ''}.json")
  results = {**provenance.header(), **results,
             "command": "python " + " ".join([sys.argv[0]] + (argv if argv is not None else sys.argv[1:]))}
  out.parent.mkdir(parents=True, exist_ok=True)
  fileio.write_json(out, results)
  print(f"jax {results['jax_p50_ms']:.2f} ms p50, reference {results['reference_p50_ms']:.1f} ms p50, "
        f"speedup {results['speedup_p50']:.0f}x; batched " + ", ".join(
            f"{r}: {v['robots_per_s']:.0f} robots/s" for r, v in results["batched"].items()))
  print(f"wrote {out}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
