"""A decoder step's plane work as one Pallas kernel (``plane_gather="pallas"``).

What ``beam._step`` does to the planes with XLA ops, fused: each kept child
reads its parent's ``P(BG), P(RA), P(FG)`` planes, propagates them through
this step's transitions, conditions them on its action (``beam.propagate``)
and writes them, and the same pass sums each child's thresholded FG mass and
its row and column moments (``beam.segment_centroid``'s sums) per tile of
pixels.  XLA runs this as gathers that write the gathered planes, a
propagation fusion that reads them again, and the centroid's two passes: for
one robot a handful of launches per step.  The kernel reads each parent
plane and the step's transitions once and writes the three planes once, the
FG plane a second time into its step's row of the decoder's trace (in place:
what the backtrack reads the suggestions' images from, ``start_trace``).  It
is the default on a GPU (``beam.default_plane_gather``).

On a GPU it is lowered by Pallas' Triton backend; elsewhere it runs in
Pallas' interpreter (the tests' path: the same program, slowly), so
``decode``'s CPU default is ``"take"``.  Which one is the decoder's
``DecodeConfig.impl`` (``platform``): ``"gpu"`` compiles it.  The numbers are those of the XLA path up to the
order of float additions (the moments are summed per tile, then over tiles),
products fused into FMAs, and Triton's float32 division (``div.full.f32``,
within 2 ulp): the tests compare it with the reference at the reference's
tolerances and with ``"take"`` at a few ulps.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from sats_jax.decode.suggestions import ACSS_BG, ACSS_RA, FG_OFFSET, NUM_ACTIONS

TILE = 16        # pixels per program ([TILE, lanes] float32 tensors in registers): of 16-128 pixels and 1-8 warps,
                 # 16 and 4 decoded 1,024 robots and one robot fastest on an H200
NUM_WARPS = 4


def _lanes(n: int) -> int:
  """The power of 2 >= n (Triton's tensors have power-of-2 sizes: the entries are padded to it)."""
  return 1 << max(n - 1, 0).bit_length()


def _tile_indices(num_entries: int, num_pixels: int, tile: int):
  """This program's ``(lane [lanes], entry [lanes], pixel [tile], pix [tile, 1])``.

  Padded lanes repeat the last entry and the last tile's extra rows the last pixel: they compute the same
  numbers as the element they repeat and store them to the same place, so no store needs a mask.
  """
  lane = jnp.arange(_lanes(num_entries), dtype=jnp.int32)
  pixel = pl.program_id(0) * tile + jnp.arange(tile, dtype=jnp.int32)
  return lane, jnp.minimum(lane, num_entries - 1), pixel, jnp.minimum(pixel, num_pixels - 1)[:, None]


def _compiler_params(interpret: bool, num_warps: int | None = None) -> dict:
  """``pallas_call``'s Triton options on a GPU (none for the interpreter)."""
  if interpret:
    return {}
  from jax.experimental.pallas import triton as plt  # pylint: disable=g-import-not-at-top
  return dict(compiler_params=plt.CompilerParams(num_warps=num_warps or NUM_WARPS, num_stages=1))


def _kernel(j_ref, thr_ref, parent_ref, bg_ref, ra_ref, fg_ref, t_ref, *refs,
            num_pixels: int, width: int, beam_per_state: int, tile: int, segment: bool, trace: bool):
  if trace:   # the trace's input is its output's buffer (aliased): only written
    _, obg_ref, ora_ref, ofg_ref, sums_ref, *rest = refs
  else:
    obg_ref, ora_ref, ofg_ref, sums_ref, *rest = refs
  seg_ref = rest[:1] if segment else ()
  otrace_ref = rest[-1] if trace else None
  lane, entry, pixel, pix = _tile_indices(bg_ref.shape[-1], num_pixels, tile)
  parent = parent_ref[entry]                            # [lanes]
  src = parent[None, :]
  parent_fg = (FG_OFFSET + parent // beam_per_state)[None, :]   # the parent's FG row
  child_fg = (FG_OFFSET + entry // beam_per_state)[None, :]     # the child's FG column (static per entry)
  tile_index = pl.program_id(0)
  j = j_ref[0]

  def t(row, col):   # transitions[j, pixel, row, col]: [tile, 1] or [tile, lanes]
    return t_ref[j, pix, row, col]

  p_bg, p_ra, p_fg = bg_ref[pix, src], ra_ref[pix, src], fg_ref[pix, src]   # [tile, lanes]
  # beam.propagate's three columns (BG, RA, the child's FG state) from rows BG, RA and the parent's FG state.
  q_bg = p_bg * t(ACSS_BG, ACSS_BG) + p_ra * t(ACSS_RA, ACSS_BG) + p_fg * t(parent_fg, ACSS_BG)
  q_ra = p_bg * t(ACSS_BG, ACSS_RA) + p_ra * t(ACSS_RA, ACSS_RA) + p_fg * t(parent_fg, ACSS_RA)
  q_fg = p_bg * t(ACSS_BG, child_fg) + p_ra * t(ACSS_RA, child_fg) + p_fg * t(parent_fg, child_fg)
  total = q_bg + q_ra + q_fg                             # beam.condition_on_action
  ok = total > 0
  inv = 1.0 / jnp.where(ok, total, 1.0)
  bg, ra, fg = jnp.where(ok, q_bg * inv, 0.0), jnp.where(ok, q_ra * inv, 0.0), jnp.where(ok, q_fg * inv, 1.0)
  dst = entry[None, :]
  obg_ref[pix, dst] = bg
  ora_ref[pix, dst] = ra
  ofg_ref[pix, dst] = fg
  if trace:   # the same FG planes into this step's row of the trace
    otrace_ref[j, pix, dst] = fg
  # beam.segment_centroid's sums over this tile: the mask's P(FG) mass and its row and column moments
  # (padded lanes too, to lanes of their own that the caller drops).
  weight = jnp.where((pixel < num_pixels)[:, None] & (fg > thr_ref[0]), fg, 0.0)
  rows = (pix // width).astype(jnp.float32)
  cols = (pix % width).astype(jnp.float32)
  sums_ref[tile_index, 0, lane] = weight.sum(0)
  sums_ref[tile_index, 1, lane] = (weight * rows).sum(0)
  sums_ref[tile_index, 2, lane] = (weight * cols).sum(0)
  if seg_ref:   # beam.segment_sums of these planes with the next step's transitions (the last step's: unused)
    j_next = jnp.minimum(j + 1, t_ref.shape[0] - 1)
    for a in range(NUM_ACTIONS):
      seg_ref[0][tile_index, a, lane] = (weight * t_ref[j_next, pix, child_fg, FG_OFFSET + a]).sum(0)


def step_planes(bg, ra, fg, parent, transitions, j, threshold, beam_per_state: int, *,
                next_segment_sums: bool = False, trace=None, interpret: bool = True, tile: int | None = None,
                num_warps: int | None = None):
  """The kept children's planes and their FG segments' sums, in one kernel.

  Args:
    bg, ra, fg: [H, W, E] the parents' planes (the beam before the step).
    parent: [E] int the entry each kept child extends.
    transitions: [L, H, W, S, S] all the steps' transitions (indexed at ``j`` in the kernel: no copy).
    j: int32 scalar, this step.
    threshold: float32 scalar, the FG segment is ``fg > threshold``.
    beam_per_state: entries per FG state.
    next_segment_sums: also sum ``beam.segment_sums`` of the children's segments with step ``j + 1``'s
      transitions (what the segment rule reads at the next step), in the same pass.
    trace: [L, H * W, E'] float32 with E' >= E, or None: the decoder's trace of FG planes (``beam._decode``,
      ``start_trace``): the kernel also writes the children's FG planes into its row ``j`` (entries ``:E``;
      the rest is left as it was), in place (an aliased output).
    interpret: run Pallas' interpreter (False: compile it with Triton, on a GPU; the decoder passes
      ``impl != "gpu"``).
    tile, num_warps: pixels per program (a power of 2) and warps per program on a GPU (defaults ``TILE``,
      ``NUM_WARPS``).

  Returns:
    ``(bg, ra, fg, mass, moments, seg_sums, trace)``: the children's planes [H, W, E] as ``beam.propagate`` gives them,
    the P(FG) mass [E] of each child's thresholded segment and its (row, col) moments [E, 2]
    (``segment_centroid``'s sums), and with ``next_segment_sums`` the next step's segment sums [E, A] (else
    None; at the last step they read the last transitions and mean nothing), then with ``trace`` the updated
    trace (else None).
  """
  height, width, num_entries = bg.shape
  num_pixels = height * width
  length, num_states = transitions.shape[0], transitions.shape[-1]
  tile = TILE if tile is None else tile
  if tile < 1 or tile & (tile - 1):
    raise ValueError(f"tile must be a power of 2, got {tile}")
  tiles = pl.cdiv(num_pixels, tile)
  kernel = functools.partial(_kernel, num_pixels=num_pixels, width=width, beam_per_state=beam_per_state, tile=tile,
                             segment=next_segment_sums, trace=trace is not None)
  plane = jax.ShapeDtypeStruct((num_pixels, num_entries), jnp.float32)
  lanes = _lanes(num_entries)
  partial = [jax.ShapeDtypeStruct((tiles, 3, lanes), jnp.float32)]
  if next_segment_sums:
    partial.append(jax.ShapeDtypeStruct((tiles, NUM_ACTIONS, lanes), jnp.float32))
  inputs = [jnp.reshape(j, (1,)).astype(jnp.int32), jnp.reshape(threshold, (1,)).astype(jnp.float32),
            parent.astype(jnp.int32), *(x.reshape(num_pixels, num_entries) for x in (bg, ra, fg)),
            transitions.reshape(length, num_pixels, num_states, num_states)]
  aliases = {}
  if trace is not None:
    if trace.ndim != 3 or trace.shape[0] != length or trace.shape[1] != num_pixels or trace.shape[2] < num_entries:
      raise ValueError(f"trace must be [{length}, {num_pixels}, >= {num_entries}], got {trace.shape}")
    aliases = {len(inputs): 3 + len(partial)}   # the trace's input is the last output's buffer
    inputs.append(trace.astype(jnp.float32))
    partial.append(jax.ShapeDtypeStruct(trace.shape, jnp.float32))
  out_bg, out_ra, out_fg, sums, *rest = pl.pallas_call(
      kernel, grid=(tiles,), out_shape=(plane, plane, plane, *partial), input_output_aliases=aliases,
      interpret=interpret, name="sats_decoder_step", **_compiler_params(interpret, num_warps))(*inputs)
  sums = sums[:, :, :num_entries].sum(0)                                    # [3, E]
  seg_sums = rest[0][:, :, :num_entries].sum(0).T if next_segment_sums else None   # [E, A]
  shape = (height, width, num_entries)
  return (out_bg.reshape(shape), out_ra.reshape(shape), out_fg.reshape(shape), sums[0], sums[1:].T, seg_sums,
          rest[-1] if trace is not None else None)


def _start_kernel(fg_ref, trace_ref, *, num_pixels: int, tile: int):
  _, entry, _, pix = _tile_indices(fg_ref.shape[-1], num_pixels, tile)
  trace_ref[0, pix, entry[None, :]] = fg_ref[pix, entry[None, :]]


def start_trace(fg, length: int, entries: int, *, interpret: bool = True) -> jax.Array:
  """The decoder's trace of FG planes for ``step_planes``: [length, H * W, entries] float32 with row 0 the
  root's planes ``fg`` [H, W, E] (entries ``:E``).

  The other rows are left unwritten (a kernel's output is not initialised): every step writes its own row
  before anything reads it, and the entries past a step's E are never read.  Zeroing the trace first was a
  write of all of it (13 GB for 1,024 robots at 64x64, L = 20, 40 entries).
  """
  height, width, num_entries = fg.shape
  if entries < num_entries:
    raise ValueError(f"entries must be >= {num_entries}, got {entries}")
  num_pixels = height * width
  return pl.pallas_call(
      functools.partial(_start_kernel, num_pixels=num_pixels, tile=TILE), grid=(pl.cdiv(num_pixels, TILE),),
      out_shape=jax.ShapeDtypeStruct((length, num_pixels, entries), jnp.float32), interpret=interpret,
      name="sats_decoder_trace", **_compiler_params(interpret))(fg.reshape(num_pixels, num_entries).astype(jnp.float32))
