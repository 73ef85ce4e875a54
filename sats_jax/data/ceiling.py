"""Bayes ceilings of the future-action accuracy under the stochastic sequence generator.

What: the best held-out "future-action accuracy" (``sats_jax.model.evaluate``:
argmax action at each future step vs the truth, pooled over the valid future
steps of every window ``t in [c, T-1]`` of every episode) that ANY predictor
with a given information set can reach on the generator of
``sats_jax.data.sequences``.  Why: run lengths are ``max(1, round(N(10, 2)))``
per instance, so the step where a run ends is uncertain and no predictor is
100 % right; a target such as issue #4's 95 % only makes sense below the
ceiling.

How (exact, no Monte Carlo in the numbers): for each sequence type every
combination of its random run lengths is enumerated with its probability --
the rounded-normal pmf with the ``max(1, .)`` clamp, times the sampler's own
rails test ``sequences._inside``, renormalised.  ``sample_instance`` redraws
ALL lengths until ``_inside`` accepts, so what it returns is exactly the
product prior conditioned on acceptance.  The rejection couples the lengths
(for ``GRFLD`` the L run may not pass the R run by more than 6 steps: 1.2 % of
draws are redrawn), so the past changes the future's law; the enumeration
handles that exactly (on gm it moves the upper bound by +0.0003 only).  The
support is mu +- 6 sigma and vectors below 1e-12 are skipped: 1e-8 of the
mass, reported as ``dropped``.  Types are equally likely
(the datasets have the same number of instances per type).  Then for every
episode (combination) and every window ``t`` the future actions
``a[t .. t+L-1]`` (with validity ``t + j <= T - 1``) are grouped by the
information key of each predictor below; the Bayes rule predicts, per key and
step, the action with the largest probability mass among VALID continuations
(padding steps are never scored, so their mass must not vote), and the
expected accuracy is ``sum_keys,j max_a W / sum_keys,j,a W``: the ratio of
expected hits to expected valid steps, i.e. the large-sample limit of the
pooled metric with exactly ``evaluate``'s weighting.

Information sets (``ORACLES``), each a function of the type and the past:

* ``type_past``: the sequence type and the whole past ``a[0 .. t-1]`` (hence the
  index of the current subsequence, the steps it has run and every earlier
  run's length).  A model's inputs (the c frames and actions) are functions of
  the type, the past and nuisances (tau, look, yaw) drawn independently of the
  remaining lengths, so this rule's accuracy is an UPPER bound for every model.
* ``type_last_c``: the type and only the last ``c`` actions.
* ``perception``: what perfect perception of the ``c`` observed frames plus the
  last ``c`` actions gives: background, built state (the builder slot), the
  carriage's grid position after ``a[t-1]``, the object's rotation (P/N); not
  the type.  Optimistic about perception, honest about intent.
* ``background_last_c``: the background and the last ``c`` actions, both surely
  available to the network: an ACHIEVABLE accuracy, a LOWER bound of the
  ceiling of a model that sees the frames and the actions.

The three "last c" sets take ``memory`` (default c) past actions instead: at a
window ``t < memory`` the predictor sees all ``t`` of them, as a warm-started
network fed the whole episode so far does.  The windows scored stay those of
``context`` (``t >= c``), so every memory is measured on the same metric as
the c-frame network: how much a longer input would buy.

``persistence`` (predict ``a[t-1]`` at every step) is a plain baseline, not a
Bayes rule.  ``score`` applies the Bayes rules to concrete instances (the
dataset's own, or fresh draws from ``sample_instance``) with the same window
weighting, which checks the enumeration against the real sampler.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable, Sequence

import numpy as np

from sats_jax import actions as A
from sats_jax.data import sequences as Q

ORACLES = ("type_past", "type_last_c", "perception", "background_last_c")
BASELINE = "persistence"
NUM_ACTIONS = A.NUM_ACTIONS
_MOVE_DX = np.zeros(NUM_ACTIONS, np.int64)
_MOVE_DZ = np.zeros(NUM_ACTIONS, np.int64)
for _c, (_dx, _dz) in Q._MOVES.items():  # pylint: disable=protected-access
  _MOVE_DX[A.ACTION_INDEX[_c]], _MOVE_DZ[A.ACTION_INDEX[_c]] = _dx, _dz
_ROT = np.zeros(NUM_ACTIONS, np.int64)
_ROT[A.ACTION_INDEX["P"]], _ROT[A.ACTION_INDEX["N"]] = 1, -1


# --- the length law --------------------------------------------------------------------

def _phi(x: float) -> float:
  return 0.5 * math.erfc(-x / math.sqrt(2.0))


def length_pmf(mu: float, sigma: float, width: float = 6.0) -> tuple[np.ndarray, np.ndarray, float]:
  """The law of ``max(1, int(round(rng.normal(mu, sigma))))``, as ``sample_instance`` draws a run.

  Args:
    mu, sigma: the normal's parameters.
    width: the support kept is ``[max(1, floor(mu - width sigma)), ceil(mu + width sigma)]``.

  Returns:
    ``(support int64 [n], pmf float64 [n], dropped)``: the pmf renormalised
    over the support, and the probability mass outside it (before renormalising).
  """
  lo = max(1, int(math.floor(mu - width * sigma)))
  hi = max(lo, int(math.ceil(mu + width * sigma)))
  support = np.arange(lo, hi + 1, dtype=np.int64)
  # round() is round-half-even; the halves have probability zero.
  cdf = lambda x: _phi((x - mu) / sigma)
  pmf = np.array([cdf(n + 0.5) - (cdf(n - 0.5) if n > 1 else 0.0) for n in support])
  total = float(pmf.sum())
  return support, pmf / total, max(0.0, 1.0 - total)


@dataclasses.dataclass(frozen=True)
class LengthLaw:
  """All run-length vectors of one type and their probabilities under ``sample_instance``."""
  lengths: np.ndarray       # [K, R] int64, one column per subsequence (G/D/P/N columns are 1)
  prob: np.ndarray          # [K] float64, sums to 1 (rejected vectors removed)
  accept: float             # prior probability that a draw passes the rails test (1 for fixed lengths)
  dropped: float            # prior mass lost to the truncated support and the floor


def length_law(seq: Q.SequenceType, width: float = 6.0, floor: float = 1e-12, start=Q.START,
               limits=Q.LIMITS) -> LengthLaw:
  """The exact law of ``sample_instance(seq, .)``'s run lengths (rejection included).

  ``sample_instance`` draws every random run independently and redraws the
  whole vector while ``sequences._inside`` rejects it, so the accepted vector
  is the product prior conditioned on acceptance: this enumerates the product
  and applies the sampler's own ``_inside`` to each vector.

  Args:
    seq: the type.
    width: support half-width in sigmas (``length_pmf``).
    floor: length vectors of prior probability below this are dropped (their
      mass is reported in ``dropped``): they cost time, not accuracy.
    start, limits: as ``sample_instance``'s defaults (what ``plan_instances`` uses).

  Returns:
    The ``LengthLaw``.
  """
  letters = seq.letters
  if seq.lengths is not None:
    return LengthLaw(np.asarray([seq.lengths], np.int64), np.ones(1), 1.0, 0.0)
  free = [i for i, c in enumerate(letters) if c not in Q.SINGLE]
  support, pmf, dropped_one = length_pmf(seq.mu, seq.sigma, width)
  grids = np.meshgrid(*([np.arange(len(support))] * len(free)), indexing="ij")
  idx = np.stack([g.ravel() for g in grids], axis=1) if free else np.zeros((1, 0), np.int64)
  lengths = np.ones((len(idx), len(letters)), np.int64)
  lengths[:, free] = support[idx]
  prob = np.prod(pmf[idx], axis=1) if free else np.ones(1)
  keep = prob >= floor
  dropped_floor = float(prob[~keep].sum())
  lengths, prob = lengths[keep], prob[keep]
  ok = np.array([Q._inside(letters, row.tolist(), start, limits)  # pylint: disable=protected-access
                 for row in lengths], bool)
  accept = float(prob[ok].sum() / prob.sum())
  if accept <= 0:
    raise ValueError(f"sequence type {seq.name} cannot be drawn inside the rails")
  dropped = 1.0 - (1.0 - dropped_one) ** len(free) + dropped_floor
  return LengthLaw(lengths[ok], prob[ok] / prob[ok].sum(), accept, dropped)


def instance_lengths(actions: np.ndarray, subseq_start: np.ndarray) -> np.ndarray:
  """Run lengths [n_sub] of one instance from ``sample_instance``'s ``(actions, ., subseq_start)``."""
  starts = np.asarray(subseq_start, np.int64)
  return np.diff(np.append(starts, len(actions)))


