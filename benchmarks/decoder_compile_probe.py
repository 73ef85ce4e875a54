"""First-call (compile) time of ``decode`` and ``decode_batch`` for one copy of the package.

  python benchmarks/decoder_compile_probe.py ROOT [BATCH]

ROOT is a folder holding a ``sats_jax`` package (the repo root, or an old commit's tree from
``git archive <commit> sats_jax | tar -x -C out/bisect/<commit>``), so several commits can be
compared side by side on one device (session 6 bisected a slow GPU compile of
``decode_batch`` this way: logs in ``benchmarks/results/logs_gpu_2026-12-13_h100_s6/bisect``).
Prints the seconds of each first call and the second batched call's milliseconds.
"""

import sys
import time

sys.path.insert(0, sys.argv[1] if len(sys.argv) > 1 else ".")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import sats_jax  # noqa: E402
from sats_jax.decode import decode, decode_batch  # noqa: E402

L, H, W, S = 20, 64, 64, 10   # decoder_speed's sizes (k = 5, eps = 0.1)


def main():
  root = sys.argv[1] if len(sys.argv) > 1 else "."
  batch = int(sys.argv[2]) if len(sys.argv) > 2 else 64
  print("timing", sats_jax.__file__, flush=True)   # which tree was imported
  t1 = jnp.full((L, H, W, S, S), 0.1, jnp.float32)
  s1 = jnp.full((H, W, S), 0.1, jnp.float32)
  t0 = time.perf_counter()
  jax.block_until_ready(decode(t1, s1, k=5, eps=0.1))
  print(root, "single first", round(time.perf_counter() - t0, 2), flush=True)
  tb, sb = jnp.broadcast_to(t1, (batch,) + t1.shape), jnp.broadcast_to(s1, (batch,) + s1.shape)
  t0 = time.perf_counter()
  jax.block_until_ready(decode_batch(tb, sb, k=5, eps=0.1))
  first = time.perf_counter() - t0
  t0 = time.perf_counter()
  jax.block_until_ready(decode_batch(tb, sb, k=5, eps=0.1))
  print(root, batch, "batch first", round(first, 2), "second",
        round((time.perf_counter() - t0) * 1e3, 2), "ms", flush=True)


if __name__ == "__main__":
  main()
