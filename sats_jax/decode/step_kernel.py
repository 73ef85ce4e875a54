"""A whole decoder step as one Pallas kernel (``plane_gather="kernel"``): the fork, the selection and the planes.

``beam._step`` runs each of the ``L - 1`` steps as a chain of XLA ops: read the
fork rows at the branches' centroids, rank the ``E * A`` candidates, keep the
best per state, gather the kept entries' small fields, propagate their planes,
sum their segments' moments and divide.  For one robot that is a dozen
launches of tiny kernels per step, which is what a GPU's decode of one robot
costs (about 100 us a step on an H100).  Here a step is one launch:

* every program of the step first finishes the step before (its segments'
  sums from the programs' partial sums, its centroids), reads the fork rows,
  ranks and selects the kept children (``select_per_state`` or
  ``select_per_group`` by counting, as ``beam`` does) and gathers their
  fields: the same few hundred numbers in every program, so no program waits
  for another;
* then it propagates its share of the pixels' planes (``beam.propagate`` and
  ``condition_on_action``), writes them, and writes its partial sums of the
  children's segments (mass, row and column moments and, with the segment
  rule, the next step's segment rows) for the next step to finish.

The FG planes are written straight into the phase's trace (aliased, no copy
per step).  One robot's step runs ``PROGRAMS`` programs over its pixels;
``decode_batch`` vmaps it (a grid axis per robot).

On a GPU it is lowered by Pallas' Triton backend; elsewhere it runs in
Pallas' interpreter (the tests' path: the same program, slowly).  The numbers
are ``beam``'s XLA path's up to the order of float additions (partial sums
per program, then over programs), FMAs and Triton's float32 division (within
2 ulp): the tests compare it with the reference at the reference's tolerances
and with ``"take"`` at a few ulps.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from sats_jax.decode.suggestions import ACSS_BG, ACSS_RA, FG_OFFSET, NUM_ACTIONS

TILE = 16        # pixels per inner iteration: [TILE, lanes] float32 tensors stay in registers
NUM_WARPS = 2
PROGRAMS = 64    # programs per robot and step (each redoes the selection, then takes 1/PROGRAMS of the pixels)


def lanes(n: int) -> int:
  """The power of 2 >= n (Triton's tensors have power-of-2 sizes: the entries are padded to it)."""
  return 1 << max(n - 1, 0).bit_length()


def _total_order(x):
  """float32 -> int32 with the order of ``lax.sort`` (-0.0 before 0.0), as ``beam._total_order``."""
  bits = jax.lax.bitcast_convert_type(x, jnp.int32)
  return jnp.where(bits < 0, bits ^ jnp.int32(0x7FFFFFFF), bits)


def _kernel(js_ref, scal_ref, probs_ref, valid_ref, lex_ref, lineage_ref, cent_ref, sums_ref, *refs,
            finalized: bool, segment: bool, groups: bool, stop_at, per_state: int, num_entries: int,
            height: int, width: int, tile: int, tiles_per_program: int):
  seg_in, refs = (refs[0], refs[1:]) if segment else (None, refs)
  bg_ref, ra_ref, trace_ref, t_ref, obg_ref, ora_ref, otrace_ref, osums_ref, *refs = refs
  oseg_ref, refs = (refs[0], refs[1:]) if segment else (None, refs)
  oprobs_ref, ovalid_ref, olex_ref, olineage_ref, oprev_ref, ocent_ref = refs
  del trace_ref   # aliased to otrace_ref: read and written through it
  num_pixels = height * width
  width_lanes = probs_ref.shape[0]
  lane = jnp.arange(width_lanes, dtype=jnp.int32)
  real = lane < num_entries
  # Padded lanes compute lane E - 1's numbers (their stores of planes go to entry E - 1, with the same values).
  entry = jnp.minimum(lane, num_entries - 1)
  state = entry // per_state
  j, slot = js_ref[0], js_ref[1]
  threshold, eps = scal_ref[0], scal_ref[1]

  acts = jnp.arange(NUM_ACTIONS, dtype=jnp.int32)[:, None]                 # [A, 1]
  sum_rows = jnp.arange(sums_ref.shape[1], dtype=jnp.int32)[:, None]       # mass, row moment, col moment, 0

  # 1. The beam before this step, finished, at entries ``at``: its segments' mass, centroids and (segment rule)
  #    the sums of their mean fork rows [A, n].
  def finished(at, with_seg: bool):
    if finalized:   # given whole (the root's, or a regrouped beam's)
      seg = seg_in[0, acts, at[None, :]] if with_seg else None
      return sums_ref[0, 0, at], cent_ref[0, at], cent_ref[1, at], seg

    def add(p, acc):   # the programs' partial sums of the step before, in program order
      out = (acc[0] + sums_ref[p, sum_rows, at[None, :]],)
      return out + ((acc[1] + seg_in[p, acts, at[None, :]],) if with_seg else ())
    zero = (jnp.zeros((sums_ref.shape[1],) + at.shape, jnp.float32),)
    zero += (jnp.zeros((NUM_ACTIONS,) + at.shape, jnp.float32),) if with_seg else ()
    acc = jax.lax.fori_loop(0, sums_ref.shape[0], add, zero)
    mass, row_m, col_m = (jnp.sum(jnp.where(sum_rows == i, acc[0], 0.0), axis=0) for i in range(3))
    found = mass > 0
    denom = jnp.where(found, mass, 1.0)
    return (mass, jnp.where(found, row_m / denom, cent_ref[0, at]), jnp.where(found, col_m / denom, cent_ref[1, at]),
            acc[1] if with_seg else None)

  mass, cent_r, cent_c, seg = finished(lane, segment)
  ocent_ref[0, lane] = cent_r
  ocent_ref[1, lane] = cent_c

  # 2. The fork rows at the centroids (or the segments' mean rows), the fork distributions, the candidates:
  #    [A, lanes], child state by entry.
  r = jnp.clip(jnp.floor(cent_r + 0.5).astype(jnp.int32), 0, height - 1)
  c = jnp.clip(jnp.floor(cent_c + 0.5).astype(jnp.int32), 0, width - 1)
  row = t_ref[j, (r * width + c)[None, :], FG_OFFSET + state[None, :], FG_OFFSET + acts]
  if segment:
    found = mass > 0
    row = jnp.where(found[None, :], seg / jnp.where(found, mass, 1.0)[None, :], row)
  total = jnp.sum(row, axis=0)
  has = total > 0
  fork = jnp.where(has[None, :], row / jnp.where(has, total, 1.0)[None, :], 0.0)
  if stop_at is not None:   # a branch that took stop_at stays there with probability 1
    fork = jnp.where((state == stop_at)[None, :], (acts == stop_at).astype(jnp.float32), fork)
  probs = probs_ref[lane]
  valid = (valid_ref[lane] != 0) & real
  key = jnp.where(valid[None, :] & (fork > eps), -(probs[None, :] * fork), 1.0)
  lex = jnp.where(real, lex_ref[lane], num_entries + lane)
  big = jnp.int32(2 ** 31 - 1)

  # 3. The kept children: entry l extends parent[l] by action l // per_state (beam.select_per_state/_group),
  #    the i-th best of its child state (or the best of its prefix group i), found for all states at once.
  tops = []
  if groups:
    for g in range(per_state):
      member = (((lane % per_state) == g) & real)[None, :]
      best = jnp.min(jnp.where(member, key, 2.0), axis=1)                   # [A]
      tie = member & (key == best[:, None])
      first = jnp.min(jnp.where(tie, lex[None, :], big), axis=1)
      tops.append((jnp.min(jnp.where(tie & (lex[None, :] == first[:, None]), lane[None, :], big), axis=1), best))
  else:
    order = _total_order(key)
    for _ in range(per_state):   # by (key, lex rank): the best left, then taken out
      least = jnp.min(order, axis=1)                                       # [A]
      tie = order == least[:, None]
      first = jnp.min(jnp.where(tie, lex[None, :], big), axis=1)
      taken = tie & (lex[None, :] == first[:, None])
      bits = jnp.where(least < 0, least ^ jnp.int32(0x7FFFFFFF), least)   # _total_order undone
      tops.append((jnp.min(jnp.where(taken, lane[None, :], big), axis=1),
                   jax.lax.bitcast_convert_type(bits, jnp.float32)))
      order = jnp.where(taken, big, order)
  child, rank = entry // per_state, entry % per_state
  of_child = child[:, None] == jnp.arange(NUM_ACTIONS, dtype=jnp.int32)[None, :]   # [lanes, A]
  parent = jnp.zeros((width_lanes,), jnp.int32)
  chosen = jnp.zeros((width_lanes,), jnp.float32)
  for i, (top, best) in enumerate(tops):
    parent = jnp.where(rank == i, jnp.sum(jnp.where(of_child, top[None, :], 0), axis=1), parent)
    chosen = jnp.where(rank == i, jnp.sum(jnp.where(of_child, best[None, :], 0.0), axis=1), chosen)
  kept = chosen <= 0
  oprobs_ref[lane] = jnp.where(kept, -chosen, 0.0)
  ovalid_ref[lane] = kept.astype(jnp.int32)
  _, prev_r, prev_c, _ = finished(parent, False)   # the children's centroid where their segment is empty
  oprev_ref[0, lane] = prev_r
  oprev_ref[1, lane] = prev_c
  lex_key = jnp.where(kept, lex_ref[parent] * NUM_ACTIONS + child, NUM_ACTIONS * (width_lanes + 1) + lane)
  olex_ref[lane] = jnp.sum(((lex_key[None, :] < lex_key[:, None]) & real[None, :]).astype(jnp.int32), axis=1)
  step_col = jnp.arange(lineage_ref.shape[1], dtype=jnp.int32)[None, :]
  olineage_ref[lane[:, None], step_col] = jnp.where(step_col == j, lane[:, None], lineage_ref[parent[:, None], step_col])

  # 4. This program's pixels: the kept children's planes (beam.propagate) and their segments' partial sums.
  src = parent[None, :]
  parent_fg = (FG_OFFSET + parent // per_state)[None, :]
  child_fg = (FG_OFFSET + child)[None, :]
  dst = entry[None, :]
  j_next = jnp.minimum(j + 1, t_ref.shape[0] - 1)
  program = pl.program_id(0)

  def tile_body(i, acc):
    first_pixel = (program * tiles_per_program + i) * tile
    pixels = first_pixel + jnp.arange(tile, dtype=jnp.int32)
    pix = jnp.minimum(pixels, num_pixels - 1)[:, None]

    def t(row, col):
      return t_ref[j, pix, row, col]
    p_bg, p_ra, p_fg = bg_ref[pix, src], ra_ref[pix, src], otrace_ref[slot - 1, pix, src]
    q_bg = p_bg * t(ACSS_BG, ACSS_BG) + p_ra * t(ACSS_RA, ACSS_BG) + p_fg * t(parent_fg, ACSS_BG)
    q_ra = p_bg * t(ACSS_BG, ACSS_RA) + p_ra * t(ACSS_RA, ACSS_RA) + p_fg * t(parent_fg, ACSS_RA)
    q_fg = p_bg * t(ACSS_BG, child_fg) + p_ra * t(ACSS_RA, child_fg) + p_fg * t(parent_fg, child_fg)
    q = q_bg + q_ra + q_fg                            # beam.condition_on_action
    ok = q > 0
    inv = 1.0 / jnp.where(ok, q, 1.0)
    fg = jnp.where(ok, q_fg * inv, 1.0)
    obg_ref[pix, dst] = jnp.where(ok, q_bg * inv, 0.0)
    ora_ref[pix, dst] = jnp.where(ok, q_ra * inv, 0.0)
    otrace_ref[slot, pix, dst] = fg
    weight = jnp.where((pixels < num_pixels)[:, None] & (fg > threshold), fg, 0.0)
    sums = [weight.sum(0), (weight * (pix // width).astype(jnp.float32)).sum(0),
            (weight * (pix % width).astype(jnp.float32)).sum(0)]
    if segment:
      sums += [(weight * t_ref[j_next, pix, child_fg, FG_OFFSET + a]).sum(0) for a in range(NUM_ACTIONS)]
    return tuple(x + y for x, y in zip(acc, sums))

  rows_out = 3 + (NUM_ACTIONS if segment else 0)
  acc = jax.lax.fori_loop(0, tiles_per_program, tile_body,
                          tuple(jnp.zeros((width_lanes,), jnp.float32) for _ in range(rows_out)))
  for i in range(3):
    osums_ref[program, i, lane] = acc[i]
  osums_ref[program, 3, lane] = jnp.zeros((width_lanes,), jnp.float32)
  for a in range(NUM_ACTIONS if segment else 0):
    oseg_ref[program, a, lane] = acc[3 + a]


def _call(small, planes, js, *, transitions, scalars, finalized, segment, groups, stop_at, per_state, height,
          width, num_entries, interpret, programs, tile, num_warps):
  """One step's pallas_call: ``small`` the beam's padded fields, ``planes`` (bg, ra, trace)."""
  num_pixels = height * width
  tiles = pl.cdiv(num_pixels, tile)
  programs = max(1, min(programs, tiles))
  tiles_per_program = pl.cdiv(tiles, programs)
  width_lanes = small["probs"].shape[0]
  kernel = functools.partial(
      _kernel, finalized=finalized, segment=segment, groups=groups, stop_at=stop_at, per_state=per_state,
      num_entries=num_entries, height=height, width=width, tile=tile, tiles_per_program=tiles_per_program)
  f32, i32 = jnp.float32, jnp.int32
  bg, ra, trace = planes
  ins = [js, scalars, small["probs"], small["valid"], small["lex"], small["lineage"], small["cent"], small["sums"]]
  ins += [small["seg"]] if segment else []
  trace_index = len(ins) + 2
  ins += [bg, ra, trace, transitions]
  outs = [jax.ShapeDtypeStruct(bg.shape, f32), jax.ShapeDtypeStruct(ra.shape, f32),
          jax.ShapeDtypeStruct(trace.shape, f32), jax.ShapeDtypeStruct((programs, 4, width_lanes), f32)]
  outs += [jax.ShapeDtypeStruct((programs, NUM_ACTIONS, width_lanes), f32)] if segment else []
  outs += [jax.ShapeDtypeStruct((width_lanes,), f32), jax.ShapeDtypeStruct((width_lanes,), i32),
           jax.ShapeDtypeStruct((width_lanes,), i32), jax.ShapeDtypeStruct(small["lineage"].shape, i32),
           jax.ShapeDtypeStruct((2, width_lanes), f32), jax.ShapeDtypeStruct((2, width_lanes), f32)]
  params = {}
  if not interpret:
    from jax.experimental.pallas import triton as plt  # pylint: disable=g-import-not-at-top
    params = dict(compiler_params=plt.CompilerParams(num_warps=num_warps, num_stages=1))
  out = pl.pallas_call(kernel, grid=(programs,), out_shape=tuple(outs), input_output_aliases={trace_index: 2},
                       interpret=interpret, name="sats_decoder_whole_step", **params)(*ins)
  obg, ora, otrace, osums, *rest = out
  oseg, rest = (rest[0], rest[1:]) if segment else (None, rest)
  oprobs, ovalid, olex, olineage, oprev, ocent = rest
  new = dict(probs=oprobs, valid=ovalid, lex=olex, lineage=olineage, cent=oprev, sums=osums)
  if segment:
    new["seg"] = oseg
  return new, (obg, ora, otrace), ocent


def phase(planes, fields, transitions, eps, threshold, start: int, stop: int, per_state: int, *, fork_at: str,
          stop_at, groups: bool, interpret: bool, unroll=1, programs: int | None = None, tile: int | None = None,
          num_warps: int | None = None):
  """Steps ``start .. stop - 1`` of the decode, one kernel each, from a finished beam.

  Args:
    planes: ``(bg, ra, fg)``, each [H, W, E], the beam before step ``start``.
    fields: the beam's small fields: ``probs [E]``, ``valid [E]``, ``lex_rank [E]``, ``lineage [E, L]``,
      ``centroid [E, 2]``, ``mass [E]`` and (segment rule) ``seg_sums [E, A]`` of step ``start``'s rows.
    transitions: [L, H, W, S, S].
    eps, threshold: float32 scalars.
    start, stop: the steps (static, ``1 <= start < stop <= L``).
    per_state: entries per FG state (``beam_per_state``, or the groups of ``groups``).
    fork_at, stop_at: ``DecodeConfig``'s.
    groups: the entries are prefix groups (``beam.select_per_group``).
    interpret: Pallas' interpreter (False: Triton, on a GPU).
    unroll: the scan's.
    programs, tile, num_warps: programs per step, pixels per inner iteration, warps per program (defaults
      ``PROGRAMS``, ``TILE``, ``NUM_WARPS``).

  Returns:
    ``(planes, fields, trace)``: the beam after step ``stop - 1`` as ``planes`` and ``fields`` (its centroid,
    mass and, with the segment rule, the segment sums of step ``stop``'s rows finished), and the steps' trace
    ``(images [n, H, W, E], waypoints [n, E, 2], probs [n, E])``, n = stop - start.
  """
  bg, ra, fg = planes
  height, width, num_entries = bg.shape
  length = transitions.shape[0]
  segment = fork_at == "segment"
  width_lanes, steps = lanes(num_entries), stop - start

  def pad(x, fill=0):
    return jnp.pad(x, [(0, width_lanes - num_entries)] + [(0, 0)] * (x.ndim - 1), constant_values=fill)

  small = dict(probs=pad(fields["probs"]), valid=pad(fields["valid"].astype(jnp.int32)),
               lex=pad(fields["lex_rank"].astype(jnp.int32)),
               lineage=jnp.pad(fields["lineage"].astype(jnp.int32),
                               ((0, width_lanes - num_entries), (0, lanes(length) - length))),
               cent=pad(fields["centroid"]).T,
               sums=jnp.zeros((1, 4, width_lanes), jnp.float32).at[0, 0].set(pad(fields["mass"])))
  if segment:
    small["seg"] = pad(fields["seg_sums"]).T[None]
  flat = lambda x: x.reshape(height * width, num_entries)   # noqa: E731
  trace = jnp.zeros((steps + 1, height * width, num_entries), jnp.float32).at[0].set(flat(fg))
  t = transitions.reshape(length, height * width, *transitions.shape[-2:])
  scalars = jnp.stack([jnp.asarray(threshold, jnp.float32), jnp.asarray(eps, jnp.float32)])
  call = functools.partial(
      _call, transitions=t, scalars=scalars, segment=segment, groups=groups, stop_at=stop_at, per_state=per_state,
      height=height, width=width, num_entries=num_entries, interpret=interpret,
      programs=PROGRAMS if programs is None else programs, tile=TILE if tile is None else tile,
      num_warps=NUM_WARPS if num_warps is None else num_warps)
  js = lambda j: jnp.stack([j, j - start + 1]).astype(jnp.int32)   # noqa: E731 (the step, its trace slot)
  small, planes_out, _ = call(small, (flat(bg), flat(ra), trace), js(jnp.int32(start)), finalized=True)
  first_probs = small["probs"]

  def step(carry, j):
    small, planes_out = carry
    small, planes_out, cent = call(small, planes_out, js(j), finalized=False)
    return (small, planes_out), (small["probs"], cent)

  (small, planes_out), (probs, cents) = jax.lax.scan(step, (small, planes_out), jnp.arange(start + 1, stop),
                                                     unroll=unroll)
  mass = small["sums"][:, 0].sum(0)
  found = mass > 0
  moments = small["sums"][:, 1:3].sum(0)
  centroid = jnp.where(found, moments / jnp.where(found, mass, 1.0), small["cent"])         # [2, lanes]
  e = num_entries
  out_fields = dict(probs=small["probs"][:e], valid=small["valid"][:e] != 0, lex_rank=small["lex"][:e],
                    lineage=small["lineage"][:e, :length], centroid=centroid[:, :e].T, mass=mass[:e],
                    seg_sums=small["seg"].sum(0)[:, :e].T if segment else None)
  obg, ora, otrace = planes_out
  shape = (height, width, num_entries)
  images = otrace[1:].reshape(steps, *shape)
  waypoints = jnp.concatenate([cents[:, :, :e], centroid[None, :, :e]], 0).transpose(0, 2, 1)
  trace_probs = jnp.concatenate([first_probs[None, :e], probs[:, :e]], 0)
  return (obg.reshape(shape), ora.reshape(shape), images[-1]), out_fields, (images, waypoints, trace_probs)
