"""The jitted fork/beam decoder: per-pixel ACSS transitions -> ``Suggestions``.

The paper's heuristic (section III-D) as a ``lax.scan`` over the ``L`` future
steps with a fixed-size beam that keeps the ``beam_per_state`` best branches
for each FG state (a k-best Viterbi), the rules spelled out in
``sats_jax/decode/__init__.py``.  ``reference.py`` is the same algorithm in
NumPy + OpenCV and is the oracle of the tests.

Layout.  A branch's per-pixel distribution after its last action ``a`` has all
of its FG mass in FG-``a`` (that is what conditioning on ``a`` means), so a
branch is three planes ``P(BG), P(RA), P(FG)`` plus its state ``a``, not ten.
The planes are stored pixel-major, ``[H, W, E]`` with ``E = 8 *
beam_per_state`` entries last: entry ``e`` is in state ``e // beam_per_state``,
so that all the entries of one pixel read the same 400-byte block of
``transitions[j, h, w]`` and a step can stream the transitions once.  Per step
the decoder ranks the ``E * 8`` candidate children from their fork rows alone
(``fork_at="centroid"``: no pixel work; ``"segment"``: one pass over the
FG rows) and propagates only the ``E`` it keeps.
"""

from __future__ import annotations

import dataclasses
import functools

from flax import struct
import jax
import jax.numpy as jnp

from sats_jax import platform
from sats_jax.decode import fused
from sats_jax.decode.suggestions import (  # noqa: F401 (FORK_AT, PLANE_GATHERS, check_unroll: re-exported)
    ACSS_BG, ACSS_RA, FG_OFFSET, FG_THRESHOLD, FORK_AT, INVALID_ACTION, NUM_ACTIONS, PLANE_GATHERS, PREFIX_STEPS,
    DecodeConfig, Suggestions, check_inputs, check_unroll)


@struct.dataclass
class Beam:
  """The live branches between two steps; entry ``e`` is in FG state ``e // beam_per_state``."""
  bg: jax.Array        # [H, W, E] float32 P(BG) per pixel of each branch
  ra: jax.Array        # [H, W, E] float32 P(RA)
  fg: jax.Array        # [H, W, E] float32 P(FG-<state>): the branch's FG likelihood image
  probs: jax.Array     # [E] float32 sequence probability (0 where invalid)
  valid: jax.Array     # [E] bool
  centroid: jax.Array  # [E, 2] float32 (row, col) latest waypoint
  lex_rank: jax.Array  # [E] int32 rank of the action sequence in lexicographic order, valid first
  lineage: jax.Array   # [E, L] int32 entry at step i of each branch's ancestry (steps after the current: 0)
  mass: jax.Array      # [E] float32 P(FG) mass of each branch's thresholded FG segment (segment_centroid's)
  # [E, A] float32 the next step's segment sums (``segment_sums`` of ``fg`` with the next transitions), where the
  # step before summed them (plane_gather="pallas" with fork_at="segment"); None: the next step sums them
  seg_sums: jax.Array | None = None
  # [L, H * W, E'] float32 (E' >= E) every step's FG planes so far, row j step j's: the Pallas step writes its row
  # in place (plane_gather="pallas", fused.start_trace); None: the steps' ``StepTrace.images`` hold them
  trace: jax.Array | None = None


@struct.dataclass
class StepTrace:
  """What a step leaves behind for the backtrack (the scan's per-step output)."""
  images: jax.Array | None   # [H, W, E] float32 FG likelihood image of each entry (None: in ``Beam.trace``)
  waypoints: jax.Array  # [E, 2] float32 centroid of each entry
  probs: jax.Array      # [E] float32 sequence probability of each entry so far (its forks' product)


def gather_beams(x: jax.Array, index: jax.Array, axis: int, *, matmul: bool = False) -> jax.Array:
  """Entries ``index`` of ``x`` along its beam ``axis`` (indices always in range).

  With ``matmul`` (``platform.FASTEST["cpu"].gather_matmul``) a float gather
  along the last axis (the ``[H, W, E]`` planes' entries, the transitions'
  rows read by parent state) is a matmul with the one-hot of ``index``: XLA's
  CPU gather along the minor axis moves one element at a time, which made
  the gathers most of a 64x64 decode's time there
  (``benchmarks/cpu_latency.py``'s ``decode_p50_ms`` measures it).  It is
  exact: each output is one input times 1 plus zeros (the planes and
  transitions are finite), except that the CPU's matmul reads a subnormal
  (below 1.2e-38) as 0.  Otherwise (and for other axes and dtypes),
  ``jnp.take``.
  """
  if matmul and axis in (-1, x.ndim - 1) and x.ndim > 1 and jnp.issubdtype(x.dtype, jnp.floating):
    one_hot = jax.nn.one_hot(index, x.shape[-1], dtype=x.dtype, axis=0)      # [n, len(index)]
    return jnp.dot(x, one_hot, precision=jax.lax.Precision.HIGHEST)
  return jnp.take(x, index, axis=axis, mode="clip")


def sum_rows(*xs: jax.Array) -> tuple[jax.Array, ...]:
  """The first pass of ``sum_pixels``: ``[H, W, ...] -> [H, ...]``, each row's W pixels summed.

  The ``optimization_barrier`` keeps XLA from merging this pass with a
  following sum over rows into one reduction (``sum_pixels`` says why).
  """
  return jax.lax.optimization_barrier(tuple(x.sum(1) for x in xs))


