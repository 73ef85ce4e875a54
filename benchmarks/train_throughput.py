"""How fast does N train?  Samples/s and step time of ``train_step``: paper and small, fp32 and bf16, by batch.

For each (config, dtype, global batch) it builds the jitted, donating,
data-parallel ``train_step`` of ``sats_jax.model.train`` on all local devices,
a random batch of valid windows already on the devices, and times the step
(the compiled executable, lowered once: compile time apart; a warm-up; every
timed call ends in ``block_until_ready``; median of repeats).  FLOPs per step
come from XLA's ``cost_analysis`` of that executable (with them the achieved
TFLOP/s, for a roofline) and peak device memory from ``memory_stats`` where the
backend has them.  A batch that does not fit is recorded with its error and the
sweep goes on.  Writes ``benchmarks/results/train_throughput_<device>.json``
(``..._quick.json`` with ``--quick``) after every measurement.

  python benchmarks/train_throughput.py            # GPU: both configs, a few minutes
  JAX_PLATFORMS=cpu python benchmarks/train_throughput.py --quick   # small only, batches 2 and 4
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

try:
  from benchmarks import common
except ModuleNotFoundError:  # run as a script from outside the repo root
  sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
  from benchmarks import common  # pylint: disable=g-import-not-at-top

from sats_jax.model import configs as C
from sats_jax.model import input_pipeline as I
from sats_jax.model import network as N
from sats_jax.model import train as T

FULL = {"paper": (8, 32, 64), "small": (16, 64, 256)}
QUICK = {"small": (2, 4)}
DTYPES = ("float32", "bfloat16")


def _flops(compiled) -> tuple[float | None, float | None]:
  """(flops, bytes accessed) per call from XLA's cost analysis, if the backend gives them."""
  try:
    cost = compiled.cost_analysis()
  except Exception:  # pylint: disable=broad-except
    return None, None
  if isinstance(cost, (list, tuple)):
    cost = cost[0] if cost else None
  if not cost:
    return None, None
  flops, nbytes = cost.get("flops"), cost.get("bytes accessed")
  return (float(flops) if flops is not None else None, float(nbytes) if nbytes is not None else None)


def _peak_memory() -> int | None:
  try:
    stats = jax.local_devices()[0].memory_stats()
  except Exception:  # pylint: disable=broad-except
    return None
  return int(stats["peak_bytes_in_use"]) if stats and "peak_bytes_in_use" in stats else None


def measure(name: str, dtype: str, batch_size: int, repeats: int) -> dict:
  """One (config, dtype, batch) point."""
  config = C.get_config(name, dtype=dtype, batch_size=batch_size)
  shardings = T.make_mesh(jax.local_devices())
  row = {"config": name, "dtype": dtype, "batch_size": batch_size, "devices": shardings.mesh.size,
         "image_size": list(config.model.image_size), "c": config.model.c, "L": config.model.L}
  if batch_size % shardings.mesh.size:
    return {**row, "error": f"batch {batch_size} is not a multiple of {shardings.mesh.size} devices"}
  state = T.init_state(config, jax.random.key(0), shardings)
  row["params"] = N.param_count(state.params)
  batch = jax.device_put(I.synthetic_batch(config.model, batch_size, seed=1), shardings.batch)
  key = jax.device_put(jax.random.key(2), shardings.replicated)
  step = T.jit_train_step(T.train_step_fn(config), shardings)
  t0 = time.perf_counter()
  compiled = step.lower(state, batch, key).compile()
  row["compile_s"] = time.perf_counter() - t0
  row["flops_per_step"], row["bytes_accessed_per_step"] = _flops(compiled)

  def run():
    nonlocal state
    state, metrics = compiled(state, batch, key)
    return metrics

  first, median, metrics = common.timed(run, repeats=repeats, warmup=1)
  row.update(first_call_s=first, step_ms=median * 1e3, samples_per_s=batch_size / median,
             loss=float(metrics["loss"]), peak_bytes=_peak_memory())
  if row["flops_per_step"]:
    row["tflops_per_s"] = row["flops_per_step"] / median / 1e12
  return row


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--quick", action="store_true", help="the small config at batches 2 and 4 (CPU smoke run)")
  parser.add_argument("--configs", default=None, help="comma-separated subset of paper,small")
  parser.add_argument("--repeats", type=int, default=None, help="timed steps per point (default 10, quick 3)")
  parser.add_argument("--out", default=None, help="results JSON (default by device)")
  args = parser.parse_args(argv)
  sweep = QUICK if args.quick else FULL
  if args.configs:
    sweep = {k: v for k, v in sweep.items() if k in args.configs.split(",")}
  repeats = args.repeats or (3 if args.quick else 10)
  out = args.out or (f"benchmarks/results/train_throughput_{common.device_slug()}"
                     f"{'_quick' if args.quick else ''}.json")
  results = {**common.header(), "repeats": repeats, "points": [],
             "note": "synthetic batches of valid windows; step = forward + backward + Adam, data parallel over "
                     "local devices; flops from XLA cost_analysis of the compiled step"}
  for name, batches in sweep.items():
    for dtype in DTYPES:
      for batch_size in batches:
        try:
          row = measure(name, dtype, batch_size, repeats)
        except Exception as e:  # pylint: disable=broad-except
          row = {"config": name, "dtype": dtype, "batch_size": batch_size, "error": f"{type(e).__name__}: {e}"[:500]}
        results["points"].append(row)
        if "error" in row:
          print(f"{name:6s} {dtype:9s} B={batch_size:4d}  error: {row['error'][:120]}")
        else:
          tf = f", {row['tflops_per_s']:.2f} TFLOP/s" if row.get("tflops_per_s") else ""
          print(f"{name:6s} {dtype:9s} B={batch_size:4d}  {row['step_ms']:9.1f} ms/step  "
                f"{row['samples_per_s']:8.1f} samples/s  compile {row['compile_s']:.1f} s{tf}")
        common.write_results(out, results)  # partial results survive a time-out
        jax.clear_caches()
  return 0


if __name__ == "__main__":
  sys.exit(main())
