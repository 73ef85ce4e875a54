"""Would entry-major planes make the batched decoder step faster?  One step's gather + propagation, two layouts.

The decoder keeps each branch's planes pixel-major, ``[H, W, E]`` (``beam.py``'s
layout note), so reading a kept branch's parent planes is a gather along the
minor 40-entry axis: on an H100 at 1024 robots XLA compiles it to transposes
(``take``), an index array (``along``) or a GEMM per plane (``onehot``, the
default since session 10), and the propagation reads the result back.
Entry-major planes, ``[E, H, W]``, make a branch's plane one contiguous block,
so the gather is a copy of whole blocks that can fuse into the propagation;
the price is reading the transitions across pixels, so they are transposed
to ``[S, S, H, W]`` at each step first (``entry_t``) or read as they are
(``entry``).

Each arm is one jitted call over ``--robots`` robots (vmap): the three parent
planes read for each kept entry, ``beam.propagate``'s arithmetic, the three
new planes out.  The entry-major arms' outputs are checked against the
pixel-major ones (moved back).  Nothing else of the step is in it (fork rows,
selection, centroid sums): it answers whether the layout change is worth
making in ``beam.py``.

Session 11 added the Pallas step (``plane_gather="pallas"``,
``sats_jax/decode/fused.py``): ``pallas_t<tile>_w<warps>`` is that kernel with
those pixels per program and warps (it also sums each child's centroid
moments), ``pixel_onehot_centroid`` the XLA arm that does the same work
(``onehot`` + ``segment_centroid``).

  python benchmarks/plane_layout_probe.py                  # GPU: 1024 robots, 64x64
  python benchmarks/plane_layout_probe.py --quick          # CPU smoke run
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common  # noqa: E402
from sats_jax.decode import beam, fused  # noqa: E402
from sats_jax.decode.suggestions import ACSS_BG, ACSS_RA, FG_OFFSET, FG_THRESHOLD, NUM_ACTIONS  # noqa: E402

BEAM_PER_STATE = 5
PALLAS_CONFIGS = ((32, 4), (16, 2), (16, 4), (64, 4), (64, 8))   # (pixels per program, warps): fused.TILE first


def propagate_entry_major(p_bg, p_ra, p_fg, parent, tt, beam_per_state: int):
  """``beam.propagate`` with planes ``[E, H, W]`` and the transitions as ``tt [S, S, H, W]``."""
  parent_state = jax.nn.one_hot(parent // beam_per_state, NUM_ACTIONS, dtype=jnp.float32).T   # [A, E]
  rep = lambda x: jnp.repeat(x, beam_per_state, axis=-3)   # [..., A, H, W] -> [..., E, H, W]  # noqa: E731
  from_parent = lambda x: (x * parent_state[:, :, None, None]).sum(0)   # [A, E, H, W] -> [E, H, W]  # noqa: E731

  def column(to):
    if to == "child":
      return (p_bg * rep(tt[ACSS_BG, FG_OFFSET:]) + p_ra * rep(tt[ACSS_RA, FG_OFFSET:])
              + p_fg * from_parent(rep(tt[FG_OFFSET:, FG_OFFSET:])))
    return p_bg * tt[ACSS_BG, to] + p_ra * tt[ACSS_RA, to] + p_fg * from_parent(tt[FG_OFFSET:, to][:, None])

  return beam.condition_on_action(column(ACSS_BG), column(ACSS_RA), column("child"))


def arms():
  """name -> one robot's step (planes, parent, transitions_j) -> planes, each layout's own."""
  def pixel(gather):
    return lambda planes, parent, t: beam.propagate(*(gather(x, parent) for x in planes), parent, t, BEAM_PER_STATE)

  def entry(transpose):
    def step(planes, parent, t):
      tt = jnp.transpose(t, (2, 3, 0, 1)) if transpose else jnp.moveaxis(t, (0, 1), (2, 3))
      return propagate_entry_major(*(jnp.take(x, parent, axis=0) for x in planes), parent, tt, BEAM_PER_STATE)
    return step

  def with_centroid(planes, parent, t):
    out = pixel(beam.onehot_beams)(planes, parent, t)
    centroid = beam.segment_centroid(out[2], jnp.zeros((parent.shape[0], 2)), jnp.float32(FG_THRESHOLD))
    return (*out, centroid)

  def pallas(tile, warps):
    def step(planes, parent, t):
      bg, ra, fg, mass, moments, _ = fused.step_planes(*planes, parent, t[None], jnp.int32(0),
                                                       jnp.float32(FG_THRESHOLD), BEAM_PER_STATE, tile=tile,
                                                       num_warps=warps)
      return bg, ra, fg, beam.mean_over_mass(moments, mass, jnp.zeros((parent.shape[0], 2)))
    return step

  return {"pixel_take": pixel(lambda x, i: beam.gather_beams(x, i, axis=-1)), "pixel_onehot": pixel(beam.onehot_beams),
          "entry_t": entry(True), "entry": entry(False), "pixel_onehot_centroid": with_centroid,
          **{f"pallas_t{tile}_w{warps}": pallas(tile, warps) for tile, warps in PALLAS_CONFIGS}}


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--robots", type=int, default=1024)
  parser.add_argument("--size", type=int, default=64)
  parser.add_argument("--repeats", type=int, default=5)
  parser.add_argument("--quick", action="store_true", help="8 robots at 16x16 (CPU)")
  parser.add_argument("--out", default=None)
  args = parser.parse_args(argv)
  robots, size = (8, 16) if args.quick else (args.robots, args.size)
  if robots < 1 or size < 1:
    parser.error(f"--robots and --size must be positive, got {robots} and {size}")
  entries = NUM_ACTIONS * BEAM_PER_STATE
  rng = np.random.default_rng(0)
  pool = 8
  raw = rng.random((pool, size, size, 3, entries), np.float32)
  planes_np = raw / raw.sum(3, keepdims=True)                                   # bg + ra + fg = 1
  t_np = rng.random((pool, size, size, 10, 10), np.float32)
  t_np /= t_np.sum(-1, keepdims=True)
  parent_np = rng.integers(0, entries, (pool, entries)).astype(np.int32)
  tile = lambda x: common.tile_batch(jnp.asarray(x), robots)   # noqa: E731
  pixel_planes = tuple(tile(planes_np[:, :, :, i]) for i in range(3))          # [B, H, W, E] each
  entry_planes = tuple(jnp.moveaxis(x, -1, 1) for x in pixel_planes)            # [B, E, H, W]
  parent, t = tile(parent_np), tile(t_np)
  jax.block_until_ready((pixel_planes, entry_planes, parent, t))

  results = {**common.header(), "robots": robots, "size": size, "entries": entries, "repeats": args.repeats,
             "arms": {}, "note": __doc__.split("\n\n")[1].replace("\n", " ")}
  reference = centroid_reference = None
  for name, one in arms().items():
    fn = jax.jit(jax.vmap(one))
    pixel_major = name.startswith(("pixel", "pallas"))
    planes = pixel_planes if pixel_major else entry_planes
    try:
      first, median, out = common.timed(fn, planes, parent, t, repeats=args.repeats)
    except Exception as e:  # pylint: disable=broad-except   # a kernel this device's Pallas cannot build
      if not name.startswith("pallas"):
        raise
      results["arms"][name] = {"error": str(e)[:400]}
      print(f"{name}: failed: {str(e)[:200]}", flush=True)
      continue
    row = {"ms": median * 1e3, "compile_s": first - median, "robots_per_s_per_step": robots / median}
    got = out if pixel_major else tuple(jnp.moveaxis(x, 1, -1) for x in out)
    if reference is None:
      reference = got
    row["max_abs_diff_vs_pixel_take"] = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(got[:3], reference))
    if len(got) > 3:   # the centroid arms: against the first of them
      centroid_reference = got[3] if centroid_reference is None else centroid_reference
      row["max_abs_centroid_diff_vs_pixel_onehot_centroid"] = float(jnp.max(jnp.abs(got[3] - centroid_reference)))
    results["arms"][name] = row
    print(f"{name}: {row['ms']:.2f} ms per step for {robots} robots (max |diff| vs pixel_take "
          f"{row['max_abs_diff_vs_pixel_take']:.1e})", flush=True)
    del out, got
  out_path = args.out or f"benchmarks/results/plane_layout_probe_{common.device_slug()}{'_quick' if args.quick else ''}.json"
  common.write_results(out_path, results)
  return 0


if __name__ == "__main__":
  sys.exit(main())