def sum_pixels(*xs: jax.Array):
  """Sums over the two leading (pixel) axes ``[H, W, ...] -> [...]``, in two passes: rows, then the image.

  One reduction of ``[H * W, E]`` to ``E`` (about 40) numbers gives a GPU
  too few outputs to spread over its cores: 28 us per call at 64x64x40 on
  an H100 (``benchmarks/profile_kernels.py``), where a pass over each row's
  ``W`` pixels first has ``H x E`` outputs.  Several arrays of the same
  leading shape are summed in the same passes.
  """
  out = tuple(x.sum(0) for x in sum_rows(*xs))
  return out if len(xs) > 1 else out[0]


def segment_centroid(fg: jax.Array, previous: jax.Array, threshold, with_mass: bool = False):
  """P(FG)-weighted centroid of the thresholded FG mask, all blobs together.

  Args:
    fg: [H, W, E] FG likelihood images.
    previous: [E, 2] centroid to keep where a mask is empty.
    threshold: a pixel is in the mask when ``fg > threshold``.
    with_mass: also return the mask's P(FG) mass (``segment_rows`` at the
      next step needs it: carried, it is not summed again).

  Returns:
    [E, 2] float32 (row, col) centroids; with ``with_mass``, ``(centroids, mass [E])``.
  """
  height, width = fg.shape[:2]
  weight = segment_weight(fg, threshold)
  cols = jnp.arange(width, dtype=jnp.float32)[None, :, None]
  # Per row first (mass and column moment), then the row moment from the row masses.
  row_mass, row_cols = sum_rows(weight, weight * cols)                     # [H, E]
  rows = jnp.arange(height, dtype=jnp.float32)[:, None]
  mass = row_mass.sum(0)
  moments = jnp.stack([(row_mass * rows).sum(0), row_cols.sum(0)], axis=-1)
  centroid = mean_over_mass(moments, mass, previous)
  return (centroid, mass) if with_mass else centroid


def segment_weight(fg: jax.Array, threshold) -> jax.Array:
  """P(FG) on the thresholded FG segment (``fg > threshold``), 0 elsewhere: the weight of its sums."""
  return jnp.where(fg > threshold, fg, 0.0)


def mean_over_mass(sums: jax.Array, mass: jax.Array, fallback: jax.Array) -> jax.Array:
  """Segment means from their P(FG)-weighted sums ([E, n]) and masses ([E]): ``fallback`` where a segment is
  empty (the centroid from its moments, ``segment_rows``' mean row from its sums)."""
  found = mass > 0
  return jnp.where(found[:, None], sums / jnp.where(found, mass, 1.0)[:, None], fallback)


def centroid_pixel(centroid: jax.Array, height: int, width: int) -> tuple[jax.Array, jax.Array]:
  """The pixel a centroid reads its transition row from: rounded half up, clipped."""
  pixel = jnp.floor(centroid + 0.5).astype(jnp.int32)
  return jnp.clip(pixel[..., 0], 0, height - 1), jnp.clip(pixel[..., 1], 0, width - 1)


def segment_rows(fg: jax.Array, threshold, fallback: jax.Array, weighted_sum, mass=None) -> jax.Array:
  """The P(FG)-weighted mean fork row over each branch's FG segment (``fork_at="segment"``).

  Args:
    fg: [H, W, E] the branches' FG likelihood images.
    threshold: the segment is ``fg > threshold``.
    fallback: [E, S] the row to use where a segment is empty (the centroid's).
    weighted_sum: ``weight [H, W, E] -> [E, S]``, the sum over pixels of each
      branch's row weighted by ``weight`` (P(FG) on the segment, 0 elsewhere).
      Written as products and ``sum_pixels``, not an einsum: XLA makes an
      einsum a dot, which runs at TF32 on a GPU by default and, contracting
      the 4096 pixels for a handful of outputs, took 20 us per step.
    mass: [E] the segments' P(FG) mass when known (``segment_centroid(...,
      with_mass=True)`` of the same ``fg``); None: summed here.

  Returns:
    [E, S].
  """
  weight = segment_weight(fg, threshold)
  mass = sum_pixels(weight) if mass is None else mass
  return mean_over_mass(weighted_sum(weight), mass, fallback)


def segment_sums(weight: jax.Array, transitions_j, beam_per_state: int, matmul: bool = False) -> jax.Array:
  """Each entry's FG row of ``transitions_j`` (its state's) summed over pixels weighted by ``weight``: [E, A].

  Entry e is in state e // beam_per_state: grouped by state, no [H, W, E, A] gather.  With ``matmul``
  (``platform.FASTEST["cpu"].gather_matmul``) the sums are one matmul over the pixels, of every entry with
  every state's rows, of which each entry keeps its own state's (float32 at full precision; 8 times the
  products, but XLA's CPU backend runs the products-and-sums form slower); otherwise
  products and ``sum_pixels`` (``segment_rows`` says why a GPU keeps them).
  """
  height, width, num_entries = weight.shape
  if matmul:   # every (entry, state's row) pair, [E, A * A], then each entry's own state's block
    pairs = jax.lax.dot_general(weight.reshape(height * width, num_entries),
                                transitions_j[:, :, FG_OFFSET:, FG_OFFSET:].reshape(height * width, -1),
                                (((0,), (0,)), ((), ())), precision=jax.lax.Precision.HIGHEST)
    state = jnp.arange(NUM_ACTIONS)
    return pairs.reshape(NUM_ACTIONS, beam_per_state, NUM_ACTIONS, -1)[state, :, state].reshape(num_entries, -1)
  return sum_pixels(weight.reshape(height, width, NUM_ACTIONS, beam_per_state, 1)
                    * transitions_j[:, :, FG_OFFSET:, None, FG_OFFSET:]).reshape(num_entries, -1)


