"""Tests of the hand-over ceiling (``sats_jax.data.handover``): hand cases, a brute force, real libraries.

* fixed run lengths: everything is certain, so CAR = (T - min_context) / T
  and nothing is wrong, for any theta <= 1; theta > 1 hands nothing over;
* ``G R^n D`` with n = 1 or 2 at 1/2 each, worked out by hand in
  ``test_two_outcomes_by_hand``;
* a small library whose rails test couples the runs, against an independent
  brute force: every run-length vector of ``ceiling.length_law`` played
  through the mission's own ``operators.Intent``, the posterior recomputed
  from the enumerated instances consistent with what was observed;
* on ``real``: the wrong-command rate falls as theta grows, commands = plan
  length + 2 wrong, and the chain's rails acceptance matches ``ceiling``.
"""

from __future__ import annotations

import numpy as np
import pytest

from sats_jax import actions as A
from sats_jax.assist import operators as O
from sats_jax.data import ceiling as CL
from sats_jax.data import handover as H
from sats_jax.data import sequences as Q

# B runs push the carriage towards the rail 8 steps behind S: the rails test couples B, F and B.
COUPLED = (Q.SequenceType("c0", "GBFBD", "b", mu=5.0, sigma=1.2),
           Q.SequenceType("c1", "GBFD", "b", mu=5.0, sigma=1.2),
           Q.SequenceType("c2", "GBRD", "b", mu=5.0, sigma=1.2),
           Q.SequenceType("c3", "GLD", "a", mu=5.0, sigma=1.2))
WIDTH = 3.0


def test_inverse_is_the_missions():
  assert H.INVERSE == O.INVERSE


@pytest.mark.parametrize("theta", [0.5, 0.9, 1.0])
def test_fixed_lengths_hand_over_everything_after_the_context(theta):
  seq = Q.SequenceType("fixed", "GRFD", "a", lengths=(1, 5, 4, 1))     # T = 11
  r = H.handover_ceiling([seq], theta)
  assert r["car"] == pytest.approx(1.0) and r["wrong"] == 0.0 and r["handovers"] == 1.0
  # horizon 4 after 2 manual steps: 4 + 4 handed over, then the lone D (it reaches the drop).
  r = H.handover_ceiling([seq], theta, horizon=4, min_context=2)
  assert r["car"] == pytest.approx(9 / 11) and r["manual"] == 2.0 and r["wrong_per_100"] == 0.0
  assert r["handovers"] == 3.0
  # horizon 2 with m = 3: no two-step hand-over buys enough, except the last one (F D), which ends the task.
  r = H.handover_ceiling([seq], theta, horizon=2)
  assert r["car"] == pytest.approx(2 / 11) and r["handovers"] == 1.0
  wb = H.handover_ceiling("wb", theta)
  assert wb["car"] == pytest.approx(1.0) and wb["wrong"] == 0.0


def test_theta_above_one_hands_nothing_over():
  seq = Q.SequenceType("fixed", "GRFD", "a", lengths=(1, 5, 4, 1))
  r = H.handover_ceiling([seq], 1.0 + 1e-6)
  assert r["car"] == 0.0 and r["autonomous"] == 0.0 and r["commands"] == pytest.approx(11.0)
  r = H.handover_ceiling("real", 1.01)
  assert r["car"] == 0.0 and r["wrong"] == 0.0 and r["handovers"] == 0.0
  law_mean = np.mean([np.sum(CL.length_law(t).prob * CL.length_law(t).lengths.sum(1))
                      for t in Q.SEQUENCE_TYPES["real"]])
  assert r["manual"] == pytest.approx(law_mean, rel=1e-7)


def test_two_outcomes_by_hand():
  """G R^n D, n = 1 or 2 at 1/2 each (T = 3 or 4).

  theta 0.5, m = 3: from the start the prefixes with P >= 1/2 are G, GR (1),
  GRR, GRD, GRRD (1/2); the deepest, GRRD, is handed over.  n = 2: 4
  autonomous, all right.  n = 1: G, R right; R is wrong (the plan says D:
  undo L pending), D is wrong too (not the pending L: undo G); two manual
  undos; then, knowing the R run has ended, D is certain and handed over.
  Per task: 9/2 autonomous, 11/2 commands, 1 wrong: CAR 9/11, 18.2 per 100.

  theta 0.6, m = 3: only G, GR reach 0.6 and they are two steps: G, R by
  hand, the coin at GR by hand, then (n = 2) the certain D is handed over:
  1/2 autonomous of 7/2 commands.  With m = 1, GR is handed over first:
  (3 + 2) / 2 autonomous, CAR 5/7.
  """
  seq = Q.SequenceType("hand", "GRD", "b", mu=1.5, sigma=0.01)
  r = H.handover_ceiling([seq], 0.5)
  assert r["autonomous"] == pytest.approx(4.5) and r["commands"] == pytest.approx(5.5)
  assert r["car"] == pytest.approx(9 / 11) and r["wrong_per_100"] == pytest.approx(100 / 5.5)
  assert r["undo"] == pytest.approx(1.0) and r["handovers"] == pytest.approx(1.5)
  r = H.handover_ceiling([seq], 0.6)
  assert r["car"] == pytest.approx(1 / 7) and r["wrong"] == 0.0
  r = H.handover_ceiling([seq], 0.6, match_steps=1)
  assert r["car"] == pytest.approx(5 / 7) and r["wrong"] == 0.0


# --- an independent brute force ----------------------------------------------------------------------

