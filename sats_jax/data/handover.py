"""The hand-over ceiling: the CAR of an operator who hands over exactly the steps the generator makes likely.

What: the command automation rate (CAR) and the wrong autonomous commands per
100 commands of an operator who, before each manual command, hands the robot
the most probable next steps for as long as their TRUE probability under the
stochastic generator of ``sats_jax.data.sequences`` is at least theta.  Why:
the ``trusting`` operator (``assist.operators.trust``) hands over n*(theta)
steps of a row, the largest m whose calibrated P(first m actions right) >=
theta; with a perfect model and a perfect calibration its shown numbers
would be these true probabilities, so this is the CAR (and the error rate)
that no model of our kind can beat at that theta -- the hand-over analogue of
``ceiling``'s accuracy upper bound.

The decision rule, at each decision point of a task (the first
``min_context`` actions done by hand, no correction pending, the previous
hand-over finished): for every m the most probable next-m-action sequence
and its probability p_m (a sequence that ends with the task's drop D counts
for every longer m); n* = the largest m <= ``horizon`` (the model's L rows)
with p_m >= theta.  The operator hands over that sequence's n* actions when
n* >= ``match_steps`` or the sequence reaches D (``trust``'s "or the whole
row"); the longest wins, then the more probable, then the first in action
order (ties only happen for theta <= 1/2).  Otherwise it issues its plan's
next action by hand.  The operator does not know its plan's length: only D
ends a task.

The accounting mirrors ``assist.mission`` and ``operators.Intent``: every
handed-over action is an autonomous command; one that is not the plan's next
action (``Intent.executed``'s plan head: the pending undo, if any, else the
plan's next) is WRONG and pushes its inverse onto the plan, a manual undo
command issued by hand after the hand-over; the handed-over actions after a
wrong one still run and are compared the same way (an action equal to the
pending undo pops it and is not wrong).  CAR = E[autonomous] / E[autonomous +
manual], wrong per 100 = 100 E[wrong] / E[commands]: ratios of expectations
per task, the limit of a long mission of i.i.d. tasks.  Every wrong action is
undone: the mission skips the undo only of a no-op, and none can be handed
over here (G only as a task's certain first action, D only as a hand-over's
last, P/N only on rotating scenes; a move clamped at a rail end is not a
no-op in the simulated worlds).

Information sets (``INFORMATION``), the posterior's conditioning:

* ``type_past`` (default): the sequence type and the task's whole past -- the
  information of ``ceiling``'s upper bound (0.838 future-action accuracy on
  gm).  A model sees frames and past actions, functions of the type, the past
  and nuisances independent of the remaining run lengths, so its numbers
  cannot be more certain than these.
* ``scene_past``: what perfect perception of every frame since the task
  started gives -- the background, the builder slot and the whole past -- but
  not the type: junctions stay uncertain.  Tighter, and still above any model
  that sees frames and actions.

After a wrong hand-over the posterior conditions on the intended plan's past
(the undone actions are not part of it) and on what the correction revealed:
the plan's action at the first wrong step was not the handed-over one (an
ideal observer of the executed history sees the undo).  Without that, an
operator at the same state would hand over the same wrong step forever.
Undo commands are never handed over (``trust`` accepts nothing while
correcting).

How (exact, no Monte Carlo): a type's run lengths are independent
rounded normals (``ceiling.length_pmf``, support mu +- ``width`` sigma, its
``dropped`` mass reported) conditioned on the sampler's rails test
(``sequences._inside``: the carriage inside its reach after every run).  The
test depends on the past only through the carriage position, so the law of
the rest of a task given its past is that of a Markov chain over (run index,
position where the run started, steps done in it, bounds on its length),
with ``A_j(pos)`` = P(runs j.. pass the test | run j starts at pos) by
backward recursion.  A knowledge state is the set of such hypotheses (one per
type still possible); the value of a state (expected commands to the task's
end) is a recursion over states memoised by their key, and p_m's maximiser is
found by a depth-first walk over the prefixes of probability >= theta (at
most 1/theta of them per depth).  Exact up to the support truncation and
floating point.

The same chain gives the next move's reference (``next_move_posterior``):
the exact posterior over a task's next m actions given either information
set, and ``oracle_list_report``: the smallest mean length of a suggestion
list (a set of continuations per decision point) that holds the next move at
a given rate, and the best coverage of a k-row list -- what a list with that
information can reach at best.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Sequence

import numpy as np

from sats_jax import actions as A
from sats_jax.data import ceiling as CL
from sats_jax.data import sequences as Q

INFORMATION = ("type_past", "scene_past")
DESCRIPTION = {
    "type_past": "sequence type + the task's whole past (ceiling's upper-bound oracle)",
    "scene_past": "background, builder slot + the task's whole past (perfect perception of every frame; no type)",
}
MODEL_HORIZON = 20                 # L: a row of the model holds at most 20 future actions
STEP = 0.025                       # sequences._inside's step on the action grid
SLACK = 1e-12                      # p >= theta - SLACK: a certain step (p = 1 up to rounding) passes theta = 1
# The mission's undo of a wrong action (operators.INVERSE; data may not import assist).
INVERSE = {A.ACTION_INDEX[a]: A.ACTION_INDEX[b] for a, b in
           (("F", "B"), ("B", "F"), ("L", "R"), ("R", "L"), ("P", "N"), ("N", "P"), ("G", "D"), ("D", "G"))}
_DROP = A.ACTION_INDEX["D"]


@dataclasses.dataclass(frozen=True)
class _Run:
  """One subsequence of a type: its letter, its move on the grid and its length law."""
  action: int
  dx: int
  dz: int
  lmin: int              # the smallest length of the support
  pmf: tuple             # P(length = lmin + i); sums to 1


def _runs(seq: Q.SequenceType, width: float) -> tuple[tuple[_Run, ...], float]:
  """The runs of ``seq`` and the prior mass its truncated supports drop."""
  out, kept = [], 1.0
  for i, letter in enumerate(seq.letters):
    dx, dz = Q._MOVES.get(letter, (0, 0))  # pylint: disable=protected-access
    if seq.lengths is not None or letter in Q.SINGLE:
      n = int(seq.lengths[i]) if seq.lengths is not None else 1
      out.append(_Run(A.ACTION_INDEX[letter], dx, dz, n, (1.0,)))
      continue
    support, pmf, dropped = CL.length_pmf(seq.mu, seq.sigma, width)
    kept *= 1.0 - dropped
    out.append(_Run(A.ACTION_INDEX[letter], dx, dz, int(support[0]), tuple(float(p) for p in pmf)))
  if any(a.action == b.action for a, b in zip(out, out[1:])):
    raise ValueError(f"type {seq.name}: two adjacent runs of one letter would be one run")
  return tuple(out), 1.0 - kept


def _box(start=Q.START, limits=Q.LIMITS) -> tuple[int, int, int, int]:
  """The rails on the action grid: inclusive (x_lo, x_hi, z_lo, z_hi) in steps from ``start``."""
  (xl, xh), (zl, zh) = limits
  lo = lambda v, s: math.ceil((v - 1e-9 - s) / STEP - 1e-6)
  hi = lambda v, s: math.floor((v + 1e-9 - s) / STEP + 1e-6)
  return lo(xl, start[0]), hi(xh, start[0]), lo(zl, start[1]), hi(zh, start[1])


def _classes(types: Sequence[Q.SequenceType], information: str) -> list[tuple[int, ...]]:
  """Type indices grouped by what the information set observes of the type."""
  if information == "type_past":
    return [(i,) for i in range(len(types))]
  groups: dict[tuple, list] = {}
  for i, t in enumerate(types):
    groups.setdefault((t.background, t.slot), []).append(i)
  return [tuple(g) for g in groups.values()]


class _Chain:
  """The generator's law of a task's rest given its past, for one library and information set.

  A state is ``(k, e, pos, hyps)``: the current run index k, e steps of it
  done (0 only before the task's first action), the grid position ``pos``
  where it started, and ``hyps`` = sorted ``(type, lo, hi)``: the types still
  possible and the bounds known on run k's length.  The weight of a
  hypothesis is P(the rest | type, state) / P(type's rails test), the types'
  common factors (uniform prior, earlier runs) dropped: they cancel because
  the types of a class share the laws of the runs they have in common
  (checked).  Everything here is independent of theta and memoised.
  """

  def __init__(self, types: Sequence[Q.SequenceType], information: str, width: float):
    if information not in INFORMATION:
      raise ValueError(f"unknown information set {information!r}; choose one of {', '.join(INFORMATION)}")
    self.types = tuple(types)
    runs = [_runs(t, width) for t in self.types]
    self.runs = tuple(r for r, _ in runs)
    self.dropped = max(d for _, d in runs)
    self.rails = tuple(t.lengths is None for t in self.types)   # sample_instance skips the test for builders
    self.box = _box()
    self.classes = _classes(self.types, information)
    for group in self.classes:
      for a in group:
        for b in group:
          ra, rb = self.runs[a], self.runs[b]
          for j in range(min(len(ra), len(rb))):
            if ra[j].action != rb[j].action:
              break
            if ra[j] != rb[j] or self.rails[a] != self.rails[b]:
              raise ValueError(f"{self.types[a].name} and {self.types[b].name} share a prefix with different "
                               "run laws: the information set cannot pool them")
    self._cum: dict = {}
    self._next: dict = {}
    self._excl: dict = {}
    self._outcomes: dict = {}
    self.accept = tuple(self.survive(t, 0, (0, 0)) for t in range(len(self.types)))
    if min(self.accept) <= 0:
      raise ValueError("a sequence type cannot be drawn inside the rails")

  def inside(self, t: int, pos: tuple[int, int]) -> bool:
    x_lo, x_hi, z_lo, z_hi = self.box
    return not self.rails[t] or (x_lo <= pos[0] <= x_hi and z_lo <= pos[1] <= z_hi)

  def cumulative(self, t: int, k: int, pos: tuple[int, int]) -> np.ndarray:
    """[n + 1] running sums of g(l) = pmf(l) inside(end) A_{k+1}(end) over run k's support, end = pos + l dir."""
    key = (t, k, pos)
    if key not in self._cum:
      run = self.runs[t][k]
      g = []
      for i, p in enumerate(run.pmf):
        n = run.lmin + i
        end = (pos[0] + n * run.dx, pos[1] + n * run.dz)
        g.append(p * self.survive(t, k + 1, end) if self.inside(t, end) else 0.0)
      self._cum[key] = np.concatenate([[0.0], np.cumsum(g)])
    return self._cum[key]

  def survive(self, t: int, k: int, pos: tuple[int, int]) -> float:
    """A_k(pos): P(runs k.. of type t pass the rails test | run k starts at pos)."""
    return 1.0 if k == len(self.runs[t]) else float(self.cumulative(t, k, pos)[-1])

  def mass(self, t: int, k: int, pos, lo: int, hi: int) -> float:
    """Sum of g(l) over l in [lo, hi] (run k of type t, started at pos)."""
    run, cum = self.runs[t][k], self.cumulative(t, k, pos)
    i, j = max(lo - run.lmin, 0), min(hi - run.lmin + 1, len(run.pmf))
    return float(cum[j] - cum[i]) if j > i else 0.0

  def start(self, group: tuple[int, ...]) -> tuple:
    """The state before a task's first action, for a class of types."""
    hyps = tuple(sorted((t, self.runs[t][0].lmin, self.runs[t][0].lmin + len(self.runs[t][0].pmf) - 1)
                        for t in group))
    return (0, 0, (0, 0), hyps)

  def predict(self, state: tuple) -> tuple:
    """((action, P(action | state), next state or None when it ends the task), ...)."""
    if state in self._next:
      return self._next[state]
    k, e, pos, hyps = state
    moves: dict[int, list] = {}            # action -> [mass, kind, hyps]
    total = 0.0
    for t, lo, hi in hyps:
      runs, w = self.runs[t], 1.0 / self.accept[t]
      run = runs[k]
      total += w * self.mass(t, k, pos, lo, hi)
      c_lo = max(lo, e + 1)
      m = w * self.mass(t, k, pos, c_lo, hi) if c_lo <= hi else 0.0
      if m > 0:
        entry = moves.setdefault(run.action, [0.0, "continue", []])
        assert entry[1] == "continue", "hypotheses of one state disagree on the current run"
        entry[0] += m
        entry[2].append((t, c_lo, hi))
      if e >= 1 and lo <= e <= hi and k + 1 < len(runs):
        m = w * self.mass(t, k, pos, e, e)
        if m > 0:
          nxt = runs[k + 1]
          entry = moves.setdefault(nxt.action, [0.0, "switch", []])
          assert entry[1] == "switch", "hypotheses of one state disagree on the current run"
          entry[0] += m
          entry[2].append((t, nxt.lmin, nxt.lmin + len(nxt.pmf) - 1))
    out = []
    for action in sorted(moves):
      m, kind, new = moves[action]
      if kind == "continue":
        nxt = (k, e + 1, pos, tuple(sorted(new)))
      else:
        run = self.runs[new[0][0]][k]
        nxt = (k + 1, 1, (pos[0] + e * run.dx, pos[1] + e * run.dz), tuple(sorted(new)))
      done = action == _DROP and all(nxt[0] == len(self.runs[t]) - 1 for t, _, _ in nxt[3])
      out.append((action, m / total, None if done else nxt))
    self._next[state] = tuple(out)
    return self._next[state]

  def exclude(self, state: tuple, action: int) -> tuple | None:
    """The state knowing that the next action is NOT ``action`` (None if nothing is left)."""
    key = (state, action)
    if key not in self._excl:
      k, e, pos, hyps = state
      kept = []
      for t, lo, hi in hyps:
        runs = self.runs[t]
        if runs[k].action == action:
          hi = e                                   # the run ends here
        elif k + 1 < len(runs) and runs[k + 1].action == action:
          lo = max(lo, e + 1)                      # the run goes on
        if lo <= hi and self.mass(t, k, pos, lo, hi) > 0:
          kept.append((t, lo, hi))
      self._excl[key] = (k, e, pos, tuple(kept)) if kept else None
    return self._excl[key]

  def outcomes(self, state: tuple, handed: tuple[int, ...]) -> tuple:
    """The mission's bookkeeping of a hand-over: ((prob, wrong, undos, state after), ...).

    The robot runs every handed-over action; each is compared with the plan's
    head (the pending undo, else the plan's next action, unknown: a branch).
    ``undos`` are the manual commands still pending when it stops.
    """
    key = (state, handed)
    if key in self._outcomes:
      return self._outcomes[key]
    out = []

    def run(i: int, s, pending: tuple, p: float, wrong: int) -> None:
      while i < len(handed):
        x = handed[i]
        i += 1
        if pending:
          if x == pending[-1]:
            pending = pending[:-1]
          else:
            wrong, pending = wrong + 1, pending + (INVERSE[x],)
          continue
        nxt = {a: (q, s2) for a, q, s2 in self.predict(s)}
        q, s2 = nxt.get(x, (0.0, None))
        if q > 0:
          assert s2 is not None or i == len(handed), "a hand-over goes on after the task's drop"
          run(i, s2, pending, p * q, wrong)
        rest = self.exclude(s, x)
        if q < 1 and rest is not None:
          run(i, rest, (INVERSE[x],), p * (1.0 - q), wrong + 1)
        return
      out.append((p, wrong, len(pending), s))

    run(0, state, (), 1.0, 0)
    self._outcomes[key] = tuple(out)
    return self._outcomes[key]


@functools.lru_cache(maxsize=16)
def _chain(types: tuple, information: str, width: float) -> _Chain:
  return _Chain(types, information, width)


def _hand_over(chain: _Chain, state: tuple, theta: float, match_steps: int, horizon: int | None):
  """The steps the ceiling operator hands over at ``state`` (a tuple of actions), or None."""
  best, best_key = None, None
  stack = [(state, 1.0, ())]
  while stack:
    s, p, seq = stack.pop()
    if horizon is not None and len(seq) >= horizon:
      continue
    for action, q, s2 in chain.predict(s):
      p2 = p * q
      if p2 < theta - SLACK:
        continue
      seq2 = seq + (action,)
      if len(seq2) >= match_steps or s2 is None:
        key = (len(seq2), p2, tuple(-a for a in seq2))
        if best_key is None or key > best_key:
          best, best_key = seq2, key
      if s2 is not None:
        stack.append((s2, p2, seq2))
  return best


_FIELDS = ("autonomous", "manual", "wrong", "undo", "handovers")


def handover_ceiling(dataset: str | Sequence[Q.SequenceType], theta: float, match_steps: int = 3, *,
                     information: str = "type_past", horizon: int | None = MODEL_HORIZON, min_context: int = 0,
                     width: float = 6.0) -> dict:
  """The exact CAR and wrong-command rate of the operator who hands over what is truly >= theta likely.

  Args:
    dataset: ``gm``, ``real``, ``wb`` or ``pb`` (``sequences.SEQUENCE_TYPES``),
      or a type library (equally likely types).
    theta: the threshold on the true P(the next m actions are the handed-over ones), > 0; above 1
      nothing is handed over.
    match_steps: the hand-over a click must buy (``OperatorConfig.match_steps``),
      unless the handed-over steps reach the task's drop.
    information: ``type_past`` (the upper bound) or ``scene_past`` (module docstring).
    horizon: the longest hand-over, the model's L (None: unlimited).
    min_context: the first actions of every task, done by hand before any list
      (the assistant's ``min_context``; 0 for a cold-start model).
    width: the run-length support, in sigmas around mu (``ceiling.length_pmf``).

  Returns:
    Plain floats per task (expectations): ``autonomous``, ``manual``
    (undos included), ``commands``, ``wrong`` (autonomous commands that were
    not the plan's), ``undo`` (manual undo commands), ``handovers``
    (accepted hand-overs); the ratios ``car`` and ``wrong_per_100``; the
    settings, ``information`` (its name) and ``information_text``;
    ``dropped`` (the worst type's prior mass outside the support) and
    ``states`` (knowledge states valued).
  """
  if not theta > 0:
    raise ValueError(f"theta must be > 0 (at 0 every continuation qualifies), got {theta}")
  if match_steps < 1:
    raise ValueError(f"match_steps must be >= 1, got {match_steps}")
  if horizon is not None and horizon < 1:
    raise ValueError(f"horizon must be >= 1 or None, got {horizon}")
  if min_context < 0:
    raise ValueError(f"min_context must be >= 0, got {min_context}")
  types = tuple(Q.SEQUENCE_TYPES[dataset] if isinstance(dataset, str) else dataset)
  chain = _chain(types, information, float(width))
  memo: dict = {}

  def value(state) -> np.ndarray:
    """Expected (autonomous, manual, wrong, undo, handovers) from a decision point to the task's end."""
    if state is None:
      return np.zeros(len(_FIELDS))
    if state not in memo:
      handed = _hand_over(chain, state, theta, match_steps, horizon)
      if handed is None:
        total = np.array([0.0, 1.0, 0.0, 0.0, 0.0])
        for _, q, s2 in chain.predict(state):
          total = total + q * value(s2)
      else:
        total = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
        for p, wrong, undos, s2 in chain.outcomes(state, handed):
          total = total + p * (np.array([len(handed), undos, wrong, undos, 0.0]) + value(s2))
      memo[state] = total
    return memo[state]

  def manual_first(state, n: int) -> np.ndarray:
    if state is None or n == 0:
      return value(state)
    total = np.array([0.0, 1.0, 0.0, 0.0, 0.0])
    for _, q, s2 in chain.predict(state):
      total = total + q * manual_first(s2, n - 1)
    return total

  per_task = sum(len(g) / len(types) * manual_first(chain.start(g), min_context) for g in chain.classes)
  out = {name: float(v) for name, v in zip(_FIELDS, per_task)}
  commands = out["autonomous"] + out["manual"]
  return {
      "dataset": dataset if isinstance(dataset, str) else None,
      "theta": float(theta),
      "match_steps": int(match_steps),
      "horizon": horizon,
      "min_context": int(min_context),
      "information": information,
      "information_text": DESCRIPTION[information],
      "car": out["autonomous"] / commands,
      "wrong_per_100": 100.0 * out["wrong"] / commands,
      **out,
      "commands": commands,
      "dropped": float(chain.dropped),
      "states": len(memo),
  }