def fork_distribution(row: jax.Array) -> jax.Array:
  """A transition row's next-FG-state distribution: its FG columns renormalised.

  Args:
    row: [..., NUM_ACSS] transition row (or [..., NUM_ACTIONS] FG columns).

  Returns:
    [..., NUM_ACTIONS] probabilities summing to 1, or all 0 when the row has no
    FG mass (the branch then ends).
  """
  fg = row[..., -NUM_ACTIONS:]
  total = fg.sum(-1, keepdims=True)
  return jnp.where(total > 0, fg / jnp.where(total > 0, total, 1.0), 0.0)


def condition_on_action(q_bg, q_ra, q_fg):
  """Conditions propagated pixels on the branch's action ``a``.

  Each pixel is conditioned independently on "not in FG-b for any b != a":
  ``(q_BG, q_RA, q_FG-a) / Z``.  Where ``Z = 0`` (every bit of the pixel's mass
  went to other FG states) the pixel is taken as FG-a with probability 1.

  Args:
    q_bg, q_ra, q_fg: [...] propagated P(BG), P(RA), P(FG-a).

  Returns:
    The conditioned ``(bg, ra, fg)``, each [...] and summing to 1.
  """
  total = q_bg + q_ra + q_fg
  ok = total > 0
  inv = 1.0 / jnp.where(ok, total, 1.0)
  return jnp.where(ok, q_bg * inv, 0.0), jnp.where(ok, q_ra * inv, 0.0), jnp.where(ok, q_fg * inv, 1.0)


def lex_ranks(keys: jax.Array) -> jax.Array:
  """Rank of each key in ascending order (keys are distinct).

  By counting (``rank[e] = #{e' : keys[e'] < keys[e]}``): one fused [E, E]
  comparison instead of a sort and a scatter, a few kernels fewer per step.
  """
  return jnp.sum(keys[None, :] < keys[:, None], axis=-1, dtype=jnp.int32)


def _total_order(x: jax.Array) -> jax.Array:
  """float32 -> int32 with the order of ``lax.sort`` (-0.0 before 0.0; no NaNs here)."""
  bits = jax.lax.bitcast_convert_type(x.astype(jnp.float32), jnp.int32)
  return jnp.where(bits < 0, bits ^ jnp.int32(0x7FFFFFFF), bits)


def select_per_state(cand: jax.Array, ok: jax.Array, lex_rank: jax.Array, beam_per_state: int):
  """The ``beam_per_state`` best candidates of each child state.

  Order: probability descending, then the parent's lexicographic rank (so the
  lexicographically smaller action sequence wins a tie).

  Args:
    cand: [E, A] probability of extending entry e by action a.
    ok: [E, A] whether that extension survives (parent valid, fork > eps).
    lex_rank: [E] the parents' lexicographic ranks.
    beam_per_state: entries kept per state.

  Returns:
    ``(parent, probs, valid)``, each [A * beam_per_state]: entry ``a *
    beam_per_state + i`` is the i-th best extension by ``a``.
  """
  num_entries = cand.shape[0]
  key = jnp.where(ok, -cand, 1.0).T                       # [A, E]: invalid last
  # Each candidate's place in its row's (key, lex_rank) order, by counting:
  # the pairs are distinct (lex ranks are), so the places are a permutation,
  # the same as a two-key sort's, without a sort per step.
  k = _total_order(key)
  before = (k[:, None, :] < k[:, :, None]) | ((k[:, None, :] == k[:, :, None]) &
                                              (lex_rank[None, None, :] < lex_rank[None, :, None]))
  place = jnp.sum(before, axis=-1, dtype=jnp.int32)        # [A, E]
  pick = place[:, None, :] == jnp.arange(beam_per_state, dtype=jnp.int32)[None, :, None]  # [A, bps, E]
  parent = jnp.sum(jnp.where(pick, jnp.arange(num_entries, dtype=jnp.int32), 0), axis=-1)
  key = jnp.sum(jnp.where(pick, key[:, None, :], 0.0), axis=-1)
  valid = key <= 0
  probs = jnp.where(valid, -key, 0.0)
  return parent.reshape(-1), probs.reshape(-1), valid.reshape(-1)


