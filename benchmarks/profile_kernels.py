"""Where the device time of a jitted call goes: a JAX profiler trace, summed per kernel / XLA op.

For the targets still open, what bounds them: the batched decoder (its target:
10,000 robots/s) and the gm physics step (its target: 5M steps/s).  Each target
is compiled and warmed up, then ``--calls`` calls run under
``jax.profiler.trace``; the trace's device planes (``/device:GPU:0``, or the
host's XLA thread pool on a CPU) are read back with ``jax.profiler.ProfileData``
and every event is summed by line and name, per call.  The optimized HLO of
each target is written beside the JSON (``<out>_<target>.hlo.txt``) so the
fusion names in the table can be read against the ops they hold.

  python benchmarks/profile_kernels.py --targets decoder,physics      # GPU
  python benchmarks/profile_kernels.py --quick                        # CPU smoke run
"""

from __future__ import annotations

import argparse
import collections
import glob
import os
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common  # noqa: E402
from sats_jax import fileio  # noqa: E402

# decoder: 1024 robots on the paper's rule, decoder_segment: on the assistant's (assistant.RULES), decoder_one:
# one robot on the assistant's; all in DecodeConfig's default formulation (platform.FASTEST: on a GPU the Pallas
# step, sats_jax/decode/fused.py, unrolled by 2).  e2e_one_fast: StreamInference's program after c pushes (params cast
# once, window "slots", its default unrolls; one program, as on a GPU); e2e_one: streaming.step with its defaults (window "auto").
TARGETS = ("decoder", "decoder_segment", "decoder_one", "e2e_one", "e2e_one_fast", "physics")


def _decoder_target(robots: int, size: int, length: int, assistant: bool):
  from sats_jax.assist.assistant import RULES  # pylint: disable=g-import-not-at-top
  from sats_jax.decode import FG_THRESHOLD, beam, synthetic  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(0)
  pool = [synthetic.moving_blob(rng, length=length, height=size, width=size, fork_rate=0.5) for _ in range(8)]
  t = common.tile_batch(jnp.stack([p[0] for p in pool]), robots)
  s = common.tile_batch(jnp.stack([p[1] for p in pool]), robots)
  config = beam.static_config(RULES if assistant else beam.DecodeConfig(k=5, eps=0.1), t.shape[1:], s.shape[1:])
  eps = RULES.eps if assistant else 0.1
  fn = jax.jit(lambda t, s: beam._decode_many(t, s, jnp.float32(eps), jnp.float32(FG_THRESHOLD),
                                              config=config))  # pylint: disable=protected-access
  fields = ("k", "beam_per_state", "fork_at", "stop_at", "distinct_steps", "unroll", "plane_gather", "impl")
  return fn, (t, s), robots, {"robots": robots, "image": size, "length": length, "eps": eps,
                              "rules": "assistant.RULES" if assistant else "the paper's",
                              **{f: getattr(config, f) for f in fields}}


def _e2e_target(quick: bool, dtype: str, fast: bool = False):
  """One robot's ``streaming.step`` (push + the LSTM slots' step, predict, decode) with its default options.

  ``fast``: as ``StreamInference`` runs it after ``c`` pushes: params cast once to the compute dtype and
  ``window="slots"`` (no cond).
  """
  import dataclasses  # pylint: disable=g-import-not-at-top
  from benchmarks import decoder_speed as D  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import streaming  # pylint: disable=g-import-not-at-top
  from sats_jax.model import network  # pylint: disable=g-import-not-at-top
  from sats_jax.model import configs  # pylint: disable=g-import-not-at-top
  sizes = D.QUICK if quick else D.FULL
  config = dataclasses.replace(configs.get_config(sizes["model"], **sizes["model_overrides"]).model, dtype=dtype)
  params = D.random_params(config)
  frames, actions, segs = D._robot_pool(config, np.random.default_rng(1))  # pylint: disable=protected-access
  state = streaming.init_stream(config)
  for i in range(config.c):   # a full buffer, as the benchmark's timed steps have
    state = streaming.incremental.push(params, state, frames[i % len(frames)], actions[i % len(frames)], config=config)
  window = "slots" if fast else "auto"
  options = dataclasses.replace(streaming.StreamOptions(), window=window)
  static, eps = options.resolved(), options.eps()
  step = jax.jit(lambda p, st, f, a, g: streaming._step(  # pylint: disable=protected-access
      p, st, f, a, g, eps, config=config, options=static))
  if fast:
    params = network.inference_params(params, config)
  args = (params, state, jnp.asarray(frames[0]), jnp.int32(actions[0]), jnp.asarray(segs[0]))
  return step, args, 1, {"robots": 1, "model": sizes["model"], "dtype": dtype, "c": config.c, "L": config.L,
                          "image": list(config.image_size), "rules": "assistant.RULES",
                          "unroll": static.unroll, "decode_unroll": static.decode.unroll,
                          "plane_gather": static.decode.plane_gather, "impl": static.decode.impl,
                          "inference_params": fast, "window": window}


