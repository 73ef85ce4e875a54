"""What cheaper solver settings cost in physics: gm autopilot episodes under each setting vs references.

The world benchmark (``world_throughput.py --solvers``) times MJX under other
solver settings; this script says what those settings change.  It runs the
gm dataset's scripts (``autopilot.plan_instances``: every sequence type,
``--instances`` each) on the MuJoCo C backend (float64, the CPU; the MJX parity
test ties MJX to it for any setting) under

- ``converged``: the same cone with 100 Newton iterations and 50 line-search
  iterations (the solve the cheap settings approximate),
- the scene's default setting (what the datasets and bundled models were made with),
- each ``--solvers`` variant,

and reports, per variant, the object positions after every action against both
references: the largest and the 99th-percentile deviation in millimetres, the
share of episodes whose largest deviation stays under ``--tolerance-mm``, and
whether every grip and drop happened on the same step.  Also the per-episode
largest deviation in pixels of a 64x64 frame (the table is ~1.2 m across the
image, so 1 px ~ 19 mm), so the effect can be read against what the camera
sees.

With ``--mjx SPEC,...`` the same episodes also run batched on the MJX backend
(float32, on whatever device JAX has) under each listed setting, against the C
backend's default runs: the deviation a dataset made on the GPU with that
setting would have from one made with the default on the CPU.

  python benchmarks/solver_accuracy.py --solvers i4l2p,i3l3p,i3l2p,i2l2p,i4l4e,i3l2e   # ~3 min CPU
  python benchmarks/solver_accuracy.py --mjx i4l4p,i1l4p                               # + MJX, ~3 min more
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common  # noqa: E402
from sats_jax.data import autopilot  # noqa: E402
from sats_jax.world import scene as S  # noqa: E402
from sats_jax.world.c_world import CWorld  # noqa: E402

MM_PER_PX_64 = 1200.0 / 64   # the table's ~1.2 m across a 64-px frame at yaw 0 (an approximation, for reading)


def run_episode(world: CWorld, inst) -> tuple[np.ndarray, np.ndarray]:
  """Object positions after each action [T+1, n_obj, 3] and the held object after each action [T+1]."""
  st = world.reset(None, inst.positions)
  pos, held = [world.object_poses(st)[:, :3]], [int(st.held)]
  for a, t in zip(inst.actions, inst.tau):
    st, _ = world.step(st, int(a), float(t))
    pos.append(world.object_poses(st)[:, :3])
    held.append(int(st.held))
  return np.stack(pos), np.asarray(held)


def mjx_runs(scene, insts) -> list:
  """The episodes batched on MJX under ``scene``'s settings, as ``run_episode``'s pairs (cut to each length)."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from sats_jax.world.mjx_world import MjxWorld  # pylint: disable=g-import-not-at-top
  world = MjxWorld(scene)
  length = max(len(i.actions) for i in insts)
  pad = autopilot.pad_batch(insts, length, autopilot.scene_positions(world.sm))

  def one(key, positions, actions, taus):
    st = world.reset(key, positions)
    _, (poses, _, held, _) = world.rollout(st, actions, taus)
    first = world.object_poses(st)[:, :3]
    return jnp.concatenate([first[None], poses[:, :, :3]]), jnp.concatenate([st.held[None], held])

  keys = jax.random.split(jax.random.key(0), len(insts))
  poses, held = jax.jit(jax.vmap(one))(keys, jnp.asarray(pad["positions"]), jnp.asarray(pad["actions"]),
                                       jnp.asarray(pad["tau"]))
  poses, held = np.asarray(poses, np.float64), np.asarray(held)
  return [(poses[b, :len(i.actions) + 1], held[b, :len(i.actions) + 1]) for b, i in enumerate(insts)]


