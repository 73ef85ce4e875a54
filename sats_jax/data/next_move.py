"""The next move: an exact reference for a suggestion list.

A suggestion list "holds the next move" when one of its rows starts with the
operator's next m actions (m = 3: ``OperatorConfig.match_steps``).  The
posterior over those m actions under the stochastic sequence generator, given
an information set (``handover.INFORMATION``: the type and the past, or the
scene and the past), is the most any list with that information can know;
``oracle_list_report`` turns a set of such posteriors into the smallest lists
that hold the next move at a given rate, the yardstick of the assistant's
list length and coverage (``assist.evaluate.next_move_reference``).  The
chain of run lengths it walks is ``handover``'s.
"""

from __future__ import annotations

import functools
from typing import Sequence

import numpy as np

from sats_jax.data import sequences as Q
from sats_jax.data.handover import _Chain, _chain  # noqa: F401 (the chain both modules walk)

_COVERAGE_TOL = 1e-6      # a posterior may miss 1 by this; a target this close above the mass on offer is reached


def _type_index(types: tuple, sequence_type: str) -> int:
  hits = [i for i, t in enumerate(types) if t.name == sequence_type]
  if len(hits) != 1:
    raise ValueError(f"{len(hits)} types named {sequence_type!r} in the library (want exactly one)")
  return hits[0]


@functools.lru_cache(maxsize=1 << 16)
def _continuations(chain: _Chain, state: tuple, m: int) -> tuple:
  """((next m actions, probability), ...) from ``state``; a continuation reaching the task's D stops there."""
  out: dict[tuple, float] = {}
  for action, q, nxt in chain.predict(state):
    if nxt is None or m == 1:
      out[(action,)] = out.get((action,), 0.0) + q
      continue
    for rest, p in _continuations(chain, nxt, m - 1):
      key = (action,) + rest
      out[key] = out.get(key, 0.0) + q * p
  return tuple(sorted(out.items(), key=lambda kv: (-kv[1], kv[0])))


def next_move_posterior(dataset_or_types: str | Sequence[Q.SequenceType], sequence_type: str,
                        past: Sequence[int], m: int = 3, *, information: str = "type_past",
                        width: float = 6.0) -> dict[tuple[int, ...], float]:
  """The exact posterior over a task's next ``m`` actions given an information set.

  The task is an instance of ``sequence_type`` drawn by ``sample_instance``
  and ``past`` its first t actions.  ``type_past`` conditions on the type and
  the past; ``scene_past`` on the background, the builder slot and the past,
  the type marginalised over the library's types of that scene (equally
  likely a priori) that can produce the past.  Why: the best any predictor of
  the next move with that information can do; ``oracle_list_report`` turns
  these into list lengths and coverages.

  Run lengths live on ``ceiling.length_pmf``'s support (mu +- ``width``
  sigma), renormalised: the generator's law conditioned on every random run
  falling inside it (the dropped prior mass, 2e-10 per run at width 6,
  is ``handover_ceiling``'s ``dropped``).  Under that law the probabilities
  are exact and sum to 1 up to floating point; nothing is renormalised after
  the fact.  States are memoised (``_Chain.predict`` and ``_continuations``),
  so repeated calls on one library cost a walk over ``past`` plus a cache hit.

  Args:
    dataset_or_types: ``gm``, ``real``, ``wb`` or ``pb``, or a type library.
    sequence_type: the name of the task's type in the library.
    past: the task's first t >= 0 actions (action indices, ``actions.ACTION_INDEX``).
    m: how many next actions make "the next move", >= 1.
    information: ``type_past`` or ``scene_past`` (module docstring).
    width: the run-length support, in sigmas around mu.

  Returns:
    ``{next actions: probability}``, most probable first (ties in action
    order); a continuation in which the task drops (D) before m actions is
    the shorter tuple ending in D.

  Raises:
    ValueError: ``past`` is impossible for ``sequence_type`` (or already
      holds the task's D), or ``m`` < 1.
  """
  if m < 1:
    raise ValueError(f"m must be >= 1, got {m}")
  types = tuple(Q.SEQUENCE_TYPES[dataset_or_types] if isinstance(dataset_or_types, str) else dataset_or_types)
  chain = _chain(types, information, float(width))
  index = _type_index(types, sequence_type)
  group = next(g for g in chain.classes if index in g)
  state = chain.start(group)
  for t, action in enumerate(past):
    if state is None:
      raise ValueError(f"past goes on after the task's drop (action {t} of {len(past)})")
    state = next((s for a, q, s in chain.predict(state) if a == int(action) and q > 0), False)
    if state is False:
      raise ValueError(f"past action {t} (index {int(action)}) is impossible after the first {t}")
  if state is None:
    raise ValueError("past already holds the task's drop: there is no next move")
  if all(t != index for t, _, _ in state[3]):
    raise ValueError(f"past is impossible for type {sequence_type!r} (possible only for others of its scene)")
  return dict(_continuations(chain, state, int(m)))