# --- windows and their information keys -----------------------------------------------

@dataclasses.dataclass
class _Layout:
  """Episodes of one type (one per length vector) on a padded time axis."""
  acts: np.ndarray     # [K, Tmax + L] int64, -1 past the end
  T: np.ndarray        # [K]
  run: np.ndarray      # [K, Tmax] index of the subsequence of each step
  lengths: np.ndarray  # [K, R]
  pos_x: np.ndarray    # [K, Tmax + 1] carriage grid position after t actions
  pos_z: np.ndarray
  rot: np.ndarray      # [K, Tmax + 1] quarter turns after t actions, mod 4


def _layout(seq: Q.SequenceType, lengths: np.ndarray, future: int) -> _Layout:
  lengths = np.asarray(lengths, np.int64).reshape(-1, len(seq.letters))
  if np.any(lengths < 1):
    raise ValueError("run lengths must be >= 1")
  T = lengths.sum(1)
  t_max = int(T.max())
  ends = np.cumsum(lengths, 1)                                                   # [K, R]
  steps = np.arange(t_max)
  run = (steps[None, :, None] >= ends[:, None, :]).sum(-1)                       # [K, Tmax]
  letter_idx = np.array([A.ACTION_INDEX[c] for c in seq.letters] + [-1], np.int64)
  acts = np.full((len(lengths), t_max + future), -1, np.int64)
  acts[:, :t_max] = letter_idx[np.minimum(run, len(seq.letters))]
  safe = np.maximum(acts[:, :t_max], 0)
  inside = acts[:, :t_max] >= 0
  zero = np.zeros((len(lengths), 1), np.int64)
  cum = lambda table: np.concatenate([zero, np.cumsum(table[safe] * inside, 1)], 1)
  return _Layout(acts, T, run, lengths, cum(_MOVE_DX), cum(_MOVE_DZ), np.mod(cum(_ROT), 4))


