"""First-call (compile) time of ``decode`` and ``decode_batch`` for one copy of the package.

  python benchmarks/decoder_compile_probe.py ROOT [BATCH]

ROOT is a folder holding a ``sats_jax`` package (the repo root, or an old commit's tree from
``git archive <commit> sats_jax | tar -x -C out/bisect/<commit>``), so several commits can be
compared side by side on one device (session 6 bisected a slow GPU compile of
``decode_batch`` this way: logs in ``benchmarks/results/logs_gpu_2026-12-13_h100_s6/bisect``).
Prints the seconds of each first call and the second batched call's milliseconds.
"""
sys.path.insert(0, sys.argv[1])
import jax, jax.numpy as jnp
from sats_jax.decode import decode, decode_batch
B = int(sys.argv[2])
L, H, W, S = 20, 64, 64, 10
t1 = jnp.full((L, H, W, S, S), 0.1, jnp.float32); s1 = jnp.full((H, W, S), 0.1, jnp.float32)
t0 = time.perf_counter(); jax.block_until_ready(decode(t1, s1, k=5, eps=0.1)); a = time.perf_counter() - t0
print(sys.argv[1], "single first", round(a, 2), flush=True)
tb = jnp.broadcast_to(t1, (B,) + t1.shape); sb = jnp.broadcast_to(s1, (B,) + s1.shape)
t0 = time.perf_counter(); jax.block_until_ready(decode_batch(tb, sb, k=5, eps=0.1)); a = time.perf_counter() - t0
t0 = time.perf_counter(); jax.block_until_ready(decode_batch(tb, sb, k=5, eps=0.1)); b = time.perf_counter() - t0
print(sys.argv[1], B, "batch first", round(a, 2), "second", round(b * 1e3, 2), "ms", flush=True)