def compare(runs: list, refs: list, tolerance_mm: float) -> dict:
  worst = np.array([1e3 * np.abs(p - q).max() for (p, _), (q, _) in zip(runs, refs)])   # per episode, mm
  every = np.concatenate([1e3 * np.abs(p - q).max(axis=(1, 2)) for (p, _), (q, _) in zip(runs, refs)])
  same_held = all(np.array_equal(h, g) for (_, h), (_, g) in zip(runs, refs))
  return {"max_mm": float(worst.max()), "p99_step_mm": float(np.percentile(every, 99)),
          "median_episode_max_mm": float(np.median(worst)), "max_px_64": float(worst.max() / MM_PER_PX_64),
          "share_episodes_within_tolerance": float((worst <= tolerance_mm).mean()),
          "same_grips_and_drops": bool(same_held)}


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--solvers", default="i4l2p,i3l3p,i3l2p,i2l2p,i4l4e,i3l2e",
                      help="comma-separated i<iterations>l<ls_iterations><p|e> variants to judge")
  parser.add_argument("--instances", type=int, default=2, help="episodes per gm sequence type")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--tolerance-mm", type=float, default=5.0,
                      help="deviation counted as the same physics (the MJX-C parity test allows 5 mm)")
  parser.add_argument("--mjx", default="", help="comma-separated settings to also run on MJX (e.g. i4l4p,i1l4p)")
  parser.add_argument("--out", default=None)
  args = parser.parse_args(argv)
  base = S.make_scene("gm")
  try:
    variants = [common.solver_variant(base, s) for s in args.solvers.split(",") if s]
    on_mjx = [common.solver_variant(base, s) for s in args.mjx.split(",") if s]
  except ValueError as e:
    parser.error(str(e))
  insts = autopilot.plan_instances("gm", args.instances, seed=args.seed)

  def runs_of(scene):
    world = CWorld(scene)
    t0 = time.perf_counter()
    out = [run_episode(world, inst) for inst in insts]
    return out, time.perf_counter() - t0

  converged = {}
  for cone in sorted({v.cone for v in variants} | {base.cone}):
    scene = dataclasses.replace(base, iterations=100, ls_iterations=50, cone=cone)
    converged[cone], _ = runs_of(scene)
  default_runs, default_s = runs_of(base)
  rows = [{"solver": common.solver_spec(base), "default": True, "cpu_s": default_s,
           "vs_converged": compare(default_runs, converged[base.cone], args.tolerance_mm)}]
  for v in variants:
    runs, secs = runs_of(v)
    rows.append({"solver": common.solver_spec(v), "default": False, "cpu_s": secs,
                 "vs_converged": compare(runs, converged[v.cone], args.tolerance_mm),
                 "vs_default": compare(runs, default_runs, args.tolerance_mm)})
  mjx_rows = []
  for v in on_mjx:
    t0 = time.perf_counter()
    runs = mjx_runs(v, insts)
    mjx_rows.append({"solver": common.solver_spec(v), "backend": "mjx (float32)", "seconds": time.perf_counter() - t0,
                     "vs_c_default": compare(runs, default_runs, args.tolerance_mm)})
    vd = mjx_rows[-1]["vs_c_default"]
    print(f"mjx {mjx_rows[-1]['solver']} vs C default: max {vd['max_mm']:6.2f} mm, p99 {vd['p99_step_mm']:5.2f} mm, "
          f"within {args.tolerance_mm} mm {vd['share_episodes_within_tolerance']:.2f}, same grips "
          f"{vd['same_grips_and_drops']}", flush=True)
  for r in rows:
    vc, vd = r["vs_converged"], r.get("vs_default")
    print(f"{r['solver']:6s}{' (default)' if r['default'] else '          '} vs converged: max {vc['max_mm']:6.2f} mm, "
          f"p99 {vc['p99_step_mm']:5.2f} mm, same grips {vc['same_grips_and_drops']}"
          + (f" | vs default: max {vd['max_mm']:6.2f} mm, p99 {vd['p99_step_mm']:5.2f} mm, within "
             f"{args.tolerance_mm} mm {vd['share_episodes_within_tolerance']:.2f}, same grips "
             f"{vd['same_grips_and_drops']}" if vd else ""), flush=True)
  results = {**common.header(), "scene": "gm", "episodes": len(insts), "instances_per_type": args.instances,
             "seed": args.seed, "tolerance_mm": args.tolerance_mm, "backend": "mujoco_c_cpu (float64)",
             "converged": "same cone, iterations=100, ls_iterations=50", "mm_per_px_64": MM_PER_PX_64,
             "variants": rows, "mjx": mjx_rows}
  common.write_results(args.out or "benchmarks/results/solver_accuracy_cpu.json", results)
  return 0


if __name__ == "__main__":
  sys.exit(main())