def _check_sizes(context: int, future: int, n_types: int, seq: Q.SequenceType, lay: _Layout, memory: int):
  if not 1 <= context <= 10:
    raise ValueError(f"context must be in [1, 10] (3 bits per action in the keys), got {context}")
  if not context <= memory <= 255:
    raise ValueError(f"memory must be in [context = {context}, 255] past actions, got {memory}")
  if not 1 <= future <= 32:
    raise ValueError(f"future must be in [1, 32], got {future}")
  if n_types > 63 or len(seq.letters) > 8 or lay.lengths.max() > 63 or lay.T.max() > 255:
    raise ValueError("type library too large for the 64-bit keys")
  if np.abs(lay.pos_x).max() > 63 or np.abs(lay.pos_z).max() > 63:
    raise ValueError("carriage position out of the key's range")


class Pasts:
  """Dense ids (< 2**30, in first-seen order) of the past-action windows longer than c, for the keys' code field.

  One instance per ``Ceiling``: ``score`` reuses it, so a window the rules saw gets the id they were built with,
  and one they never saw a new id no rule holds (an unseen key).
  """

  def __init__(self):
    self.ids: dict[bytes, int] = {}

  def code(self, past: np.ndarray) -> np.ndarray:
    """int64 [n] ids of the rows of ``past`` ([n, m] action indices, -1 before the episode's start)."""
    words = []
    for lo in range(0, past.shape[1], 15):                              # 4 bits an action, 15 a word
      word = np.zeros(len(past), np.int64)
      for i, col in enumerate(range(lo, min(lo + 15, past.shape[1]))):
        word |= (past[:, col] + 1) << (4 * i)
      words.append(word)
    uniq, inverse = np.unique(np.stack(words, 1), axis=0, return_inverse=True)
    ids = np.array([self.ids.setdefault(row.tobytes(), len(self.ids)) for row in uniq], np.int64)
    if len(self.ids) >= 1 << 30:
      raise ValueError("more than 2**30 distinct past windows: too many for the keys' 30-bit code")
    return ids[inverse.reshape(-1)]


