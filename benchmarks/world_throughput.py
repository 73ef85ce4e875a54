"""Crane world throughput: physics steps/s, actions/s and rendered frames/s against batch size.

MJX (on whatever device JAX has) for the gm, wb and pb scenes, and the MuJoCo C
backend on the CPU (one world) beside it.  Writes
``benchmarks/results/world_throughput_<device>.json``.

  python benchmarks/world_throughput.py                 # full sweep (GPU)
  python benchmarks/world_throughput.py --quick         # CPU smoke run, B <= 64
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

# Runnable as `python benchmarks/<name>.py` from anywhere: the repo root on the path.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common  # noqa: E402
from sats_jax import actions as A  # noqa: E402
from sats_jax.world import camera as K  # noqa: E402
from sats_jax.world import scene as S  # noqa: E402
from sats_jax.world.c_world import CWorld  # noqa: E402
from sats_jax.world.mjx_world import MjxWorld  # noqa: E402

# R and L alternate so the carriage never clamps; G/D exercise the magnet and the contacts.
SCRIPT = "GRLRLBFBFD"


def mjx_physics(scene: S.SceneConfig, batch: int, repeats: int) -> dict:
  world = MjxWorld(scene)
  actions = jnp.asarray(A.parse_actions(SCRIPT), jnp.int32)
  taus = jnp.linspace(0.9, 1.1, actions.shape[0])

  def rollout(states):
    def body(st, x):
      st, _ = jax.vmap(world.step, in_axes=(0, None, None))(st, x[0].astype(jnp.int32), x[1])
      return st, None
    st, _ = jax.lax.scan(body, states, jnp.stack([actions.astype(jnp.float32), taus], -1))
    return st

  states = jax.jit(jax.vmap(world.reset))(jax.random.split(jax.random.key(0), batch))
  fn = jax.jit(rollout)
  t0 = time.perf_counter()
  states = jax.block_until_ready(fn(states))          # compile + 1st call
  compile_s = time.perf_counter() - t0
  _, run_s, out = common.timed(fn, states, repeats=repeats, warmup=1)
  n_actions = batch * actions.shape[0]
  assert np.isfinite(np.asarray(out.data.qpos)).all()
  return {"scene": scene.name, "welds_per_object": scene.grip_yaws, "solver": common.solver_spec(scene),
          "batch": batch,
          "compile_s": round(compile_s, 2), "run_s": run_s,
          "physics_steps_per_s": n_actions * scene.substeps / run_s, "actions_per_s": n_actions / run_s}


def mjx_render(scene: S.SceneConfig, batch: int, repeats: int, size: int = 64) -> dict:
  world = MjxWorld(scene)
  tables = K.geom_tables(world.sm)
  textures = jnp.asarray(K.make_backgrounds())
  cam = K.CameraConfig(height=size, width=size)
  st = world.reset(jax.random.key(0))
  xpos, xmat = world.geom_poses(st)
  # One state per world, seen from different yaws against different backgrounds.
  xpos_b = jnp.broadcast_to(xpos, (batch,) + xpos.shape)
  yaw = jnp.linspace(-5.0, 25.0, batch)
  bg = jnp.arange(batch) % textures.shape[0]

  def frames(xpos_b, yaw, bg):
    out = jax.vmap(lambda x, y, b: K.render(tables, x, xmat, cam, y, textures[b]))(xpos_b, yaw, bg)
    return out["rgb"], out["seg"], out["obj"]

  first, run_s, out = common.timed(jax.jit(frames), xpos_b, yaw, bg, repeats=repeats)
  assert int(jnp.sum(out[1] == A.FG)) > 0
  return {"scene": scene.name, "batch": batch, "image_size": size, "compile_s": round(first, 2),
          "run_s": run_s, "frames_per_s": batch / run_s}


def _render_impl(name: str):
  """A context manager that installs ray-caster formulation ``name`` (``aos``: the library's own)."""
  if name == "aos":
    return contextlib.nullcontext
  # A candidate formulation lives in benchmarks/ as a module with an ``installed`` context manager and is
  # added here; the last one (soa, component-wise) gave other images on the GPU and was slower on the CPU.
  raise SystemExit(f"--render-impl: unknown formulation {name!r}; choose from aos")


def _sample_images(scene: S.SceneConfig) -> list[np.ndarray]:
  """Frames of the reset state at three yaws with the installed ray caster (to compare formulations)."""
  world = MjxWorld(scene)
  tables = K.geom_tables(world.sm)
  texture = jnp.asarray(K.make_backgrounds()[0])
  cam = K.CameraConfig(height=64, width=64)
  xpos, xmat = world.geom_poses(world.reset(jax.random.key(0)))
  out = []
  for yaw in (-5.0, 10.0, 25.0):
    frame = K.render(tables, xpos, xmat, cam, yaw, texture)
    out += [np.asarray(frame[k], np.int32) for k in ("rgb", "seg", "obj")]
  return out


def c_backend(scene: S.SceneConfig, n_actions: int = 40) -> dict:
  world = CWorld(scene)
  script = A.parse_actions(SCRIPT) * (n_actions // len(SCRIPT))
  st = world.reset()
  t0 = time.perf_counter()
  for a in script:
    st, _ = world.step(st, a, 1.0)
  run_s = time.perf_counter() - t0
  tables = K.geom_tables(world.sm)
  texture = K.make_backgrounds()[0]
  render = jax.jit(lambda x, m: K.render(tables, x, m, K.CameraConfig(), 0.0, texture))
  with jax.default_device(jax.devices("cpu")[0]):
    _, frame_s, _ = common.timed(render, *world.geom_poses(st), repeats=20)
  return {"scene": scene.name, "backend": "mujoco_c_cpu", "physics_steps_per_s": len(script) * scene.substeps / run_s,
          "actions_per_s": len(script) / run_s, "frames_per_s_jax_cpu": 1.0 / frame_s}


def main():
  parser = argparse.ArgumentParser()
  parser.add_argument("--quick", action="store_true", help="small batches for a CPU smoke run")
  parser.add_argument("--repeats", type=int, default=5)
  parser.add_argument("--out", default=None)
  parser.add_argument("--parts", default="physics,render,cpu", help="comma-separated subset of physics,render,cpu")
  parser.add_argument("--scenes", default=None, help="comma-separated subset of the sweep's scenes (e.g. gm)")
  parser.add_argument("--batches", default=None, help="comma-separated batch sizes replacing the sweep's")
  parser.add_argument("--solvers", default="",
                      help="comma-separated solver settings to time the physics under, each "
                           "i<iterations>l<ls_iterations><p|e> (e: elliptic cones), e.g. i4l4p,i3l2p; "
                           "default: each scene's own (see benchmarks/solver_accuracy.py for what they cost)")
  parser.add_argument("--render-impl", default="aos",
                      help="comma-separated ray-caster formulations to time: aos (the library's); each is "
                           "checked to give the library's images first")
  args = parser.parse_args()
  parts = set(args.parts.split(","))
  on_gpu = jax.devices()[0].platform == "gpu"
  if args.quick:
    phys = {"gm": [16, 64]}
    rend = {"gm": [64, 256]}
  elif on_gpu:
    phys = {"gm": [8192, 32768, 65536], "gm_4weld": [32768], "wb": [8192], "pb": [8192]}
    rend = {"gm": [8192, 32768, 65536], "wb": [8192]}
  else:
    phys = {"gm": [64, 256], "wb": [64]}
    rend = {"gm": [64, 256], "wb": [64]}

  if args.scenes:
    keep = set(args.scenes.split(","))
    phys = {k: v for k, v in phys.items() if k in keep}
    rend = {k: v for k, v in rend.items() if k in keep}
  if args.batches:
    sizes = [int(b) for b in args.batches.split(",")]
    phys = {k: sizes for k in phys}
    rend = {k: sizes for k in rend}

  def scene_of(name):
    if name == "gm_4weld":   # ablation: four welds per object (only needed for non-square footprints)
      return dataclasses.replace(S.make_scene("gm"), name="gm_4weld", welds_per_object=4)
    return S.make_scene(name)

  out = args.out or f"benchmarks/results/world_throughput_{common.device_slug()}{'_quick' if args.quick else ''}.json"
  results = {**common.header(), "physics": [], "render": [], "cpu_backend": [],
             "targets_h100": {"physics_steps_per_s": 5_000_000, "frames_per_s": 1_000_000}}
  solvers = [s for s in args.solvers.split(",") if s] or [None]
  try:
    for s in solvers:
      common.solver_variant(S.make_scene("gm"), s)
  except ValueError as e:
    parser.error(str(e))
  for name, batches in (phys.items() if "physics" in parts else []):
    for b in batches:
      for s in solvers:
        r = mjx_physics(common.solver_variant(scene_of(name), s), b, args.repeats)
        print(f"physics {name:9s} {r['solver']} B={b:6d}: {r['physics_steps_per_s']:,.0f} steps/s, "
              f"{r['actions_per_s']:,.0f} actions/s (compile {r['compile_s']} s)", flush=True)
        results["physics"].append(r)
        common.write_results(out, results)   # partial results survive a time-out
  impls = args.render_impl.split(",")
  for impl in (impls if "render" in parts else []):
    context = _render_impl(impl)
    for name, batches in rend.items():
      want = _sample_images(scene_of(name))
      with context():
        got = _sample_images(scene_of(name))
        worst = max(int(np.abs(g - w).max()) for g, w in zip(got, want))
        if worst > 1:
          raise SystemExit(f"render formulation {impl} differs from the library's on {name} by {worst}")
        for b in batches:
          r = {**mjx_render(scene_of(name), b, args.repeats), "impl": impl}
          print(f"render  {name:9s} B={b:6d} {impl}: {r['frames_per_s']:,.0f} frames/s", flush=True)
          results["render"].append(r)
          common.write_results(out, results)
  for name in (["gm"] if args.quick else ["gm", "wb", "pb"]) if "cpu" in parts else []:
    r = c_backend(scene_of(name))
    print(f"mujoco C {name}: {r['physics_steps_per_s']:,.0f} steps/s, {r['frames_per_s_jax_cpu']:,.0f} frames/s", flush=True)
    results["cpu_backend"].append(r)
  best = lambda rows, key, scene: max((r[key] for r in rows if r["scene"] == scene), default=None)
  default_solver = common.solver_spec(S.make_scene("gm"))
  results["best"] = {
      "gm_physics_steps_per_s": best([r for r in results["physics"] if r["solver"] == default_solver],
                                     "physics_steps_per_s", "gm"),
      "gm_physics_solver": default_solver,
      "gm_frames_per_s": best(results["render"], "frames_per_s", "gm")}
  common.write_results(out, results)


if __name__ == "__main__":
  main()
