"""Data parallelism: the sharded step on 4 (fake CPU) devices equals the step on one.

Runs in a subprocess, because ``--xla_force_host_platform_device_count`` must be
set before JAX starts.  Same initial state, same batches (the data order does not
depend on the device count), three steps; then the whole loop
(``train_and_evaluate`` resuming from a checkpoint of that state) on the
4-device mesh.  The same for a run on a stream (``sats train --stream``): each device rolls out its
share of every pool (MuJoCo C, then the MJX world), and the batches, the loss and the params are those of
one device.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path


PRELUDE = textwrap.dedent("""
    import json, os, sys, tempfile
    from pathlib import Path
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    os.environ["JAX_PLATFORMS"] = "cpu"
    import jax, numpy as np
    from jax.sharding import PartitionSpec as P
    from sats_jax.data import stream as S
    from sats_jax.model import configs as C, input_pipeline as I, toy, train as T

    assert jax.device_count() == 4, jax.devices()
    cfg = C.get_config("small", image_size=16, c=3, L=4, conv_features=8, mlp_features=32, visual_features=16,
                       lstm_layers=2, lstm_features=32, batch_size=8, log_every=1, eval_every=1000,
                       checkpoint_every=1000, eval_examples=8, learning_rate=3e-3)
""")

SCRIPT = PRELUDE + textwrap.dedent("""
    examples = toy.toy_examples(8, size=16, context=3, future=4, seed=0)
    train_src, _ = I.array_sources(examples, cfg.model)
    runs = {}
    init = jax.device_get(T.init_state(cfg, jax.random.key(0), T.make_mesh(jax.devices()[:1])))
    for n in (1, 4):
      sh = T.make_mesh(jax.devices()[:n])
      step = T.jitted_steps(cfg, sh).train_step
      state = T.replicate(init, sh)  # the same initial state, placed on n devices
      arrays = T.replicate(train_src.arrays, sh)
      fetch, _ = T.make_fetchers(train_src, 8, sh)
      data_key = jax.device_put(jax.random.key(1), sh.replicated)
      batches = []
      for s in range(3):
        batch = fetch(arrays, data_key, *T.epoch_offset(s, 8, train_src.size))
        assert batch["obs_frames"].sharding.spec == P("data") and len(batch["obs_frames"].sharding.device_set) == n
        batches.append(jax.device_get(batch))
        state, metrics = step(state, batch, data_key)
      assert len(state.params["encoder"]["conv0"]["kernel"].sharding.device_set) == n
      runs[n] = (jax.device_get(state.params), jax.device_get(metrics), batches)
      last_state = state
    (p1, m1, b1), (p4, m4, b4) = runs[1], runs[4]
    for x, y in zip(jax.tree.leaves(b1), jax.tree.leaves(b4)):
      np.testing.assert_array_equal(x, y)
    np.testing.assert_allclose(m1["loss"], m4["loss"], rtol=1e-5)
    worst = max(float(np.max(np.abs(x - y))) for x, y in zip(jax.tree.leaves(p1), jax.tree.leaves(p4)))
    assert worst < 1e-5, worst
    for x, y in zip(jax.tree.leaves(p1), jax.tree.leaves(p4)):
      np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)

    # The whole loop on 4 devices, resuming from a checkpoint of the state above (restored sharded).
    from sats_jax.model import checkpoints as ckpt
    work = tempfile.mkdtemp()
    ckpt.save(ckpt.manager(work), 3, last_state, cfg)
    resumed = T.train_and_evaluate(cfg, examples, work, steps=5, progress=False)
    assert resumed.start_step == 3 and int(resumed.state.step) == 5 and resumed.eval_metrics["examples"] > 0
    assert len(resumed.state.params["encoder"]["conv0"]["kernel"].sharding.device_set) == 4
    try:
      T.train_and_evaluate(cfg, examples, tempfile.mkdtemp(), steps=1, batch_size=6, progress=False)
      raise AssertionError("batch 6 on 4 devices must be refused")
    except ValueError as e:
      assert "not a multiple of the 4 devices" in str(e), e
    print("OK", worst)