def _greedy_rows(probs: np.ndarray, target: float) -> tuple[float, np.ndarray] | None:
  """Fewest expected rows whose mass reaches ``target``: (rows, inclusion [n] in [0, 1]), or None.

  Fractional knapsack with unit costs: take pairs in descending probability,
  the last one with the fraction that lands exactly on the target (a
  randomised threshold), which is optimal among randomised set-valued rules.
  """
  order = np.argsort(-probs, kind="stable")
  cum = np.cumsum(probs[order])
  total = float(cum[-1]) if len(cum) else 0.0
  if target > total + _COVERAGE_TOL * target:
    return None
  target = min(target, total)
  take = np.zeros(len(probs))
  if target <= 0:
    return 0.0, take
  # The first pair whose running mass reaches the target, up to rounding in the sum.
  last = min(int(np.searchsorted(cum, target * (1 - 1e-12))), len(cum) - 1)
  before = float(cum[last - 1]) if last > 0 else 0.0
  frac = min(1.0, max(0.0, (target - before) / float(probs[order[last]])))
  take[order[:last]] = 1.0
  take[order[last]] = frac
  return last + frac, take


def oracle_list_report(posteriors: Sequence[dict], truths: Sequence[tuple] | None = None, level: float = 0.9,
                       k: int = 5) -> dict:
  """The shortest lists that hold the next move at a rate, and the best coverage of k rows.

  One look is one decision point (one posterior from ``next_move_posterior``
  or any other with the same keys).  A set-valued predictor gives each look a
  set of continuations (possibly randomised); its coverage is the mean over
  the looks of P(next move in the set).  Why: this bounds what a suggestion
  list with the same information can do -- no list of that mean length holds
  the next move more often, and no k-row list covers more than
  ``capped_coverage`` in expectation.

  Args:
    posteriors: per look, ``{continuation: probability}`` summing to 1.
    truths: per look, the actual next move (same tuple convention), or None.
    level: the coverage wanted, in (0, 1].
    k: the most rows a list may have, >= 1.

  Returns:
    ``n_looks``, ``level``, ``k``;
    ``smallest_mean_length``: the smallest mean set size reaching coverage
    ``level`` (greedy over all (look, continuation) pairs by descending
    probability, the last pair fractional: exact);
    ``smallest_mean_length_capped``: the same with at most k rows per look
    (None when even the top k of every look cannot reach ``level``);
    ``capped_coverage``: mean over looks of the top-k posterior mass;
    ``top1_coverage``: the same for k = 1.
    With ``truths`` also: ``empirical_topk_coverage`` (share of looks whose
    truth is in the k most probable continuations, ties in tuple order),
    ``empirical_level_coverage`` and ``empirical_level_coverage_capped`` (the
    realised coverage of the two level sets, the fractional pair counted by
    its inclusion probability) and ``unsupported_truths`` (truths of zero
    posterior probability: a wrong posterior, never bad luck).
  """
  if not 0 < level <= 1:
    raise ValueError(f"level must be in (0, 1], got {level}")
  if k < 1:
    raise ValueError(f"k must be >= 1, got {k}")
  n = len(posteriors)
  if n == 0:
    raise ValueError("no looks")
  if truths is not None and len(truths) != n:
    raise ValueError(f"{len(truths)} truths for {n} looks")
  look, keys, probs, rank = [], [], [], []
  top_k, top_1 = np.zeros(n), np.zeros(n)
  for i, post in enumerate(posteriors):
    items = sorted(((tuple(c), float(p)) for c, p in post.items() if p > 0), key=lambda kv: (-kv[1], kv[0]))
    mass = sum(p for _, p in items)
    if abs(mass - 1.0) > _COVERAGE_TOL:
      raise ValueError(f"posterior of look {i} sums to {mass}, not 1")
    top_k[i] = sum(p for _, p in items[:k])
    top_1[i] = items[0][1]
    look += [i] * len(items)
    keys += [c for c, _ in items]
    probs += [p for _, p in items]
    rank += list(range(len(items)))
  probs_arr, rank_arr = np.asarray(probs), np.asarray(rank)
  target = level * n
  free = _greedy_rows(probs_arr, target)
  capped_pool = np.nonzero(rank_arr < k)[0]
  capped = _greedy_rows(probs_arr[capped_pool], target)
  out = {
      "n_looks": n,
      "level": float(level),
      "k": int(k),
      "smallest_mean_length": free[0] / n,
      "smallest_mean_length_capped": None if capped is None else capped[0] / n,
      "capped_coverage": float(top_k.mean()),
      "top1_coverage": float(top_1.mean()),
  }
  if truths is not None:
    take_capped = np.zeros(len(probs))
    if capped is not None:
      take_capped[capped_pool] = capped[1]
    where = {(i, c): j for j, (i, c) in enumerate(zip(look, keys))}
    hits = np.zeros((3, n))
    unsupported = 0
    for i, truth in enumerate(truths):
      j = where.get((i, tuple(truth)))
      if j is None:
        unsupported += 1
        continue
      hits[:, i] = (rank_arr[j] < k, free[1][j], take_capped[j])
    out.update(empirical_topk_coverage=float(hits[0].mean()), empirical_level_coverage=float(hits[1].mean()),
               empirical_level_coverage_capped=None if capped is None else float(hits[2].mean()),
               unsupported_truths=unsupported)
  return out