def _keys(seq: Q.SequenceType, type_id: int, lay: _Layout, rows: np.ndarray, t: int, context: int,
          memory: int | None = None, pasts: Pasts | None = None) -> dict:
  """The information key of every predictor for windows ``(rows, t)`` (int64 [n] each).

  ``memory`` (> c, with ``pasts``): the "last c" sets see that many past actions, all of them before it.
  """
  if memory is None or memory == context:
    past = lay.acts[rows, t - context:t]
    code = np.zeros(len(rows), np.int64)
    for i in range(context):
      code |= past[:, i] << (3 * i)                                     # last c actions: 30 bits
  else:
    past = np.full((len(rows), memory), -1, np.int64)
    seen = min(t, memory)
    past[:, memory - seen:] = lay.acts[rows, t - seen:t]
    code = pasts.code(past)                                             # a dense id: 30 bits
  bg = np.int64(0 if seq.background == "a" else 1)
  k = lay.run[rows, t - 1]                                               # current subsequence
  done = np.where(np.arange(lay.lengths.shape[1])[None, :] < k[:, None], lay.lengths[rows], 0)
  prefix = np.zeros(len(rows), np.int64)
  for i in range(min(done.shape[1], 6)):                                 # at most 6 runs precede a[t-1]'s
    prefix |= done[:, i] << (6 * i)                                      # completed runs' lengths: 36 bits
  perception = (code | (bg << 30) | (np.int64(seq.slot + 1) << 31) | (lay.rot[rows, t] << 37)
                | ((lay.pos_x[rows, t] + 64) << 39) | ((lay.pos_z[rows, t] + 64) << 46))
  return {
      # (type, t, completed lengths) is the whole past: the current run is the next one, e = t - their sum.
      "type_past": (np.int64(type_id) << 44) | (np.int64(t) << 36) | prefix,
      "type_last_c": code | (np.int64(type_id) << 30),
      "perception": perception,
      "background_last_c": code | (bg << 30),
  }


# --- aggregation -------------------------------------------------------------------------

@dataclasses.dataclass
class Rule:
  """A Bayes rule as a table: (key << 5 | step) sorted -> predicted action."""
  group: np.ndarray    # int64 [G] sorted
  action: np.ndarray   # int8 [G]

  def predict(self, keys: np.ndarray, future: int) -> np.ndarray:
    """[n, L] predicted actions for information keys [n]; -1 where the table has no entry."""
    g = (keys[:, None] << 5) | np.arange(future)[None, :]
    if not len(self.group):
      return np.full(g.shape, -1, np.int64)
    pos = np.minimum(np.searchsorted(self.group, g), len(self.group) - 1)
    found = self.group[pos] == g
    return np.where(found, self.action[pos], -1)


