"""The decoder in plain NumPy + OpenCV, and a brute-force top-k: the oracles.

``decode_reference`` is the paper's fork heuristic written the obvious way: a
Python list of branches, each with its full ten-state per-pixel distribution
(not the three planes the jitted decoder keeps), blobs found with OpenCV's
connected-component analysis, float64 throughout.  It follows the same rules as
``beam.decode`` (see ``sats_jax/decode/__init__.py``) and gives the same result;
with ``beam_per_state`` at least the number of branches it is the paper's
exhaustive fork.  It is the tests' oracle and the benchmark's baseline.

``brute_force_topk`` enumerates every action sequence of FG-state transitions
shared by all pixels, the case in which the beam decoder is exact.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from sats_jax.decode.suggestions import (
    ACSS_BG, ACSS_RA, FG_OFFSET, FG_THRESHOLD, INVALID_ACTION, NUM_ACTIONS, PREFIX_STEPS, Suggestions,
    check_inputs)


@dataclasses.dataclass
class _Branch:
  actions: tuple[int, ...]
  prob: float
  dist: np.ndarray             # [H, W, S] float64
  images: list[np.ndarray]     # per step [H, W] float64
  waypoints: list[np.ndarray]  # per step [2] float64
  step_probs: tuple[float, ...] = ()  # the product of the forks up to each step
  group: int = 0               # its prefix group (``distinct_steps``)

  def key(self):
    return (-self.prob, self.actions)


def blob_moments(fg: np.ndarray, threshold: float = FG_THRESHOLD) -> np.ndarray:
  """Connected FG blobs (8-connectivity) of a likelihood image and their moments.

  Args:
    fg: [H, W] FG likelihood image.
    threshold: a pixel is FG when ``fg > threshold``.

  Returns:
    [n, 3] float64 ``(m00, m10, m01)`` of each blob with pixels weighted by
    ``fg`` (row moment m10, column moment m01); ``n = 0`` when there is no FG.
  """
  mask = fg > threshold
  if not mask.any():
    return np.zeros((0, 3))
  num, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
  weight = np.where(mask, fg, 0.0).astype(np.float64)
  rows, cols = np.indices(fg.shape, dtype=np.float64)
  flat = labels.ravel()
  moments = [np.bincount(flat, weights=(weight * w).ravel(), minlength=num)
             for w in (1.0, rows, cols)]
  return np.stack(moments, -1)[1:]  # label 0 is the background


def segment_centroid(fg: np.ndarray, previous, threshold: float = FG_THRESHOLD) -> np.ndarray:
  """Centroid (row, col) of the FG segment: all blobs, each pixel weighted by P(FG).

  The manipulated object may split into several blobs under the threshold, so
  the segment is their union and its centroid the mass-weighted mean of the
  blob centroids.  ``previous`` where there is no FG.
  """
  moments = blob_moments(fg, threshold)
  if moments.shape[0] == 0:
    return np.asarray(previous, np.float64)
  m00, m10, m01 = moments.sum(0)
  return np.array([m10 / m00, m01 / m00])


def centroid_pixel(centroid, height: int, width: int) -> tuple[int, int]:
  """The pixel a centroid reads its row from: rounded half up, clipped."""
  r, c = np.floor(np.asarray(centroid, np.float64) + 0.5).astype(int)
  return int(np.clip(r, 0, height - 1)), int(np.clip(c, 0, width - 1))


def fork_distribution(row: np.ndarray) -> np.ndarray:
  """FG columns of a transition row renormalised (all 0 without FG mass)."""
  fg = np.asarray(row, np.float64)[..., -NUM_ACTIONS:]
  total = fg.sum()
  return fg / total if total > 0 else np.zeros_like(fg)


def condition_on_action(q: np.ndarray, action: int) -> np.ndarray:
  """[H, W, S] propagated distribution conditioned on "no pixel is FG-b, b != action"."""
  out = np.zeros_like(q)
  keep = [ACSS_BG, ACSS_RA, FG_OFFSET + action]
  out[..., keep] = q[..., keep]
  total = out.sum(-1, keepdims=True)
  empty = total[..., 0] <= 0
  out = out / np.where(total > 0, total, 1.0)
  out[empty] = 0.0
  out[empty, FG_OFFSET + action] = 1.0
  return out


def _prune(branches: list[_Branch], beam_per_state: int, grouped: bool = False) -> list[_Branch]:
  """The ``beam_per_state`` best per FG state (``grouped``: per (prefix group, FG state))."""
  by_state: dict[tuple, list[_Branch]] = {}
  for b in branches:
    by_state.setdefault((b.group if grouped else 0, b.actions[-1]), []).append(b)
  kept = []
  for group in by_state.values():
    kept += sorted(group, key=_Branch.key)[:beam_per_state]
  return kept


def segment_row(dist: np.ndarray, transitions_j: np.ndarray, threshold: float) -> np.ndarray | None:
  """``fork_at="segment"``: the FG-mass-weighted mean FG row over the segment ``P(FG) > threshold``.

  Each segment pixel contributes ``sum_a P(FG-a) * transitions_j[h, w, FG-a]``; the sum is divided by the
  segment's FG mass.  None when the segment is empty (the caller reads the centroid's row).
  """
  fg = dist[..., FG_OFFSET:]
  mask = fg.sum(-1) > threshold
  if not mask.any():
    return None
  return np.einsum("na,nas->s", fg[mask], transitions_j[mask][:, FG_OFFSET:]) / fg[mask].sum()


def decode_reference(transitions, init_states, *, k: int = 5, eps=0.1,
                     beam_per_state: int | None = None, fg_threshold=FG_THRESHOLD,
                     fork_at: str = "centroid", stop_at: int | None = None,
                     prefix_steps: int = PREFIX_STEPS, distinct_steps: int | None = None) -> Suggestions:
  """NumPy/OpenCV twin of ``beam.decode`` (same arguments, same result).

  Args:
    transitions: [L, H, W, S, S] per-pixel ACSS transition rows.
    init_states: [H, W, S] per-pixel distribution of the current state.
    k: number of suggestions.
    eps: fork threshold.
    beam_per_state: branches kept per FG state (default ``k``); any value at
      least the number of branches (e.g. ``10**9``) gives the paper's
      exhaustive fork.
    fg_threshold: FG segment threshold.
    fork_at: ``"centroid"`` or ``"segment"`` (where a branch reads its fork row).
    stop_at: an action after which a branch stays put with probability 1 (None: none).
    prefix_steps: m of ``prefix_probs``, the product of a row's first m forks (clipped to L).
    distinct_steps: None, or m: the rows are the k best distinct m-step prefixes, each with its best
      continuation (``DecodeConfig.distinct_steps``).

  Returns:
    ``Suggestions`` of NumPy arrays.
  """
  if fork_at not in ("centroid", "segment"):
    raise ValueError(f"fork_at must be 'centroid' or 'segment', got {fork_at!r}")
  if isinstance(prefix_steps, bool) or not isinstance(prefix_steps, (int, np.integer)) or prefix_steps < 1:
    raise ValueError(f"prefix_steps must be an int >= 1, got {prefix_steps!r}")
  transitions = np.asarray(transitions, np.float64)
  init_states = np.asarray(init_states, np.float64)
  beam = check_inputs(transitions.shape, init_states.shape, k, beam_per_state)
  length, height, width = transitions.shape[:3]
  eps, fg_threshold = float(np.float32(eps)), float(np.float32(fg_threshold))

  # Step 0 forks the current frame; the object's state is the image's FG mass per state.
  centre = np.array([(height - 1) / 2, (width - 1) / 2])
  centroid = segment_centroid(init_states[..., FG_OFFSET:].sum(-1), centre, fg_threshold)
  mass = init_states[..., FG_OFFSET:].sum((0, 1))
  weight = mass / mass.sum() if mass.sum() > 0 else np.full(NUM_ACTIONS, 1.0 / NUM_ACTIONS)
  root = _Branch((), 1.0, init_states, [], [centroid])
  branches = [root]
  distinct = distinct_steps is not None and distinct_steps < length
  for j in range(length):
    if distinct and j == distinct_steps:   # the k best prefixes, one group each, one branch per (group, state)
      branches = [dataclasses.replace(b, group=g) for g, b in enumerate(sorted(branches, key=_Branch.key)[:k])]
    children = []
    for b in branches:
      r, c = centroid_pixel(b.waypoints[-1], height, width)
      if b.actions:
        row = transitions[j, r, c, FG_OFFSET + b.actions[-1]]
      else:
        row = weight @ transitions[j, r, c, FG_OFFSET:]
      if fork_at == "segment":
        mean = segment_row(b.dist, transitions[j], fg_threshold)
        row = row if mean is None else mean
      fork = fork_distribution(row)
      if stop_at is not None and b.actions and b.actions[-1] == stop_at:
        fork = np.eye(NUM_ACTIONS)[stop_at]
      q = np.einsum("hws,hwst->hwt", b.dist, transitions[j])
      for a in range(NUM_ACTIONS):
        if not fork[a] > eps:
          continue
        dist = condition_on_action(q, a)
        image = dist[..., FG_OFFSET:].sum(-1)
        children.append(_Branch(
            b.actions + (a,), b.prob * fork[a], dist, b.images + [image],
            b.waypoints + [segment_centroid(image, b.waypoints[-1], fg_threshold)],
            b.step_probs + (b.prob * fork[a],), b.group))
    grouped = distinct and j >= distinct_steps
    branches = _prune(children, 1 if grouped else beam, grouped)
  if distinct:   # each group's best branch
    firsts: dict[int, _Branch] = {}
    for b in sorted(branches, key=_Branch.key):
      firsts.setdefault(b.group, b)
    branches = list(firsts.values())
  best = sorted(branches, key=_Branch.key)[:k]
  return _pack(best, k, length, height, width, min(int(prefix_steps), length), stop_at)


def _pack(best: list[_Branch], k: int, length: int, height: int, width: int, prefix_steps: int,
          stop_at: int | None = None) -> Suggestions:
  actions = np.full((k, length), INVALID_ACTION, np.int32)
  probs = np.zeros(k, np.float32)
  images = np.zeros((k, length, height, width), np.float32)
  waypoints = np.zeros((k, length, 2), np.float32)
  valid = np.zeros(k, bool)
  prefix_probs = np.zeros(k, np.float32)
  step_probs = np.zeros((k, length), np.float32)
  for i, b in enumerate(best):
    actions[i], probs[i], valid[i] = b.actions, b.prob, True
    prefix_probs[i] = b.step_probs[prefix_steps - 1]
    end = b.actions.index(stop_at) + 1 if stop_at in b.actions else length   # past its first stop_at: 0
    step_probs[i, :end] = b.step_probs[:end]
    images[i] = np.stack(b.images)
    waypoints[i] = np.stack(b.waypoints[1:])
  return Suggestions(actions=actions, probs=probs, images=images, waypoints=waypoints, valid=valid,
                     prefix_probs=prefix_probs, step_probs=step_probs)


def brute_force_topk(fg_rows, init_fg, *, k: int = 5, eps=0.1, distinct_steps: int | None = None):
  """Exact top-k over all action sequences of a pixel-independent FG chain.

  The probability of ``a_0 .. a_{L-1}`` is ``f_0[a_0] * prod_j N_j[a_{j-1}, a_j]``
  where ``N_j`` is ``fg_rows[j]`` with rows renormalised and ``f_0`` the
  renormalised ``init_fg @ fg_rows[0]``; a sequence counts when every factor
  exceeds ``eps``.  Ties go to the lexicographically smaller sequence.

  Args:
    fg_rows: [L, A, A] FG-to-FG block of the transition rows shared by all pixels
      (``transitions[:, h, w, FG_OFFSET:, FG_OFFSET:]``).
    init_fg: [A] the object's current FG-state distribution.
    k: number of sequences.
    eps: fork threshold.
    distinct_steps: None, or m: the k most probable m-step prefixes (the product of their first m
      factors, each factor above eps), each with its most probable whole sequence, ranked by
      probability (``DecodeConfig.distinct_steps``).

  Returns:
    ``(actions [k, L] int32, probs [k] float32, valid [k] bool)``, padded with
    -1 / 0 / False.
  """
  fg_rows = np.asarray(fg_rows, np.float64)
  length = fg_rows.shape[0]
  eps = float(np.float32(eps))
  first = fork_distribution(np.asarray(init_fg, np.float64) @ fg_rows[0])
  found = []

  def extend(prefix, prob, fork, j):
    for a in range(NUM_ACTIONS):
      if not fork[a] > eps:
        continue
      if j + 1 == length:
        found.append((-prob * fork[a], prefix + (a,)))
      else:
        extend(prefix + (a,), prob * fork[a], fork_distribution(fg_rows[j + 1, a]), j + 1)

  extend((), 1.0, first, 0)
  found.sort()
  if distinct_steps is not None and distinct_steps < length:
    m = distinct_steps
    prefixes: dict[tuple, float] = {}
    def reach(prefix, prob, fork, j):   # every m-step prefix, whether or not it completes
      for a in range(NUM_ACTIONS):
        if fork[a] > eps:
          if j + 1 == m:
            prefixes[prefix + (a,)] = prob * fork[a]
          else:
            reach(prefix + (a,), prob * fork[a], fork_distribution(fg_rows[j + 1, a]), j + 1)
    reach((), 1.0, first, 0)
    top = sorted(prefixes, key=lambda p: (-prefixes[p], p))[:k]
    best = [next(((neg, seq) for neg, seq in found if seq[:m] == p), None) for p in top]
    found = sorted(f for f in best if f is not None)
  actions = np.full((k, length), INVALID_ACTION, np.int32)
  probs = np.zeros(k, np.float32)
  valid = np.zeros(k, bool)
  for i, (neg, seq) in enumerate(found[:k]):
    actions[i], probs[i], valid[i] = seq, -neg, True
  return actions, probs, valid
