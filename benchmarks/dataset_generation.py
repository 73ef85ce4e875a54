"""Dataset generation time: the full ``gm`` dataset (22 types x 100 instances) at 64x64, written.

Runs ``sats_jax.data.generate`` twice on the MJX backend: the first run
includes the compile of the batched rollout, the second is the steady state
(the target: <= 30 s on one H100, writing included).  Then the MuJoCo C backend
on a slice (``--cpu-instances`` per type) for comparison, extrapolated per
episode to the full size and labelled as such.  Writes
``benchmarks/results/dataset_generation_<device>.json``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

# Runnable as `python benchmarks/<name>.py` from anywhere: the repo root on the path.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common  # noqa: E402
from sats_jax.data import generate as G  # noqa: E402


def timed_generate(config, root) -> tuple[float, dict, dict]:
  """Wall seconds of ``generate`` (the world's build included), its stats and its own breakdown."""
  t0 = time.perf_counter()
  parts = {}
  stats = G.generate(config, root, progress=False, timings=parts)
  return time.perf_counter() - t0, stats, {k: round(v, 2) for k, v in parts.items()}


def main():
  parser = argparse.ArgumentParser()
  parser.add_argument("--instances", type=int, default=100, help="per sequence type (paper: 100)")
  parser.add_argument("--batch-size", type=int, default=2200)
  parser.add_argument("--cpu-instances", type=int, default=1)
  parser.add_argument("--out", default=None)
  args = parser.parse_args()
  tmp = tempfile.mkdtemp(prefix="sats_gen_bench_")
  try:
    cfg = G.GenerateConfig(dataset="gm", instances=args.instances, backend="mjx", batch_size=args.batch_size,
                           shard_size=256)
    first_s, _, first_parts = timed_generate(cfg, f"{tmp}/first")
    steady_s, stats, steady_parts = timed_generate(cfg, f"{tmp}/second")
    size_mb = sum(p.stat().st_size for p in Path(f"{tmp}/second").iterdir()) / 1e6
    cpu_cfg = G.GenerateConfig(dataset="gm", instances=args.cpu_instances, backend="cpu", shard_size=256)
    cpu_s, cpu_stats, _ = timed_generate(cpu_cfg, f"{tmp}/cpu")
  finally:
    shutil.rmtree(tmp, ignore_errors=True)
  frames = stats["actions_total"] + stats["sequences"]
  per_ep_cpu = cpu_s / cpu_stats["sequences"]
  results = {
      **common.header(),
      "dataset": "gm", "sequences": stats["sequences"], "actions_total": stats["actions_total"],
      "frames": frames, "image_size": stats["image_size"], "bytes_on_disk_mb": round(size_mb, 1),
      "mjx_batch_size": args.batch_size,
      "mjx_first_run_s_incl_compile": round(first_s, 2), "mjx_steady_s": round(steady_s, 2),
      "mjx_frames_per_s": frames / steady_s,
      "mjx_first_run_parts_s": first_parts, "mjx_steady_parts_s": steady_parts,
      "parts_note": ("generate()'s own clock: rollout_s = the batched device rollout and its copy to the host "
                     "(the first run's includes the compile), store_s = the host's checks and the shard "
                     "writes (deflate on a thread pool of min(16, CPUs)) the rollout did not hide"),
      "host_cpus": os.cpu_count(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
      "cpu_backend_sequences": cpu_stats["sequences"], "cpu_backend_s": round(cpu_s, 2),
      "cpu_backend_s_per_sequence": per_ep_cpu,
      "cpu_backend_full_gm_s_extrapolated": per_ep_cpu * stats["sequences"],
      "target_h100_s": 30,
  }
  out = args.out or f"benchmarks/results/dataset_generation_{common.device_slug()}.json"
  common.write_results(out, results)
  print({k: results[k] for k in ("mjx_first_run_s_incl_compile", "mjx_steady_s", "mjx_frames_per_s",
                                 "cpu_backend_full_gm_s_extrapolated")})


if __name__ == "__main__":
  main()