def _sparse(keys: np.ndarray, fut: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """(key << 8 | j << 3 | a, summed weight) over valid future steps, unique entries, sorted."""
  if len(keys) and keys.max() >= 1 << 55:
    raise ValueError("information key wider than 55 bits")
  n_steps = fut.shape[1]
  uk, inv = np.unique(keys, return_inverse=True)          # sort the [n] keys, not the [n, L] entries
  valid = fut >= 0
  cell = (inv[:, None] * n_steps + np.arange(n_steps)[None, :]) * NUM_ACTIONS + np.maximum(fut, 0)
  w = np.broadcast_to(weight[:, None], fut.shape)
  dense = np.bincount(cell[valid], weights=w[valid], minlength=len(uk) * n_steps * NUM_ACTIONS)
  nz = np.nonzero(dense)[0]
  u, ja = np.divmod(nz, n_steps * NUM_ACTIONS)
  j, a = np.divmod(ja, NUM_ACTIONS)
  return (uk[u] << 8) | (j << 3) | a, dense[nz]


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
  if not parts:
    return np.zeros(0, np.int64), np.zeros(0)
  comp = np.concatenate([p[0] for p in parts])
  w = np.concatenate([p[1] for p in parts])
  uc, inv = np.unique(comp, return_inverse=True)
  return uc, np.bincount(inv, weights=w, minlength=len(uc))


def _finalize(comp: np.ndarray, w: np.ndarray, future: int):
  """Sparse (key, j, a) masses -> (hits [L], valid [L], Rule): the argmax per (key, j)."""
  hits, valid = np.zeros(future), np.zeros(future)
  if not len(comp):
    return hits, valid, Rule(np.zeros(0, np.int64), np.zeros(0, np.int8))
  group = comp >> 3
  j = group & 31
  order = np.lexsort((-w, group))                  # per group, the heaviest action first
  g_sorted = group[order]
  first = np.ones(len(order), bool)
  first[1:] = g_sorted[1:] != g_sorted[:-1]
  best = order[first]
  np.add.at(hits, j[best], w[best])
  np.add.at(valid, j, w)
  return hits, valid, Rule(group[best], (comp[best] & 7).astype(np.int8))


@dataclasses.dataclass
class Ceiling:
  """The expected accuracies of the Bayes rules (and the baseline) over the generator."""
  context: int
  future: int
  hits: dict            # oracle -> [L] expected hits per episode, by future step
  valid: np.ndarray     # [L] expected valid future steps per episode, by step
  windows: float        # expected windows per episode
  rules: dict           # oracle -> Rule
  type_names: tuple
  dropped: float        # worst per-type prior mass outside the enumerated support
  accept: dict          # type -> prior acceptance probability of the rails test
  combinations: int     # length vectors enumerated
  laws: dict            # type -> LengthLaw
  memory: int = 0       # past actions the "last c" rules saw (0: c)
  pasts: Pasts | None = None   # their windows' ids (memory > c)

  def accuracy(self, oracle: str) -> float:
    return float(self.hits[oracle].sum() / self.valid.sum())

  def per_step(self, oracle: str) -> list:
    return [float(h / v) if v > 0 else None for h, v in zip(self.hits[oracle], self.valid)]


def compute(types: Sequence[Q.SequenceType], context: int = 10, future: int = 20,
            width: float = 6.0, floor: float = 1e-12, memory: int | None = None) -> Ceiling:
  """The exact expected accuracy of each Bayes rule in ``ORACLES`` on a type library.

  Args:
    types: the library (``sequences.SEQUENCE_TYPES[dataset]``); equally likely.
    context, future: c and L of the windows.
    memory: past actions the "last c" rules see (default c; more: all of them at ``t < memory``).
    width: the enumerated run-length support, in sigmas around mu.
    floor: the smallest prior probability of a length vector kept (``length_law``).

  Returns:
    A ``Ceiling``.
  """
  types = tuple(types)
  memory = context if memory is None else memory
  pasts = Pasts()
  hits = {o: np.zeros(future) for o in ORACLES + (BASELINE,)}
  valid = np.zeros(future)
  windows = 0.0
  parts: dict[str, list] = {o: [] for o in ORACLES}
  past_rules = []
  accept, laws, dropped, combos = {}, {}, 0.0, 0
  for type_id, seq in enumerate(types):
    law = laws[seq.name] = length_law(seq, width, floor)
    accept[seq.name], dropped, combos = law.accept, max(dropped, law.dropped), combos + len(law.prob)
    lay = _layout(seq, law.lengths, future)
    _check_sizes(context, future, len(types), seq, lay, memory)
    weight = law.prob / len(types)
    windows += float(np.sum(weight * np.maximum(lay.T - context, 0)))
    per_type = []
    for t in range(context, int(lay.T.max())):
      rows = np.nonzero(lay.T > t)[0]
      fut = lay.acts[rows, t:t + future]
      w = weight[rows]
      valid += (w[:, None] * (fut >= 0)).sum(0)
      hits[BASELINE] += (w[:, None] * (fut == lay.acts[rows, t - 1][:, None])).sum(0)
      keys = _keys(seq, type_id, lay, rows, t, context, memory, pasts)
      # type_past keys hold (type, t): each (type, t) block is final on its own.
      h, _, rule = _finalize(*_sparse(keys["type_past"], fut, w), future)
      hits["type_past"] += h
      past_rules.append(rule)
      per_type.append(_sparse(keys["type_last_c"], fut, w))
      for o in ("perception", "background_last_c"):
        parts[o].append(_sparse(keys[o], fut, w))
    parts["type_last_c"].append(_merge(per_type))
    for o in ("perception", "background_last_c"):
      parts[o] = [_merge(parts[o])]                                    # keep memory flat
  rules = {"type_past": Rule(np.concatenate([r.group for r in past_rules]),
                             np.concatenate([r.action for r in past_rules]))}
  order = np.argsort(rules["type_past"].group, kind="stable")
  rules["type_past"] = Rule(rules["type_past"].group[order], rules["type_past"].action[order])
  for o in ("type_last_c", "perception", "background_last_c"):
    hits[o], v, rules[o] = _finalize(*_merge(parts[o]), future)
    assert np.allclose(v, valid), (o, v, valid)
  return Ceiling(context, future, hits, valid, windows, rules, tuple(t.name for t in types), dropped, accept,
                 combos, laws, memory, pasts)


# --- scoring concrete instances ------------------------------------------------------------

@dataclasses.dataclass
class Score:
  """Realised accuracies of the rules on concrete episodes (evaluate's weighting)."""
  hits: dict              # oracle -> [L] hits by future step
  valid: np.ndarray       # [L] valid future steps by step
  episode_hits: dict      # oracle -> [E] hits per episode
  episode_valid: np.ndarray   # [E]
  windows: int
  episodes: int
  unseen: dict            # oracle -> valid steps whose key the rule never saw (scored as misses)

  def accuracy(self, oracle: str) -> float:
    return float(self.hits[oracle].sum() / max(self.valid.sum(), 1))

  def stderr(self, oracle: str) -> float:
    """Standard error of the pooled accuracy (ratio estimator over independent episodes)."""
    h, v = self.episode_hits[oracle], self.episode_valid
    if len(v) < 2 or v.sum() == 0:
      return float("nan")
    r = h.sum() / v.sum()
    return float(np.sqrt(np.sum((h - r * v) ** 2) * len(v) / (len(v) - 1)) / v.sum())

  def per_step(self, oracle: str) -> list:
    return [float(h / v) if v > 0 else None for h, v in zip(self.hits[oracle], self.valid)]


def score(ceiling: Ceiling, types: Sequence[Q.SequenceType], episodes: Iterable[tuple[str, np.ndarray]]) -> Score:
  """Applies the Bayes rules of ``ceiling`` (and persistence) to concrete episodes.

  Every window ``t in [c, T-1]`` of every episode counts, and each of its valid
  future steps counts once, as in ``sats_jax.model.evaluate``.

  Args:
    ceiling: from ``compute`` on the same ``types``.
    types: the library ``ceiling`` was computed on.
    episodes: ``(type name, run lengths [n_sub])`` per episode.

  Returns:
    A ``Score``.
  """
  c, L = ceiling.context, ceiling.future
  index = {t.name: i for i, t in enumerate(types)}
  by_type: dict[str, list] = {}
  for e, (name, lengths) in enumerate(episodes):
    by_type.setdefault(name, []).append((e, np.asarray(lengths, np.int64)))
  n_ep = sum(len(v) for v in by_type.values())
  names = ORACLES + (BASELINE,)
  hits = {o: np.zeros(L) for o in names}
  ep_hits = {o: np.zeros(n_ep) for o in names}
  unseen = {o: 0 for o in ORACLES}
  valid, ep_valid, windows = np.zeros(L), np.zeros(n_ep), 0
  for name, items in by_type.items():
    seq = types[index[name]]
    ids = np.array([e for e, _ in items])
    lay = _layout(seq, np.stack([x for _, x in items]), L)
    windows += int(np.maximum(lay.T - c, 0).sum())
    for t in range(c, int(lay.T.max())):
      rows = np.nonzero(lay.T > t)[0]
      fut = lay.acts[rows, t:t + L]
      ok = fut >= 0
      valid += ok.sum(0)
      np.add.at(ep_valid, ids[rows], ok.sum(1))
      keys = _keys(seq, index[name], lay, rows, t, c, ceiling.memory or c, ceiling.pasts)
      preds = {o: ceiling.rules[o].predict(keys[o], L) for o in ORACLES}
      preds[BASELINE] = np.broadcast_to(lay.acts[rows, t - 1][:, None], fut.shape)
      for o, pred in preds.items():
        hit = ok & (pred == fut)
        hits[o] += hit.sum(0)
        np.add.at(ep_hits[o], ids[rows], hit.sum(1))
        if o in unseen:
          unseen[o] += int((ok & (pred < 0)).sum())
  return Score(hits, valid, ep_hits, ep_valid, windows, n_ep, unseen)


def law_check(law: LengthLaw, samples: np.ndarray, min_expected: float = 5.0) -> float:
  """Largest |z| of the sampler's run-length histogram against ``law``'s marginals.

  Args:
    law: ``length_law(seq)``.
    samples: [M, R] run lengths drawn by ``sample_instance(seq, .)``.
    min_expected: cells with fewer expected draws are pooled into one tail
      cell per run (a lone draw in a 1e-5 cell is no evidence).

  Returns:
    ``max |p_emp - p| / sqrt(p (1 - p) / M)`` over every (run, length) cell,
    and each run's pooled tail cell, with ``M p >= min_expected`` and ``p < 1``;
    ``inf`` if a sample falls where ``law`` has no mass (beyond ``floor`` or
    the support: ~1e-8 per draw).
  """
  samples = np.asarray(samples, np.int64)
  m = len(samples)
  worst = 0.0
  for r in range(law.lengths.shape[1]):
    values = np.union1d(law.lengths[:, r], samples[:, r])
    p = np.array([law.prob[law.lengths[:, r] == v].sum() for v in values])
    emp = np.array([np.mean(samples[:, r] == v) for v in values])
    if np.any((p == 0) & (emp > 0)):
      return float("inf")
    rare = m * p < min_expected
    p = np.append(p[~rare], p[rare].sum())
    emp = np.append(emp[~rare], emp[rare].sum())
    inner = (m * p >= min_expected) & (p < 1 - 1e-12)
    if inner.any():
      z = np.abs(emp[inner] - p[inner]) / np.sqrt(p[inner] * (1 - p[inner]) / m)
      worst = max(worst, float(z.max()))
  return worst