def select_per_group(cand: jax.Array, ok: jax.Array, lex_rank: jax.Array, groups: int):
  """The best candidate of each (child state, prefix group): the beam of ``DecodeConfig.distinct_steps``.

  Entry ``e`` is in state ``e // groups`` and group ``e % groups``; a child
  stays in its parent's group.  Order as ``select_per_state``'s.

  Args:
    cand: [E, A] probability of extending entry e by action a.
    ok: [E, A] whether that extension survives.
    lex_rank: [E] the parents' lexicographic ranks.
    groups: prefix groups G (E = A * G).

  Returns:
    ``(parent, probs, valid)``, each [A * groups]: entry ``a * groups + g`` is
    the best extension by ``a`` of a parent in group g.
  """
  key = jnp.where(ok, -cand, 1.0).reshape(NUM_ACTIONS, groups, NUM_ACTIONS)   # [parent state, group, child]
  lex = lex_rank.reshape(NUM_ACTIONS, groups)[:, :, None]
  best = key.min(0)                                                            # [G, A]
  tie = key == best[None]
  first = jnp.where(tie, lex, jnp.iinfo(jnp.int32).max).min(0)
  parent_state = jnp.argmax(tie & (lex == first[None]), axis=0)                # [G, A]
  parent = parent_state * groups + jnp.arange(groups, dtype=jnp.int32)[:, None]
  valid = best <= 0
  return parent.T.reshape(-1).astype(jnp.int32), jnp.where(valid, -best, 0.0).T.reshape(-1), valid.T.reshape(-1)


def _child_lex_ranks(parent_lex, valid, state):
  num = valid.shape[0]
  key = jnp.where(valid, parent_lex * NUM_ACTIONS + state, NUM_ACTIONS * (num + 1) + jnp.arange(num))
  return lex_ranks(key.astype(jnp.int32))


def _root(transitions0, init_states, eps, threshold, beam_per_state: int, fork_at: str = "centroid", *,
          length: int):
  """Step 0: forks the current frame into the first beam (``length``: the horizon L, the lineage's columns)."""
  height, width = init_states.shape[:2]
  num_entries = NUM_ACTIONS * beam_per_state
  fg_states = init_states[..., FG_OFFSET:]                                 # [H, W, A]
  centre = jnp.array([[(height - 1) / 2, (width - 1) / 2]], jnp.float32)
  p_fg = fg_states.sum(-1, keepdims=True)                                  # [H, W, 1]
  centroid, p_fg_mass = segment_centroid(p_fg, centre, threshold, with_mass=True)   # [1, 2], [1]
  # The object's FG state: the image's FG mass per state (uniform if none).
  mass = fg_states.sum((0, 1))
  total = mass.sum()
  weight = jnp.where(total > 0, mass / jnp.where(total > 0, total, 1.0), 1.0 / NUM_ACTIONS)
  r, c = centroid_pixel(centroid[0], height, width)
  row = (weight[:, None] * transitions0[r, c, FG_OFFSET:, :]).sum(0)      # [S]
  if fork_at == "segment":   # each pixel's FG rows mixed by its own FG states, over the segment
    in_segment = lambda weight: sum_pixels(                                 # noqa: E731
        ((fg_states * (weight > 0))[..., None] * transitions0[:, :, FG_OFFSET:, :]).sum(2))[None]
    row = segment_rows(p_fg, threshold, row[None], in_segment, mass=p_fg_mass)[0]
  fork = fork_distribution(row)                                             # [A]
  # Per-pixel Chapman-Kolmogorov step, then one child per action.
  q = (init_states[..., :, None] * transitions0).sum(-2)                   # [H, W, S]
  bg, ra, fg = condition_on_action(q[..., ACSS_BG, None], q[..., ACSS_RA, None], q[..., FG_OFFSET:])
  centroids, mass = segment_centroid(fg, centroid, threshold, with_mass=True)   # [A, 2], [A]

  def spread(x, fill=0):
    """[..., A] (one child per action) -> [..., E], child a at entry a * beam_per_state."""
    pad = [(0, 0)] * x.ndim + [(0, beam_per_state - 1)]
    return jnp.pad(x[..., None], pad, constant_values=fill).reshape(x.shape[:-1] + (num_entries,))

  valid = spread(fork > eps, False)
  probs = jnp.where(valid, spread(fork), 0.0)
  state = jnp.arange(num_entries) // beam_per_state
  beam = Beam(
      bg=spread(bg), ra=spread(ra),
      fg=spread(fg), probs=probs, valid=valid,
      centroid=spread(centroids.T).T,
      lex_rank=_child_lex_ranks(jnp.zeros(num_entries, jnp.int32), valid, state),
      lineage=_extend_lineage(jnp.zeros((num_entries, length), jnp.int32), 0),
      mass=spread(mass))
  return beam, StepTrace(images=beam.fg, waypoints=beam.centroid, probs=beam.probs)