def _physics_target(batch: int, solver: str | None):
  from benchmarks import world_throughput as W  # pylint: disable=g-import-not-at-top
  from sats_jax import actions as A  # pylint: disable=g-import-not-at-top
  from sats_jax.world import scene as S  # pylint: disable=g-import-not-at-top   (MuJoCo: the physics target only)
  from sats_jax.world.mjx_world import MjxWorld  # pylint: disable=g-import-not-at-top
  scene = common.solver_variant(S.make_scene("gm"), solver)
  world = MjxWorld(scene)
  action = jnp.int32(A.parse_actions(W.SCRIPT)[1])   # R: the carriage moves, a block rests, contacts live
  states = jax.jit(jax.vmap(world.reset))(jax.random.split(jax.random.key(0), batch))
  fn = jax.jit(lambda st: jax.vmap(world.step, in_axes=(0, None, None))(st, action, jnp.float32(1.0))[0])
  return fn, (states,), batch * scene.substeps, {"batch": batch, "solver": common.solver_spec(scene),
                                                 "substeps_per_call": scene.substeps}


def profile(fn, args, calls: int, top: int) -> dict:
  """Device events of ``calls`` calls of ``fn(*args)``, summed per line and name, per call."""
  for _ in range(2):
    jax.block_until_ready(fn(*args))
  t0 = time.perf_counter()
  for _ in range(calls):
    jax.block_until_ready(fn(*args))
  wall = (time.perf_counter() - t0) / calls
  trace_dir = tempfile.mkdtemp(prefix="sats_profile_")
  with jax.profiler.trace(trace_dir):
    for _ in range(calls):
      jax.block_until_ready(fn(*args))
  files = glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True)
  if not files:
    raise RuntimeError(f"jax.profiler.trace wrote no .xplane.pb under {trace_dir}")
  data = jax.profiler.ProfileData.from_file(files[0])
  on_device = [p for p in data.planes if p.name.startswith("/device:")]
  planes = on_device or [p for p in data.planes if p.name == "/host:CPU"]
  lines = {}
  for plane in planes:
    for line in plane.lines:
      sums, counts = collections.Counter(), collections.Counter()
      for event in line.events:
        sums[event.name] += event.duration_ns
        counts[event.name] += 1
      if not sums:
        continue
      total = sum(sums.values())
      rows = [{"name": name, "ms_per_call": ns / calls / 1e6, "share": ns / total if total else 0.0,
               "count_per_call": counts[name] / calls} for name, ns in sums.most_common(top)]
      lines[f"{plane.name} | {line.name}"] = {"ms_per_call": total / calls / 1e6,
                                              "distinct": len(sums), "top": rows}
  return {"wall_ms_per_call": wall * 1e3, "calls": calls, "lines": lines}


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--targets", default="decoder,decoder_segment,physics",
                      help=f"comma-separated subset of {','.join(TARGETS)}")
  parser.add_argument("--robots", type=int, default=1024, help="decoder batch")
  parser.add_argument("--batch", type=int, default=65536, help="physics batch (worlds)")
  parser.add_argument("--solver", default=None, help="physics solver spec (see world_throughput --solvers)")
  parser.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"),
                      help="e2e_one's compute dtype (default float32, the shipped models')")
  parser.add_argument("--calls", type=int, default=3)
  parser.add_argument("--top", type=int, default=25)
  parser.add_argument("--quick", action="store_true", help="CPU smoke run: 8 robots at 16x16, 16 worlds")
  parser.add_argument("--out", default=None)
  args = parser.parse_args(argv)
  targets = [t for t in args.targets.split(",") if t]
  bad = [t for t in targets if t not in TARGETS]
  if bad:
    parser.error(f"unknown target(s) {', '.join(bad)}; choose from {', '.join(TARGETS)}")
  if "physics" in targets:
    from sats_jax.world import scene as S  # pylint: disable=g-import-not-at-top
    try:
      common.solver_variant(S.make_scene("gm"), args.solver)
    except ValueError as e:
      parser.error(str(e))
  size, robots, batch = (16, 8, 16) if args.quick else (64, args.robots, args.batch)
  out = args.out or f"benchmarks/results/profile_kernels_{common.device_slug()}{'_quick' if args.quick else ''}.json"
  results = {**common.header(), "targets": {}}
  os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
  for name in targets:
    if name == "physics":
      fn, fargs, units, config = _physics_target(batch, args.solver)
      unit = "physics_steps"
    elif name in ("e2e_one", "e2e_one_fast"):
      fn, fargs, units, config = _e2e_target(args.quick, args.dtype, fast=name == "e2e_one_fast")
      unit = "robots"
    else:
      fn, fargs, units, config = _decoder_target(1 if name == "decoder_one" else robots, size, 20,
                                                 assistant=name != "decoder")
      unit = "robots"
    try:
      compiled = fn.lower(*fargs).compile()
      hlo_path = f"{os.path.splitext(out)[0]}_{name}.hlo.txt"
      fileio.write_bytes(hlo_path, compiled.as_text().encode())
      prof = profile(compiled, fargs, args.calls, args.top)   # the executable compiled above: no second compile
    except jax.errors.JaxRuntimeError as e:   # e.g. out of device memory: recorded, the other targets still run
      print(f"{name}: failed: {str(e)[:300]}", file=sys.stderr, flush=True)
      results["targets"][name] = {"config": config, "error": str(e)[:1000]}
      common.write_results(out, results)
      del fn, fargs
      continue
    prof.update(config=config, unit=unit, units_per_call=units,
                units_per_s_wall=units / (prof["wall_ms_per_call"] / 1e3), hlo=os.path.basename(hlo_path),
                cost=common.cost_analysis(compiled, common.BANDWIDTH_GBS.get(common.device_slug())))
    results["targets"][name] = prof
    ops = [kv for kv in prof["lines"].items() if "XLA Ops" in kv[0]]
    shown = ops[0] if ops else max(prof["lines"].items(), key=lambda kv: kv[1]["ms_per_call"], default=(None, None))
    print(f"{name}: {prof['wall_ms_per_call']:.2f} ms per call wall, {prof['units_per_s_wall']:,.0f} {unit}/s", flush=True)
    for line, row in prof["lines"].items():
      print(f"   line {line}: {row['ms_per_call']:.2f} ms per call, {row['distinct']} distinct")
    if shown[1]:
      print(f"   top of {shown[0]}:")
      for row in shown[1]["top"][:15]:
        print(f"   {row['ms_per_call']:8.3f} ms {row['share']:6.1%} x{row['count_per_call']:<6g} {row['name'][:90]}")
    common.write_results(out, results)
    # Free this target's inputs before the next is built: 1024 robots' transitions are 31 GiB, and
    # a target built while the previous one's were still alive ran out of device memory.
    del fn, fargs, compiled
  return 0


if __name__ == "__main__":
  sys.exit(main())
