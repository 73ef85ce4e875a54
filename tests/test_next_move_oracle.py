"""Tests of the next-move reference (``next_move.next_move_posterior``, ``next_move.oracle_list_report``).

* hand cases: ``G R^n D`` with n = 1 or 2 at 1/2 each, pooled with a
  ``G F F D`` of (numerically) certain length under ``scene_past``; the builders (``wb``), where the type fixes
  every action;
* the greedy list length on hand-made posteriors, worked out on paper;
* on ``gm`` at a task's first step, the type alone leaves only the first
  run's length-1 tail open: its value from ``ceiling.length_law``;
* against a brute force: every enumerated instance of a small library whose
  rails test couples the runs (``test_handover_ceiling``'s), the posterior of
  every past counted from the instances that share it;
* on sampled ``gm`` instances: the posteriors sum to 1 and hold the truth.
"""

from __future__ import annotations

import numpy as np
import pytest

from sats_jax import actions as A
from sats_jax.data import ceiling as CL
from sats_jax.data import handover as H
from sats_jax.data import next_move as NM
from sats_jax.data import sequences as Q
from tests.test_handover_ceiling import COUPLED, WIDTH, _instances

G, F, R, D = (A.ACTION_INDEX[c] for c in "GFRD")
COIN = Q.SequenceType("coin", "GRD", "b", mu=1.5, sigma=0.01)         # R run of 1 or 2 steps, 1/2 each
FIXED = Q.SequenceType("fixed", "GFD", "b", mu=2.0, sigma=0.01)      # F run of 2 steps (the rest < 1e-300)


def test_coin_by_hand():
  assert NM.next_move_posterior([COIN], "coin", []) == pytest.approx({(G, R, R): 0.5, (G, R, D): 0.5})
  assert NM.next_move_posterior([COIN], "coin", [], m=1) == {(G,): 1.0}
  # After G R the task may drop at once (a one-tuple) or after a second R.
  assert NM.next_move_posterior([COIN], "coin", [G, R]) == pytest.approx({(D,): 0.5, (R, D): 0.5})
  assert NM.next_move_posterior([COIN], "coin", [G, R, R]) == {(D,): 1.0}
  # The scene does not tell the two types apart until the second action.
  pooled = NM.next_move_posterior([COIN, FIXED], "coin", [], information="scene_past")
  assert pooled == pytest.approx({(G, F, F): 0.5, (G, R, R): 0.25, (G, R, D): 0.25})
  assert NM.next_move_posterior([COIN, FIXED], "fixed", [G], information="scene_past") == pytest.approx(
      {(F, F, D): 0.5, (R, R, D): 0.25, (R, D): 0.25})
  assert NM.next_move_posterior([COIN, FIXED], "fixed", [G, F], information="scene_past") == {(F, D): 1.0}
  looks = [NM.next_move_posterior([COIN], "coin", p) for p in ([], [G], [G, R], [G, R, R])]
  # Two continuations of 1/2 at the first three looks, one of 1 at the last.  All of the mass takes
  # 7 rows; 3/4 of it (3 of 4) the 1 and four halves: 5 rows.  One row a look covers 2.5 of 4, so
  # 3/4 is out of reach; 0.6 (2.4) takes the 1, two halves and 0.8 of a third: 3.8 rows.
  r = NM.oracle_list_report(looks, level=1.0, k=2)
  assert r["smallest_mean_length"] == pytest.approx(7 / 4) and r["capped_coverage"] == pytest.approx(1.0)
  r = NM.oracle_list_report(looks, level=0.75, k=1)
  assert r["smallest_mean_length"] == pytest.approx(5 / 4) and r["capped_coverage"] == pytest.approx(5 / 8)
  assert r["smallest_mean_length_capped"] is None
  r = NM.oracle_list_report(looks, level=0.6, k=1)
  assert r["smallest_mean_length_capped"] == pytest.approx(3.8 / 4)


def test_builders_are_certain():
  looks, truths = [], []
  for seq in Q.SEQUENCE_TYPES["wb"][:6]:
    plan = [A.ACTION_INDEX[c] for c, n in zip(seq.letters, seq.lengths) for _ in range(n)]
    for t in range(len(plan)):
      post = NM.next_move_posterior("wb", seq.name, plan[:t])
      assert post == {tuple(plan[t:t + 3]): 1.0}
      looks.append(post)
      truths.append(tuple(plan[t:t + 3]))
  r = NM.oracle_list_report(looks, truths, level=1.0, k=1)
  assert r["smallest_mean_length"] == 1.0 and r["smallest_mean_length_capped"] == 1.0
  assert r["capped_coverage"] == 1.0 and r["empirical_topk_coverage"] == 1.0
  assert r["empirical_level_coverage"] == pytest.approx(1.0) and r["unsupported_truths"] == 0
  # At 0.9 a randomised set may stay empty on a tenth of the looks.
  assert NM.oracle_list_report(looks, level=0.9, k=1)["smallest_mean_length"] == pytest.approx(0.9)
  # The scene alone leaves the path order open until the first move.
  first = NM.next_move_posterior("wb", "slot0-RF", [G], information="scene_past")
  assert first == {(R, R, R): 0.5, (F, F, F): 0.5}