def propagate(p_bg, p_ra, p_fg, parent, transitions_j, beam_per_state: int, *, matmul: bool = False):
  """The kept children's planes one step on: their parents' planes through ``transitions_j``, conditioned.

  Rows BG, RA, FG-<parent state> to columns BG, RA, FG-<child state>.  Entry
  e's child state is static (``e // beam_per_state``), so its columns are
  slices repeated per entry; its parent's state is not: its FG row is read
  by three ``[H, W, E]`` gathers along the minor axis, the FG rows' BG and RA
  columns by parent state and the FG-to-FG block (flattened) by (parent
  state, child state).  This is ``plane_gather="take"``, the CPU's; a GPU's
  ``"pallas"`` does the same in one kernel (``fused.step_planes``).

  Args:
    p_bg, p_ra, p_fg: [H, W, E] the parents' planes, already read for each kept entry.
    parent: [E] int the entry each kept child extends.
    transitions_j: [H, W, S, S] this step's transitions.
    beam_per_state: entries per FG state.
    matmul: ``gather_beams``' (the CPU's formulation of the gathers).

  Returns:
    The children's ``(bg, ra, fg)`` planes, each [H, W, E].
  """
  num_entries = parent.shape[0]

  def per_entry(x):  # [..., A] (one per child state) -> [..., E]
    return jnp.repeat(x, beam_per_state, axis=-1)

  height, width = transitions_j.shape[:2]
  parent_state = parent // beam_per_state
  fg_rows = transitions_j[:, :, FG_OFFSET:, :]
  from_bg = gather_beams(fg_rows[..., ACSS_BG], parent_state, axis=-1, matmul=matmul)
  from_ra = gather_beams(fg_rows[..., ACSS_RA], parent_state, axis=-1, matmul=matmul)
  from_child = gather_beams(fg_rows[..., FG_OFFSET:].reshape(height, width, NUM_ACTIONS * NUM_ACTIONS),
                            parent_state * NUM_ACTIONS + jnp.arange(num_entries) // beam_per_state, axis=-1,
                            matmul=matmul)

  def column(to, from_fg):  # propagated P(state ``to``) of each kept child, [H, W, E]
    if to == "child":
      return (p_bg * per_entry(transitions_j[:, :, ACSS_BG, FG_OFFSET:])
              + p_ra * per_entry(transitions_j[:, :, ACSS_RA, FG_OFFSET:]) + p_fg * from_fg)
    return p_bg * transitions_j[:, :, ACSS_BG, to, None] + p_ra * transitions_j[:, :, ACSS_RA, to, None] + p_fg * from_fg

  return condition_on_action(column(ACSS_BG, from_bg), column(ACSS_RA, from_ra), column("child", from_child))


def _extend_lineage(lineage: jax.Array, j) -> jax.Array:
  """The kept entries' lineages (already gathered by parent) with step ``j``'s column set to the entries."""
  entries = jnp.arange(lineage.shape[0], dtype=jnp.int32)[:, None]
  return jnp.where(jnp.arange(lineage.shape[1]) == j, entries, lineage)


def _step(beam: Beam, transitions_j, eps, threshold, beam_per_state: int, fork_at: str = "centroid",
          stop_at: int | None = None, plane_gather: str = "take", *, j, transitions=None, groups: bool = False,
          impl: str = "cpu"):
  """Step ``j`` of the future: fork every branch at its centroid (or segment), keep the best per state, propagate.

  ``groups``: the entries are prefix groups (``select_per_group`` with ``beam_per_state`` groups).
  ``impl``: the formulation (``platform``): how the planes are gathered, and whether the Pallas step is
  compiled (``"gpu"``) or interpreted.
  """
  matmul = platform.FASTEST[impl].gather_matmul
  height, width = beam.fg.shape[:2]
  num_entries = beam.probs.shape[0]
  state = jnp.arange(num_entries) // beam_per_state
  # Rank the children from their fork rows alone (the centroid's, or the segment's mean).
  r, c = centroid_pixel(beam.centroid, height, width)
  row = transitions_j[r, c, FG_OFFSET + state, FG_OFFSET:]                 # [E, A]
  if fork_at == "segment" and beam.seg_sums is not None:   # summed by the step before (the Pallas kernel)
    row = mean_over_mass(beam.seg_sums, beam.mass, row)
  elif fork_at == "segment":
    row = segment_rows(beam.fg, threshold, row, lambda w: segment_sums(w, transitions_j, beam_per_state, matmul),
                       mass=beam.mass)
  fork = fork_distribution(row)
  if stop_at is not None:   # a branch that took stop_at has ended: it stays there with probability 1
    fork = jnp.where((state == stop_at)[:, None], jax.nn.one_hot(stop_at, NUM_ACTIONS, dtype=fork.dtype), fork)
  cand = beam.probs[:, None] * fork
  ok = beam.valid[:, None] & (fork > eps)
  select = select_per_group if groups else select_per_state
  parent, probs, valid = select(cand, ok, beam.lex_rank, beam_per_state)
  # Propagate only the kept children (``propagate``).
  previous = gather_beams(beam.centroid, parent, axis=0)
  seg_sums = None
  if plane_gather == "pallas":   # the same in one kernel, the centroid's sums with it (``transitions``: all L),
    # and with the segment rule the next step's segment sums too
    bg, ra, fg, mass, moments, seg_sums, trace = fused.step_planes(
        beam.bg, beam.ra, beam.fg, parent, transitions, j, threshold, beam_per_state,
        next_segment_sums=fork_at == "segment", trace=beam.trace, interpret=impl != "gpu")
    centroid = mean_over_mass(moments, mass, previous)
  else:
    trace = beam.trace

    def take(x):
      return gather_beams(x, parent, axis=-1, matmul=matmul)
    bg, ra, fg = propagate(take(beam.bg), take(beam.ra), take(beam.fg), parent, transitions_j, beam_per_state,
                           matmul=matmul)
    centroid, mass = segment_centroid(fg, previous, threshold, with_mass=True)
  new = Beam(bg=bg, ra=ra, fg=fg, probs=probs, valid=valid, centroid=centroid, mass=mass, seg_sums=seg_sums,
             lex_rank=_child_lex_ranks(gather_beams(beam.lex_rank, parent, axis=0), valid, state),
             lineage=_extend_lineage(gather_beams(beam.lineage, parent, axis=0), j), trace=trace)
  return new, StepTrace(images=None if trace is not None else fg, waypoints=centroid, probs=probs)


