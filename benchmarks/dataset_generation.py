"""Dataset generation time: the full ``gm`` dataset (22 types x 100 instances) at 64x64, written.

``--instances 500`` (11,000 sequences, five times the paper's) asks whether the rate holds as the
dataset grows (the target: 200 episodes/s sustained on one GPU).

First ``sats generate`` in fresh processes (``cli_runs``): with an empty
persistent compilation cache (``cli_cold_cache_s``: what the first run on a
machine costs, compile included), with the cache it filled
(``cli_warm_cache_s``: a later run), and with another empty cache
(``cli_cold_cache_again_s``).  Then
``sats_jax.data.generate`` twice in this process on the MJX backend, without
the persistent cache: the first run includes the compile of the batched
rollout, the second is the steady state (the target: <= 30 s on one H100,
writing included).  Then the MuJoCo C backend
on a slice (``--cpu-instances`` per type) for comparison, extrapolated per
episode to the full size and labelled as such.  Writes
``benchmarks/results/dataset_generation_<device>.json``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Runnable as `python benchmarks/<name>.py` from anywhere: the repo root on the path.
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks import common  # noqa: E402
from sats_jax.data import generate as G  # noqa: E402


def timed_generate(config, root) -> tuple[float, dict, dict]:
  """Wall seconds of ``generate`` (the world's build included), its stats and its own breakdown."""
  t0 = time.perf_counter()
  parts = {}
  stats = G.generate(config, root, progress=False, timings=parts)
  return time.perf_counter() - t0, stats, {k: round(v, 2) for k, v in parts.items()}


def cli_runs(args, tmp) -> dict:
  """``sats generate`` as a user runs it: fresh processes and JAX's persistent compilation cache.

  Three processes: ``cold_cache`` (an empty cache folder; the first process on a fresh
  machine also pays the CUDA libraries' first read from disk), ``warm_cache`` (the folder
  the first one filled) and ``cold_cache_again`` (a second empty folder: the compile again,
  without the libraries' first read).  Wall seconds from the process's start (interpreter,
  imports, device start-up, the world's build, the compile or the cache read, the rollout and
  the writes) to its exit.  A failed process is recorded with its exit code and stderr's tail.
  """
  command = [sys.executable, "-m", "sats_jax.cli", "generate", "--dataset", "gm", "--backend", "mjx",
             "--instances", str(args.instances), "--batch-size", str(args.batch_size),
             "--shard-size", str(args.shard_size)]
  path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
  out = {}
  for name, cache in (("cold_cache", "xla_cache"), ("warm_cache", "xla_cache"), ("cold_cache_again", "xla_cache_2")):
    env = {**os.environ, "SATS_XLA_CACHE": f"{tmp}/{cache}", "PYTHONPATH": path}
    t0 = time.perf_counter()
    run = subprocess.run(command + ["--out", f"{tmp}/cli_{name}"], env=env, cwd=tmp, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if run.returncode != 0:
      out[f"cli_{name}_error"] = f"exit {run.returncode}: {run.stderr[-2000:]}"
      print(f"sats generate failed ({name}, exit {run.returncode}):\n{run.stderr[-2000:]}", file=sys.stderr)
      break
    out[f"cli_{name}_s"] = round(wall, 2)
    files = sorted(p for p in Path(f"{tmp}/{cache}").rglob("*") if p.is_file())
    out[f"cli_{name}_cache_files"] = len(files)
  out["cli_command"] = " ".join(["sats"] + command[3:] + ["--out", "DIR"])
  out["cli_note"] = ("fresh processes, run before the in-process runs: cold_cache (empty SATS_XLA_CACHE folder; "
                     "the first process on the machine, so it also pays the CUDA libraries' first read from "
                     "disk), warm_cache (the folder cold_cache filled: compiled programs and XLA's GPU autotune "
                     "results), cold_cache_again (another empty folder: the compile again, the libraries "
                     "already in the page cache)")
  return out


def main():
  parser = argparse.ArgumentParser()
  parser.add_argument("--instances", type=int, default=100, help="per sequence type (paper: 100; 500: 11,000 "
                                                                    "sequences, the sustained-rate question)")
  parser.add_argument("--batch-size", type=int, default=G.GenerateConfig.batch_size,
                      help="episodes per device call (default: what sats generate runs)")
  parser.add_argument("--shard-size", type=int, default=G.GenerateConfig.shard_size,
                      help="episodes per shard (default: what sats generate runs)")
  parser.add_argument("--cpu-instances", type=int, default=1)
  parser.add_argument("--out", default=None)
  parser.add_argument("--no-cli", action="store_true", help="skip the two `sats generate` processes")
  args = parser.parse_args()
  tmp = tempfile.mkdtemp(prefix="sats_gen_bench_")
  try:
    cli = {} if args.no_cli else cli_runs(args, tmp)
    cfg = G.GenerateConfig(dataset="gm", instances=args.instances, backend="mjx", batch_size=args.batch_size,
                           shard_size=args.shard_size)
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
      "mjx_batch_size": args.batch_size, "shard_size": args.shard_size,
      "mjx_first_run_s_incl_compile": round(first_s, 2), "mjx_steady_s": round(steady_s, 2),
      "mjx_frames_per_s": frames / steady_s, "mjx_episodes_per_s": stats["sequences"] / steady_s,
      "mjx_first_run_parts_s": first_parts, "mjx_steady_parts_s": steady_parts,
      "parts_note": ("generate()'s own clock: rollout_s = dispatching the batched device rollouts and waiting "
                     "for each and its copy to the host (the first run's includes the compile; batch k + 1 rolls "
                     "out while batch k is stored), store_s = the host's checks and the shard writes (deflate on "
                     "a thread pool of min(16, CPUs)) the rollout did not hide"),
      "host_cpus": os.cpu_count(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
      "cpu_backend_sequences": cpu_stats["sequences"], "cpu_backend_s": round(cpu_s, 2),
      "cpu_backend_s_per_sequence": per_ep_cpu,
      "cpu_backend_full_gm_s_extrapolated": per_ep_cpu * stats["sequences"],   # to this run's sequences
      **cli,
      # each target where it applies: the paper-size dataset in 30 s on an H100, 11,000 sequences at 200/s
      **({"target_h100_s": 30} if stats["sequences"] == 2200 else {}),
      **({"target_episodes_per_s_at_11000": 200} if stats["sequences"] == 11000 else {}),
  }
  out = args.out or f"benchmarks/results/dataset_generation_{common.device_slug()}.json"
  common.write_results(out, results)
  print({k: results.get(k) for k in ("cli_cold_cache_s", "cli_warm_cache_s", "cli_cold_cache_again_s",
                                     "mjx_first_run_s_incl_compile", "mjx_episodes_per_s",
                                     "mjx_steady_s", "mjx_frames_per_s", "cpu_backend_full_gm_s_extrapolated")})


if __name__ == "__main__":
  main()