""")


STREAM_SCRIPT = PRELUDE + textwrap.dedent("""
    cfg = C.get_config(cfg, min_context=1)
    stream = S.StreamConfig(dataset="real", instances=1, refresh_steps=2, backend="cpu", length_multiple=8)
    examples = toy.toy_examples(8, size=16, context=3, future=4, seed=0)
    train_src, _ = I.array_sources(examples, cfg.model)
    init = jax.device_get(T.init_state(cfg, jax.random.key(0), T.make_mesh(jax.devices()[:1])))
    runs = {}
    for n in (1, 4):
      sh = T.make_mesh(jax.devices()[:n])
      step = T.jitted_steps(cfg, sh).train_step
      state = T.replicate(init, sh)
      key = jax.device_put(jax.random.key(1), sh.replicated)
      feed = T._StreamFeed(stream, cfg, sh, train_src, key, 0, Path(tempfile.mkdtemp()))
      rgb = feed.current.arrays[0].rgb         # every device holds the whole pool ...
      assert len(rgb.sharding.device_set) == n and rgb.sharding.is_fully_replicated, rgb.sharding
      assert feed.current.episodes == 6 and feed.record(None)["devices"] == n
      insts = feed.stream.instances(0)          # ... which each rolled out a share of
      frames, _ = feed.stream._rollout(insts + insts[-1:] * (-len(insts) % n), feed.stream.length, sh.batch)
      assert len(frames.sharding.device_set) == n and (n == 1 or not frames.sharding.is_fully_replicated)
      batches = []
      for s in range(3):                      # steps 0, 1 on pool 0; step 2 on pool 1
        batch = feed.batch(s)
        assert len(batch["obs_frames"].sharding.device_set) == n
        batches.append(jax.device_get(batch))
        state, metrics = step(state, batch, key)
      runs[n] = (jax.device_get(state.params), jax.device_get(metrics), batches)
    (p1, m1, b1), (p4, m4, b4) = runs[1], runs[4]
    for x, y in zip(jax.tree.leaves(b1), jax.tree.leaves(b4)):
      np.testing.assert_array_equal(x, y)
    np.testing.assert_allclose(m1["loss"], m4["loss"], rtol=1e-5)
    for x, y in zip(jax.tree.leaves(p1), jax.tree.leaves(p4)):
      np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)

    # The MJX world: the pool's episodes are rolled out split over the 4 devices, each filming its own.
    from sats_jax.data import autopilot as AP
    from sats_jax.world.c_world import CWorld
    sh = T.make_mesh()
    mjx = S.EpisodeStream(S.StreamConfig(dataset="real", instances=1, backend="mjx", length_multiple=8),
                          (16, 16), 3, 1)
    pool = mjx.pool(0, sh.batch)
    assert pool.arrays[0].rgb.sharding.is_fully_replicated and pool.episodes == 6
    insts = mjx.instances(0)
    _, seg = mjx._rollout(insts + insts[-1:] * 2, mjx.length, sh.batch)   # the pool's program, compiled once
    assert len(seg.sharding.device_set) == 4 and not seg.sharding.is_fully_replicated, seg.sharding
    seg, cw = np.asarray(seg), CWorld("real")
    for e, inst in enumerate(insts):
      ref = AP.rollout_cpu(cw, mjx.cam, inst)["seg"]
      assert (seg[e, :len(ref)] == ref).mean() > 0.99, e
    print("OK", float(m1["loss"]), float(m4["loss"]))
""")


def _run(script: str) -> None:
  """Runs ``script`` in a fresh interpreter (4 CPU devices); it must end by printing OK."""
  root = Path(__file__).resolve().parents[1]
  env = {**os.environ, "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
  proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=root,
                        timeout=300)
  assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
  assert proc.stdout.strip().splitlines()[-1].startswith("OK"), proc.stdout[-3000:]


def test_four_devices_equal_one():
  _run(SCRIPT)


def test_four_devices_equal_one_on_a_stream():
  _run(STREAM_SCRIPT)