def _best(beam: Beam, k: int):
  """The k best entries of the final beam (probability, then lexicographic)."""
  key = jnp.where(beam.valid, -beam.probs, 1.0)
  index = jnp.arange(key.shape[0], dtype=jnp.int32)
  _, _, index = jax.lax.sort((key, beam.lex_rank, index), num_keys=2)
  return index[:k]


def _best_per_group(beam: Beam, groups: int, k: int):
  """The best entry of each prefix group (entry ``state * groups + g``), the k best of those first."""
  key = jnp.where(beam.valid, -beam.probs, 1.0).reshape(NUM_ACTIONS, groups)
  lex = beam.lex_rank.reshape(NUM_ACTIONS, groups)
  best = key.min(0)
  tie = key == best[None]
  first = jnp.where(tie, lex, jnp.iinfo(jnp.int32).max).min(0)
  index = jnp.argmax(tie & (lex == first[None]), axis=0) * groups + jnp.arange(groups, dtype=jnp.int32)
  _, _, index = jax.lax.sort((best, first, index.astype(jnp.int32)), num_keys=2)
  return index[:k]


def _regroup(beam: Beam, groups: int, matmul: bool = False) -> Beam:
  """The prefix groups of ``DecodeConfig.distinct_steps``: the ``groups`` best entries, one group each.

  Entry ``a * groups + g`` of the result is the g-th best entry of ``beam`` where
  that entry is in state a, and invalid elsewhere (a group's branch has one
  state; its other entries fill as the group's children arrive).
  """
  num_entries = NUM_ACTIONS * groups
  chosen = _best(beam, groups)                                               # [G]
  source = jnp.tile(chosen, NUM_ACTIONS)                                     # entry a * G + g reads chosen[g]
  state_of = lambda e: e // (beam.probs.shape[0] // NUM_ACTIONS)             # noqa: E731
  state = jnp.arange(num_entries) // groups
  valid = gather_beams(beam.valid, source, axis=0) & (state_of(source) == state)
  take = lambda x: gather_beams(x, source, axis=-1, matmul=matmul)           # noqa: E731
  take0 = lambda x: None if x is None else gather_beams(x, source, axis=0)   # noqa: E731
  lex = jnp.where(valid, gather_beams(beam.lex_rank, source, axis=0), beam.probs.shape[0] + jnp.arange(num_entries))
  return Beam(bg=take(beam.bg), ra=take(beam.ra), fg=take(beam.fg),
              probs=jnp.where(valid, gather_beams(beam.probs, source, axis=0), 0.0), valid=valid,
              centroid=take0(beam.centroid), lex_rank=lex_ranks(lex.astype(jnp.int32)),
              lineage=take0(beam.lineage), mass=take0(beam.mass), seg_sums=take0(beam.seg_sums),
              trace=beam.trace)   # its rows are indexed by each step's entries (the lineages'), not regrouped


def _stacked(root: StepTrace, *steps: StepTrace) -> list[StepTrace]:
  """The traces as ``[n, ...]`` segments: the root's (one step) first, then each scan's."""
  return [jax.tree.map(lambda x: x[None], root)] + [s for s in steps if s.probs.shape[0]]