def test_greedy_list_length_by_hand():
  a, b, c = (0,), (1,), (2,)
  looks = [{a: 0.5, b: 0.5}, {c: 1.0}]
  r = NM.oracle_list_report(looks, level=0.75, k=5)
  assert r["smallest_mean_length"] == pytest.approx(1.0)                   # c, then one of a and b
  assert NM.oracle_list_report(looks, level=1.0)["smallest_mean_length"] == pytest.approx(1.5)
  assert NM.oracle_list_report(looks, level=0.5)["smallest_mean_length"] == pytest.approx(0.5)   # c alone
  # 1.2 of mass: c, then a with probability 0.4 (a randomised threshold): 1.4 rows over 2 looks.
  assert NM.oracle_list_report(looks, level=0.6)["smallest_mean_length"] == pytest.approx(0.7)
  one = NM.oracle_list_report(looks, level=0.75, k=1)
  assert one["capped_coverage"] == pytest.approx(0.75) and one["smallest_mean_length_capped"] == pytest.approx(1.0)
  assert NM.oracle_list_report(looks, level=1.0, k=1)["smallest_mean_length_capped"] is None
  emp = NM.oracle_list_report(looks, [b, c], level=0.6, k=2)
  assert emp["empirical_topk_coverage"] == 1.0
  assert emp["empirical_level_coverage"] == pytest.approx(0.5)            # b is never in the level set
  emp = NM.oracle_list_report(looks, [a, (3,)], level=0.6, k=1)
  assert emp["empirical_level_coverage"] == pytest.approx(0.2) and emp["unsupported_truths"] == 1
  with pytest.raises(ValueError):
    NM.oracle_list_report([{a: 0.5}])                                       # not a posterior


def test_gm_first_step_given_the_type():
  """At t = 0 the type fixes G and the first run's letter; only a first move run of length 1 differs.

  Rotating types (G P / G N first) are certain; for the others the top next
  move is G X X with P(run 1 >= 2 | rails test), below 1 by about 1e-5.
  """
  worst = 1.0
  for seq in Q.SEQUENCE_TYPES["gm"]:
    post = NM.next_move_posterior("gm", seq.name, [])
    assert sum(post.values()) == pytest.approx(1.0, abs=1e-12)
    x, y = (A.ACTION_INDEX[c] for c in seq.letters[1:3])
    if seq.letters[1] in Q.SINGLE:
      assert post == {(G, x, A.ACTION_INDEX[seq.letters[2]]): 1.0}
      continue
    law = CL.length_law(seq, floor=0.0)
    p_one = float(law.prob[law.lengths[:, 1] == 1].sum())
    assert 0 < p_one < 2e-5
    assert post == pytest.approx({(G, x, x): 1.0 - p_one, (G, x, y): p_one}, rel=1e-9, abs=1e-15)
    worst = min(worst, post[(G, x, x)])
  r = NM.oracle_list_report([NM.next_move_posterior("gm", s.name, []) for s in Q.SEQUENCE_TYPES["gm"]],
                           level=0.9, k=1)
  assert 1 - 2e-5 < r["capped_coverage"] < 1.0 and worst < 1.0


def _brute_force(types, information, m, width):
  """{(class, past): (a type of the class that shows it, {next m actions: probability})} by counting instances."""
  instances = _instances(types, width)
  scene = (lambda t: t.name) if information == "type_past" else (lambda t: (t.background, t.slot))
  out: dict = {}
  for seq in types:
    for plan, p in instances[seq]:
      for t in range(len(plan)):
        entry = out.setdefault((scene(seq), plan[:t]), (seq.name, {}))
        move = plan[t:t + m]
        entry[1][move] = entry[1].get(move, 0.0) + p
  for _, post in out.values():
    total = sum(post.values())
    for move in post:
      post[move] /= total
  return out


@pytest.mark.parametrize("information,m", [("type_past", 3), ("scene_past", 3), ("type_past", 1),
                                           ("scene_past", 5)])
def test_matches_brute_force(information, m):
  ref = _brute_force(COUPLED, information, m, WIDTH)
  assert len(ref) > 500
  for (_, past), (name, want) in ref.items():
    got = NM.next_move_posterior(COUPLED, name, past, m, information=information, width=WIDTH)
    assert got.keys() == want.keys(), past
    np.testing.assert_allclose([got[k] for k in want], list(want.values()), rtol=1e-9, atol=1e-13)


def test_gm_samples_sum_to_one_and_hold_the_truth():
  rng = np.random.default_rng(0)
  for information in H.INFORMATION:
    looks, truths = [], []
    for seq in Q.SEQUENCE_TYPES["gm"]:
      for _ in range(3):
        plan, _, _ = Q.sample_instance(seq, rng)
        for t in range(0, len(plan), 4):
          post = NM.next_move_posterior("gm", seq.name, plan[:t], information=information)
          assert abs(sum(post.values()) - 1.0) < 1e-9
          looks.append(post)
          truths.append(tuple(int(a) for a in plan[t:t + 3]))
    r = NM.oracle_list_report(looks, truths, level=0.9, k=5)
    assert r["unsupported_truths"] == 0
    assert r["smallest_mean_length"] <= r["smallest_mean_length_capped"]
    assert r["capped_coverage"] >= 0.9 and r["top1_coverage"] < r["capped_coverage"]
    assert abs(r["empirical_level_coverage"] - 0.9) < 0.06


def test_rejects_impossible_pasts():
  with pytest.raises(ValueError):
    NM.next_move_posterior("wb", "slot0-RF", [G, F])
  with pytest.raises(ValueError):                       # F first is possible in the scene, not for this type
    NM.next_move_posterior("wb", "slot0-RF", [G, F], information="scene_past")
  with pytest.raises(ValueError):
    NM.next_move_posterior([COIN], "coin", [G, R, D])
  with pytest.raises(ValueError):
    NM.next_move_posterior([COIN], "nope", [])
  with pytest.raises(ValueError):
    NM.next_move_posterior([COIN], "coin", [], m=0)
