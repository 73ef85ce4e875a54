"""Tests of the accuracy ceiling (``sats_jax.data.ceiling``): hand cases, a brute force, the real sampler.

* fixed run lengths: every oracle that knows the type is exactly 1.0;
* ``G R^n D`` with n = 1 or 2 at 1/2 each, c = 1, L = 3: the ceiling is 7/9,
  worked out by hand in ``test_single_random_run_by_hand``;
* a small library against an independent brute force (Python dicts keyed by
  the information itself, not the packed keys);
* the enumerated length law against ``sample_instance``'s histogram (rails
  rejection included), and the Bayes rules against persistence on draws from
  the sampler.
"""

from __future__ import annotations

import numpy as np
import pytest

from sats_jax import actions as A
from sats_jax.data import ceiling as CL
from sats_jax.data import sequences as Q

# Short runs (mu 3) keep the enumeration and the brute force tiny; P gives a rotation, two backgrounds.
SMALL = (Q.SequenceType("s0", "GRFD", "b", mu=3.0, sigma=0.8),
         Q.SequenceType("s1", "GRFRD", "b", mu=3.0, sigma=0.8),
         Q.SequenceType("s2", "GPRFD", "b", mu=3.0, sigma=0.8),
         Q.SequenceType("s3", "GFRD", "a", mu=3.0, sigma=0.8))


def test_fixed_lengths_ceiling_is_one():
  seq = Q.SequenceType("fixed", "GRFD", "a", lengths=(1, 12, 9, 1))
  c = CL.compute([seq])
  assert c.windows == pytest.approx(23 - 10)
  assert c.accuracy("type_past") == pytest.approx(1.0, abs=1e-12)
  # R^12 seen through c = 10 actions: R^10 at t = 11 and t = 12, so F's start is a coin toss there.
  assert c.accuracy("type_last_c") < 1.0
  short = CL.compute([Q.SequenceType("short", "GRFD", "a", lengths=(1, 8, 9, 1))])   # runs < c: all visible
  for o in CL.ORACLES:
    assert short.accuracy(o) == pytest.approx(1.0, abs=1e-12), o
  wb = CL.compute(Q.SEQUENCE_TYPES["wb"])       # builders: exact lengths, so knowing the type is enough
  assert wb.accuracy("type_past") == pytest.approx(1.0, abs=1e-12)
  assert wb.accuracy("background_last_c") < 1.0


def test_single_random_run_by_hand():
  """G R^n D, n in {1, 2} at 1/2 each (mu 1.5, sigma ~0), c = 1, L = 3.

  Windows: n = 1 (T = 3): t = 1 (future R D -), t = 2 (D - -); n = 2 (T = 4):
  t = 1 (R R D), t = 2 (R D -), t = 3 (D - -).  type_past groups by the past:
  {G}: step 0 R (mass 1 of 1), step 1 D or R (1/2 of 1), step 2 D (1/2 of 1/2);
  {G R}: step 0 D or R (1/2 of 1), step 1 D (1/2 of 1/2); {G R R}: step 0 D
  (1/2 of 1/2).  Hits 2 + 1 + 1/2 = 3.5 over valid 2.5 + 1.5 + 0.5 = 4.5.
  """
  seq = Q.SequenceType("hand", "GRD", "b", mu=1.5, sigma=0.01)
  law = CL.length_law(seq)
  np.testing.assert_allclose(law.prob, [0.5, 0.5], atol=1e-12)
  c = CL.compute([seq], context=1, future=3)
  assert c.accuracy("type_past") == pytest.approx(7 / 9)
  np.testing.assert_allclose(c.per_step("type_past"), [0.8, 2 / 3, 1.0])
  np.testing.assert_allclose(c.valid, [2.5, 1.5, 0.5])
  assert c.windows == pytest.approx(2.5)
  assert c.accuracy("background_last_c") == pytest.approx(7 / 9)   # last action R is as good as the past here
  assert c.accuracy("persistence") == pytest.approx(1 / 9)         # only (n = 2, t = 2) step 0


def _brute_force(types, context, future, memory=None):
  """Expected accuracy of each Bayes rule, from dicts keyed by the information itself."""
  memory = context if memory is None else memory
  tables = {o: {} for o in CL.ORACLES}
  valid = 0.0
  for seq in types:
    law = CL.length_law(seq)
    for lengths, p in zip(law.lengths, law.prob / len(types)):
      acts = [A.ACTION_INDEX[c] for c, n in zip(seq.letters, lengths) for _ in range(n)]
      for t in range(context, len(acts)):
        x = sum(Q._MOVES.get(A.ACTIONS[a], (0, 0))[0] for a in acts[:t])   # pylint: disable=protected-access
        z = sum(Q._MOVES.get(A.ACTIONS[a], (0, 0))[1] for a in acts[:t])   # pylint: disable=protected-access
        rot = (acts[:t].count(A.ACTION_INDEX["P"]) - acts[:t].count(A.ACTION_INDEX["N"])) % 4
        last = tuple(acts[max(0, t - memory):t])
        info = {"type_past": (seq.name, tuple(acts[:t])), "type_last_c": (seq.name, last),
                "perception": (seq.background, seq.slot, x, z, rot, last), "background_last_c": (seq.background, last)}
        for j in range(future):
          if t + j < len(acts):
            valid += p
            for o, key in info.items():
              cell = tables[o].setdefault((key, j), {})
              cell[acts[t + j]] = cell.get(acts[t + j], 0.0) + p
  return {o: sum(max(cell.values()) for cell in tab.values()) / valid for o, tab in tables.items()}