def _instances(types, width):
  """Per class of the information set: [(plan tuple, probability)] over every enumerated length vector."""
  out = {}
  for seq in types:
    law = CL.length_law(seq, width=width, floor=0.0)
    for lengths, p in zip(law.lengths, law.prob):
      plan = tuple(A.ACTION_INDEX[c] for c, n in zip(seq.letters, lengths) for _ in range(n))
      out.setdefault(seq, []).append((plan, p / len(types)))
  return out


def _best(posterior, t, theta, match_steps, horizon):
  """The rule of the module docstring by counting: every truncated continuation and its mass."""
  total = sum(p for _, p in posterior)
  longest = max(len(plan) - t for plan, _ in posterior)
  masses = {}
  for m in range(1, (longest if horizon is None else min(horizon, longest)) + 1):
    for plan, p in posterior:
      rest = plan[t:]
      if len(rest) >= m:                    # a continuation that ends with D (len(rest) = m) is one for every longer m
        key = (rest[:m], len(rest) == m)
        masses[key] = masses.get(key, 0.0) + p / total
  best = None
  for (seq, terminal), q in masses.items():
    if q >= theta - H.SLACK and (len(seq) >= match_steps or terminal):
      key = (len(seq), q, tuple(-a for a in seq))
      if best is None or key > best[0]:
        best = (key, seq)
  return None if best is None else best[1]


def _brute_force(types, theta, match_steps=3, information="type_past", horizon=H.MODEL_HORIZON, min_context=0,
                 width=WIDTH):
  instances = _instances(types, width)
  if information == "type_past":
    classes = [instances[t] for t in types]
  else:
    groups = {}
    for t in types:
      groups.setdefault((t.background, t.slot), []).extend(instances[t])
    classes = list(groups.values())
  totals = np.zeros(5)                       # autonomous, manual, wrong, undo, handovers
  for members in classes:
    memo = {}
    for plan, weight in members:
      intent = O.Intent([O.Task("x", np.asarray(plan), np.ones(len(plan), np.float32), "b", 0.0)])
      intent.start_next()
      excluded, counts = set(), np.zeros(5)
      while not intent.task_done:
        done = len(plan) - sum(not u for u in intent.undos)
        handed = None
        if not intent.correcting and done >= min_context:
          key = (plan[:done], frozenset(excluded))
          if key not in memo:
            post = [(q, p) for q, p in members
                    if q[:done] == plan[:done] and all(i >= len(q) or q[i] != x for i, x in excluded)]
            memo[key] = _best(post, done, theta, match_steps, horizon)
          handed = memo[key]
        if handed is None:
          action, _, undo = intent.next_manual()
          intent.executed(action)
          counts[[1, 3]] += (1, int(undo))
          continue
        counts[4] += 1
        for x in handed:
          head_is_plan = not intent.undos[0]
          at = len(plan) - sum(not u for u in intent.undos)
          counts[0] += 1
          if not intent.executed(x):
            counts[2] += 1
            if head_is_plan:
              excluded.add((at, x))          # the correction shows the plan's action there was not x
      totals += weight * counts
  return totals


@pytest.mark.parametrize("theta,match_steps,information,horizon,min_context", [
    (0.5, 3, "type_past", 20, 0),
    (0.7, 3, "type_past", 20, 0),
    (0.9, 3, "type_past", 4, 2),
    (0.99, 1, "type_past", None, 0),
    (0.5, 3, "scene_past", 20, 0),
    (0.8, 2, "scene_past", 6, 1),
    (0.3, 3, "scene_past", 20, 0),
    (0.2, 3, "type_past", 20, 0),
])
def test_matches_brute_force(theta, match_steps, information, horizon, min_context):
  ref = _brute_force(COUPLED, theta, match_steps, information, horizon, min_context)
  r = H.handover_ceiling(COUPLED, theta, match_steps, information=information, horizon=horizon,
                         min_context=min_context, width=WIDTH)
  got = np.array([r[k] for k in ("autonomous", "manual", "wrong", "undo", "handovers")])
  np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
  assert ref[2] > 0 or theta > 0.95          # the cases do exercise the undo path
  if theta == 0.2:
    assert ref[2] > ref[3] + 0.1             # ... and handed-over actions that undo a wrong one (B after F)


def test_rails_acceptance_matches_ceiling():
  for t in COUPLED + Q.SEQUENCE_TYPES["gm"][:6]:
    chain = H._chain((t,), "type_past", 6.0)  # pylint: disable=protected-access
    assert chain.accept[0] == pytest.approx(CL.length_law(t, floor=0.0).accept, rel=1e-9), t.name
  assert H._chain(COUPLED, "type_past", WIDTH).accept[0] < 0.99  # pylint: disable=protected-access


def test_real_wrong_rate_falls_with_theta():
  rows = [H.handover_ceiling("real", theta) for theta in (0.5, 0.7, 0.8, 0.9, 0.95, 0.99)]
  wrong = [r["wrong_per_100"] for r in rows]
  assert all(a >= b - 1e-12 for a, b in zip(wrong, wrong[1:])), wrong
  assert wrong[0] > wrong[-1] > 0
  plan = rows[0]["commands"] - 2 * rows[0]["wrong"]
  for r in rows:
    assert r["commands"] - 2 * r["wrong"] == pytest.approx(plan, rel=1e-9)   # each wrong: itself + one undo
    assert 0 < r["car"] < 1 and r["information"] == "type_past"


def test_rejects_bad_arguments():
  with pytest.raises(ValueError):
    H.handover_ceiling("real", 0.9, information="type_last_c")
  with pytest.raises(ValueError):
    H.handover_ceiling("real", 0.9, match_steps=0)
