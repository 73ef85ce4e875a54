"""What bounds a prediction, from XLA's cost analysis: bytes and flops of the compiled programs.

Compiles (does not run) on whatever backend is there:

* the decoder for one robot (64x64, L=20, k=5, ``synthetic.moving_blob``
  inputs), every step inlined (``unroll=True``: a loop body would be counted
  once), for ``fork_at`` centroid and segment: ``bytes_accessed`` per robot,
  and the batched throughput a memory bandwidth allows (``--bandwidth-gbs``,
  default an H100's 3,350 GB/s);
* the paper network's model part for one robot (``window_logits``, unrolled):
  ``flops`` per robot, and the batched throughput a FLOP rate allows
  (``--tflops``, default an H100's 989 dense bf16 TFLOP/s, an upper bound).

The figures are the compiler's estimate for the backend it ran on (the CPU
compiler fuses differently from the GPU's); ``backend`` says which.  Writes
``benchmarks/results/decoder_cost_<device>.json``.

  JAX_PLATFORMS=cpu python benchmarks/decoder_cost.py     # ~1 minute on a 2-core CPU
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

# Runnable as `python benchmarks/<name>.py` from anywhere: the repo root on the path.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common  # noqa: E402
from sats_jax.decode import FG_THRESHOLD, DecodeConfig, synthetic  # noqa: E402
from sats_jax.model import configs, incremental, network  # noqa: E402


def decoder_cost(height: int, width: int, length: int, k: int, bandwidth_gbs: float) -> dict:
  transitions, init = synthetic.moving_blob(np.random.default_rng(0), length=length, height=height, width=width,
                                            fork_rate=0.5)
  args = (jnp.asarray(transitions), jnp.asarray(init), jnp.float32(0.1), jnp.float32(FG_THRESHOLD))
  out = {"transitions_bytes": int(transitions.astype(np.float32).nbytes)}
  for fork_at in ("centroid", "segment"):
    config = DecodeConfig(k=k, beam_per_state=k, fork_at=fork_at)
    cost = common.cost_analysis(common.unrolled_decoder(config, transitions.shape, init.shape).lower(*args).compile(),
                                bandwidth_gbs)
    cost["bytes_per_transition_byte"] = cost["bytes_accessed"] / out["transitions_bytes"]
    out[fork_at] = cost
  return out


def model_cost(tflops: float) -> dict:
  config = configs.get_config("paper").model
  params = jax.eval_shape(lambda key: network.init_params(config, key), jax.random.key(0))
  state = jax.eval_shape(lambda: incremental.init_stream(config))
  frame = jax.ShapeDtypeStruct((*config.image_size, 3), jnp.uint8)
  window = common.cost_analysis(jax.jit(lambda p, s: incremental.window_logits(p, s, config=config, unroll=True))
                     .lower(params, state).compile())
  encode = common.cost_analysis(jax.jit(lambda p, f: incremental.encode_frame(p, f, config=config)).lower(params, frame).compile())
  return {"window_logits": window, "encode_frame": encode,
          "compute_bound_robots_per_s": tflops * 1e12 / (window["flops"] + encode["flops"])}


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--bandwidth-gbs", type=float, default=common.BANDWIDTH_GBS["nvidia_h100_80gb_hbm3"],
                      help="memory bandwidth for the bound (GB/s; default an H100's)")
  parser.add_argument("--tflops", type=float, default=989.0, help="FLOP rate for the bound (TFLOP/s)")
  parser.add_argument("--skip-model", action="store_true", help="the decoder only")
  parser.add_argument("--out", type=Path, default=None)
  args = parser.parse_args(argv)
  results = {**common.header(), "backend": jax.default_backend(),
             "sizes": dict(height=64, width=64, length=20, k=5), "bandwidth_gbs": args.bandwidth_gbs,
             "tflops": args.tflops, "decoder": decoder_cost(64, 64, 20, 5, args.bandwidth_gbs)}
  if not args.skip_model:
    results["model"] = model_cost(args.tflops)
  results["note"] = ("XLA cost analysis of compiled (not run) programs on this backend; unrolled so every step "
                     "counts. bytes_accessed counts each fusion's operands whole (a gather of a few rows counts "
                     "its whole source), so it can overstate the traffic, and memory_bound_robots_per_s = "
                     "bandwidth / bytes_accessed is then no bound (the H200 measured 5,268 robots/s batched). "
                     "compute_bound_robots_per_s = tflops / (window_logits + encode_frame flops)")
  out = args.out or Path(__file__).resolve().parent / "results" / f"decoder_cost_{common.device_slug()}.json"
  common.write_results(str(out), results)
  for fork_at in ("centroid", "segment"):
    d = results["decoder"][fork_at]
    print(f"decoder {fork_at}: {d['bytes_accessed'] / 1e6:.0f} MB per robot "
          f"({d['bytes_per_transition_byte']:.1f}x the transitions; gathers counted whole, an overcount): "
          f"bandwidth / bytes = {d['memory_bound_robots_per_s']:.0f} robots/s")
  if "model" in results:
    m = results["model"]
    print(f"model: {m['window_logits']['flops'] / 1e9:.1f} GFLOP window + {m['encode_frame']['flops'] / 1e9:.2f} "
          f"encode per robot: at most {m['compute_bound_robots_per_s']:.0f} robots/s at {args.tflops:.0f} TFLOP/s")
  return 0


if __name__ == "__main__":
  sys.exit(main())