def test_small_library_matches_brute_force_and_orders():
  c = CL.compute(SMALL, context=3, future=5)
  brute = _brute_force(SMALL, 3, 5)
  for o in CL.ORACLES:
    assert c.accuracy(o) == pytest.approx(float(brute[o]), abs=1e-12), o
  acc = {o: c.accuracy(o) for o in CL.ORACLES + (CL.BASELINE,)}
  # More information never hurts a Bayes rule; every rule beats persistence.
  assert acc["background_last_c"] <= acc["type_last_c"] <= acc["type_past"] + 1e-12
  assert acc["background_last_c"] <= acc["perception"] <= acc["type_past"] + 1e-12
  assert acc["persistence"] < acc["background_last_c"]
  assert acc["type_past"] < 1.0


def test_a_longer_memory_matches_brute_force_and_the_whole_past_leaves_only_the_type_unknown():
  three = CL.compute(SMALL, context=3, future=5)
  for memory in (5, 40):   # 40: longer than every episode, so the "last" rules see the whole past
    c = CL.compute(SMALL, context=3, future=5, memory=memory)
    brute = _brute_force(SMALL, 3, 5, memory)
    for o in CL.ORACLES:
      assert c.accuracy(o) == pytest.approx(float(brute[o]), abs=1e-12), (memory, o)
      assert c.accuracy(o) >= three.accuracy(o) - 1e-12, (memory, o)   # more of the past never hurts
    assert c.windows == three.windows and np.allclose(c.valid, three.valid)   # the same windows t >= c
  whole = CL.compute(SMALL, context=3, future=5, memory=40)
  assert whole.accuracy("type_last_c") == pytest.approx(whole.accuracy("type_past"), abs=1e-12)
  assert whole.accuracy("perception") == pytest.approx(whole.accuracy("background_last_c"), abs=1e-12)
  assert whole.accuracy("perception") < whole.accuracy("type_past")   # s0 and s1 share their past until they part
  s = CL.score(whole, SMALL, [("s1", np.array([1, 3, 2, 4, 1])), ("s0", np.array([1, 9, 9, 1]))])
  assert s.unseen["perception"] > 0   # R^9 is outside the enumerated support: a past the rules never saw
  with pytest.raises(ValueError, match="memory must be"):
    CL.compute(SMALL, context=3, future=5, memory=2)


def test_length_law_matches_the_sampler_with_rejection():
  seq = next(t for t in Q.SEQUENCE_TYPES["gm"] if t.letters == "GRFLD")   # L may not pass R by > 6: rejected
  law = CL.length_law(seq)
  assert 0.98 < law.accept < 0.995
  assert np.all(law.lengths[:, 3] - law.lengths[:, 1] <= 6)
  rng = np.random.default_rng(0)
  draws = np.stack([CL.instance_lengths(a, s) for a, _, s in (Q.sample_instance(seq, rng) for _ in range(4000))])
  assert np.all(draws[:, 3] - draws[:, 1] <= 6)
  assert CL.law_check(law, draws) < 4.5
  wrong = CL.length_law(Q.SequenceType("wide", "GRFLD", "a", sigma=3.0))     # a law the sampler does not follow
  assert CL.law_check(wrong, draws) > 6


def test_oracle_beats_baseline_on_sampled_episodes():
  c = CL.compute(SMALL, context=3, future=5)
  rng = np.random.default_rng(1)
  episodes = [(seq.name, CL.instance_lengths(a, s)) for seq in SMALL
              for a, _, s in (Q.sample_instance(seq, rng) for _ in range(400))]
  s = CL.score(c, SMALL, episodes)
  assert s.episodes == 1600
  assert s.windows == sum(max(0, int(x.sum()) - 3) for _, x in episodes)
  for o in CL.ORACLES:
    assert s.accuracy(o) > s.accuracy(CL.BASELINE) + 0.1, o
    assert abs(s.accuracy(o) - c.accuracy(o)) < 5 * s.stderr(o), o   # the sampler agrees with the enumeration
  assert s.unseen["type_past"] == 0