def _backtrack(segments, per_state, lineage, trace=None, image_shape=None):
  """The chosen branches' actions, images, waypoints and per-step probabilities, from their lineages.

  Each branch carries its ancestry through the scan (``Beam.lineage``: the
  entry it was at every step, gathered by parent with the other per-entry
  fields), so there is no chase of parent pointers after the loop, only one
  gather of images and waypoints at every step.  A chase (a chain of L - 1
  dependent tiny gathers, unrolled) made XLA's GPU compile of the batched
  decoder take minutes.

  Args:
    segments: ``_stacked``'s traces, ``[n_s, ...]`` each, n_s summing to L.
    per_state: per segment, the entries per state of its layout (``beam_per_state``, or the groups).
    lineage: [k, L] the chosen branches' entries at every step.
    trace: ``Beam.trace`` where the steps left their images there (the steps' segments then hold None, and
      the root's images, also in its row 0, are not read), and image_shape its images' (H, W).

  Returns:
    ``(actions [k, L], images [k, L, H, W], waypoints [k, L, 2], step_probs [k, L])``.
  """
  actions, images, waypoints, probs, j = [], [], [], [], 0
  for segment, bps in zip(segments, per_state):
    n = segment.probs.shape[0]
    entries = lineage[:, j:j + n].T                                          # [n, k]
    actions.append(lineage[:, j:j + n] // bps)
    if trace is None:
      images.append(jnp.take_along_axis(segment.images, entries[:, None, None, :], axis=-1, mode="clip"))
    waypoints.append(jnp.take_along_axis(segment.waypoints, entries[..., None], axis=1, mode="clip"))
    probs.append(jnp.take_along_axis(segment.probs, entries, axis=1, mode="clip"))
    j += n
  if trace is None:
    images = jnp.concatenate(images, 0).transpose(3, 0, 1, 2)
  else:   # each branch's entry of each step's row of the trace
    images = jnp.take_along_axis(trace, lineage.T[:, None, :], axis=2, mode="clip")   # [L, H * W, k]
    images = images.transpose(2, 0, 1).reshape(lineage.shape + image_shape)
  return (jnp.concatenate(actions, 1), images,
          jnp.concatenate(waypoints, 0).transpose(1, 0, 2), jnp.concatenate(probs, 0).T)


def _past_end(actions, stop_at: int | None):
  """[k, L] bool: the steps after a row's first ``stop_at`` action (none without one)."""
  if stop_at is None:
    return jnp.zeros(actions.shape, bool)
  stopped = jnp.cumsum(actions == stop_at, axis=1)
  return jnp.concatenate([jnp.zeros_like(stopped[:, :1]), stopped[:, :-1]], 1) > 0


def _decode(transitions, init_states, eps, threshold, *, config: DecodeConfig) -> Suggestions:
  """Decodes one robot (traced; see ``decode``): ``config`` is ``static_config``'s, ``eps`` and ``threshold`` arrays."""
  beam_per_state, fork_at, plane_gather = config.beam_per_state, config.fork_at, config.plane_gather
  matmul = platform.FASTEST[config.impl].gather_matmul   # _regroup's; each step reads config.impl itself
  length = transitions.shape[0]
  beam, root = _root(transitions[0], init_states, eps, threshold, beam_per_state, fork_at, length=length)
  distinct = config.distinct_steps is not None and config.distinct_steps < length   # a regroup after its steps
  if plane_gather == "pallas":
    # The Pallas step writes each step's FG planes into its row of this trace, in place: no stacked per-step
    # images for the loop to copy into a zeroed buffer.
    most = NUM_ACTIONS * max(beam_per_state, config.k if distinct else 0)
    beam = beam.replace(trace=fused.start_trace(beam.fg, length, most, interpret=config.impl != "gpu"))
  if plane_gather == "pallas" and fork_at == "segment":
    # The steps' kernels sum the next step's segment rows; the root's are summed here (step 1's rows; with
    # L = 1 there is no step 1, but the scan's body is traced all the same and carries them).
    beam = beam.replace(seg_sums=segment_sums(segment_weight(beam.fg, threshold),
                                              transitions[min(1, length - 1)], beam_per_state))

  def scan(beam, start, stop, per_state, groups=False):
    def step(beam, j):
      # Index the transitions inside the loop: scanning over ``transitions[1:]``
      # would first copy all of them (33 GB for 1024 robots at 64x64, L=20).
      transitions_j = jax.lax.dynamic_index_in_dim(transitions, j, keepdims=False)
      return _step(beam, transitions_j, eps, threshold, per_state, fork_at, config.stop_at, plane_gather, j=j,
                   transitions=transitions, groups=groups, impl=config.impl)
    return jax.lax.scan(step, beam, jnp.arange(start, stop), unroll=config.unroll)

  split = config.distinct_steps if distinct else length
  beam, steps = scan(beam, 1, split, beam_per_state)
  segments, per_state = _stacked(root, steps), [beam_per_state] * (1 + (split > 1))
  if distinct:   # one entry per (prefix, state) from step ``split`` on; one row per prefix group
    beam, more = scan(_regroup(beam, config.k, matmul), split, length, config.k, groups=True)
    segments, per_state = segments + [more], per_state + [config.k]
    index = _best_per_group(beam, config.k, config.k)
  else:
    index = _best(beam, config.k)
  lineage = gather_beams(beam.lineage, index, axis=0)
  actions, images, waypoints, step_probs = _backtrack(segments, per_state, lineage, beam.trace,
                                                      init_states.shape[:2])
  valid = gather_beams(beam.valid, index, axis=0)
  m = min(config.prefix_steps, length)
  return Suggestions(
      actions=jnp.where(valid[:, None], actions, INVALID_ACTION).astype(jnp.int32),
      probs=jnp.where(valid, gather_beams(beam.probs, index, axis=0), 0.0),
      images=jnp.where(valid[:, None, None, None], images, 0.0),
      waypoints=jnp.where(valid[:, None, None], waypoints, 0.0),
      valid=valid,
      prefix_probs=jnp.where(valid, step_probs[:, m - 1], 0.0),
      step_probs=jnp.where(valid[:, None] & ~_past_end(actions, config.stop_at), step_probs, 0.0))


_decode_one = jax.jit(_decode, static_argnames=("config",))


@functools.partial(jax.jit, static_argnames=("config",))
def _decode_many(transitions, init_states, eps, threshold, *, config: DecodeConfig) -> Suggestions:
  one = functools.partial(_decode, config=config)
  if transitions.shape[0] == 1:
    # One robot (the assistant's usual call): the unbatched program, the same numbers.  Under vmap the
    # plane reads become batched ops, which XLA's CPU backend runs slower at 64x64
    # (benchmarks/cpu_latency.py: decode_p50_ms against decode_vmapped_p50_ms).
    return jax.tree.map(lambda x: x[None], one(transitions[0], init_states[0], eps, threshold))
  return jax.vmap(one, in_axes=(0, 0, None, None))(transitions, init_states, eps, threshold)


def default_plane_gather(impl: str | None = None) -> str:
  """The fastest measured formulation of ``impl`` (``platform``; None: the default backend's).

  ``"take"`` on a CPU (XLA's gathers; the Pallas kernel only runs interpreted there), ``"pallas"``
  on a GPU: on an H100, 1,024 robots, it decodes 9,788 robots/s against 8,043 for the one-hot
  formulation it replaced, and one robot's end-to-end step takes 3.26 against 3.68 ms
  (``benchmarks/results/decoder_gather_nvidia_h100_80gb_hbm3.json``,
  ``decoder_e2e_nvidia_h100_80gb_hbm3.json``).
  """
  return platform.fastest(impl).plane_gather


def static_config(config: DecodeConfig, transitions_shape, init_states_shape) -> DecodeConfig:
  """``config`` as the jitted decoder compiles it, checked against the shapes.

  ``beam_per_state`` resolved (``k``'s), ``impl``, ``unroll`` and ``plane_gather`` too
  (``DecodeConfig.resolved``), and ``eps`` and ``fg_threshold`` zeroed: they travel as arrays, so that a new
  value does not retrace.
  """
  return _static_config(config, tuple(transitions_shape), tuple(init_states_shape), platform.resolve(config.impl))


@functools.lru_cache(maxsize=256)
def _static_config(config: DecodeConfig, transitions_shape, init_states_shape, impl: str) -> DecodeConfig:
  # Cached: a decode call repeats it with the same config and shapes (``impl``, the resolved one, is in the key
  # so that a config left to the default backend is resolved for it).
  del impl
  beam = check_inputs(transitions_shape, init_states_shape, config.k, config.beam_per_state)
  return dataclasses.replace(config.resolved(), beam_per_state=beam, eps=0.0, fg_threshold=0.0)


def decode_traced(transitions, init_states, config: DecodeConfig, eps) -> Suggestions:
  """``decode`` inside a caller's trace, with ``eps`` an array (``config``'s own is ignored; its
  ``fg_threshold`` is compiled in)."""
  static = static_config(config, jnp.shape(transitions), jnp.shape(init_states))
  return _decode(transitions, init_states, eps, jnp.float32(config.fg_threshold), config=static)


def _scalars(config: DecodeConfig):
  # Arrays of one dtype, so that a new value never starts a new trace.
  return _scalar_arrays(float(config.eps), float(config.fg_threshold))


@functools.lru_cache(maxsize=64)
def _scalar_arrays(eps: float, fg_threshold: float):
  # Made once per value: two host-to-device copies were a third of a one-robot call's Python time.
  return jnp.asarray(eps, jnp.float32), jnp.asarray(fg_threshold, jnp.float32)


def _float32(x) -> jax.Array:
  """``x`` as a float32 jax.Array (as it is where it already is one: ``jnp.asarray`` costs a dispatch)."""
  return x if isinstance(x, jax.Array) and x.dtype == jnp.float32 else jnp.asarray(x, jnp.float32)


def decode(transitions, init_states, config: DecodeConfig | None = None, **options) -> Suggestions:
  """The ``k`` most probable futures of one robot (jitted; vmap it or use ``decode_batch``).

  Args:
    transitions: [L, H, W, S, S] per-pixel ACSS transition rows (rows sum to 1):
      ``transitions[0]`` takes ``init_states`` to the first predicted step.
    init_states: [H, W, S] per-pixel distribution of the current ACSS state.
    config: the decoder's options (``DecodeConfig``; default: its defaults).
    **options: ``DecodeConfig`` fields replaced for this call (``k=3``,
      ``fork_at="segment"``, ...).  Everything but ``eps`` and
      ``fg_threshold`` is compiled in: each distinct value compiles once.

  Returns:
    ``Suggestions`` with ``actions [k, L]``, ``probs [k]``, ``images [k, L, H, W]``,
    ``waypoints [k, L, 2]``, ``valid [k]``, ``prefix_probs [k]`` and ``step_probs [k, L]``.
  """
  config = DecodeConfig.of(config, **options)
  static = static_config(config, jnp.shape(transitions), jnp.shape(init_states))
  eps, fg_threshold = _scalars(config)
  return _decode_one(_float32(transitions), _float32(init_states),
                     eps, fg_threshold, config=static)


def decode_batch(transitions, init_states, config: DecodeConfig | None = None, **options) -> Suggestions:
  """``decode`` for a batch of robots in one jitted call.

  Args:
    transitions: [B, L, H, W, S, S].
    init_states: [B, H, W, S].
    config, **options: as for ``decode``, shared by the batch.

  Returns:
    ``Suggestions`` whose fields have a leading batch axis ``B``.
  """
  if jnp.ndim(transitions) != 6 or jnp.ndim(init_states) != 4 or (
      jnp.shape(transitions)[0] != jnp.shape(init_states)[0]):
    raise ValueError(f"decode_batch wants [B, L, H, W, S, S] and [B, H, W, S], got "
                     f"{jnp.shape(transitions)} and {jnp.shape(init_states)}")
  config = DecodeConfig.of(config, **options)
  static = static_config(config, jnp.shape(transitions)[1:], jnp.shape(init_states)[1:])
  eps, fg_threshold = _scalars(config)
  return _decode_many(_float32(transitions), _float32(init_states),
                      eps, fg_threshold, config=static)
