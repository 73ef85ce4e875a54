"""Tests of the fork/beam decoder: hand-made tables, brute force, the NumPy reference.

Everything runs on the CPU with tiny images; the NumPy/OpenCV reference and the
brute-force enumerator are the oracles.
"""

from __future__ import annotations

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sats_jax.actions import ACTION_INDEX, FG_OFFSET, NUM_ACSS, NUM_ACTIONS, parse_actions
from sats_jax import decode as dec
from sats_jax import platform
from sats_jax.decode import beam as beam_lib
from sats_jax.decode import synthetic

BG, RA = 0, 1
G, F, B, L, R, D, P, N = (ACTION_INDEX[a] for a in "GFBLRDPN")


def fg(action: int) -> int:
  return FG_OFFSET + action


def identity_table(length: int, height: int, width: int) -> np.ndarray:
  """Every state stays where it is (a valid table to edit rows into)."""
  return np.broadcast_to(np.eye(NUM_ACSS, dtype=np.float32), (length, height, width, NUM_ACSS, NUM_ACSS)).copy()


def both(transitions, init_states, **kwargs):
  """The jitted result (as NumPy) and the reference result."""
  got = jax.tree.map(np.asarray, dec.decode(transitions, init_states, **kwargs))
  want = dec.decode_reference(transitions, init_states, **kwargs)
  return got, want


def assert_same(got, want, *, atol_images=1e-5, atol_waypoints=1e-4):
  np.testing.assert_array_equal(got.valid, want.valid)
  np.testing.assert_array_equal(got.actions, want.actions)
  np.testing.assert_allclose(got.probs, want.probs, rtol=1e-5, atol=1e-7)
  np.testing.assert_allclose(got.images, want.images, atol=atol_images)
  np.testing.assert_allclose(got.waypoints, want.waypoints, atol=atol_waypoints)


# --- a table to check by hand -------------------------------------------------

def toy_table():
  """One pixel, two steps, the object is FG-G now.

  step 0, row FG-G:  BG .2  FG-G .4  FG-F .2  FG-L .2   -> fork G .5, F .25, L .25
  step 1, row FG-G:  FG-G 1
          row FG-F:  FG-F .5  FG-R .5
          row FG-L:  FG-L .75 FG-D .25
  (all other rows identity)

  Sequences: GG .5, LL .1875, FF .125, FR .125 (tie: F < R), LD .0625; sum 1.
  Images (P(FG) of the pixel): after G .4/.6 = 2/3, after F .2/.4 = 1/2,
  after L 1/2; GG: BG 1/3 stays, FG-G 2/3 stays -> 2/3; FF: (BG .5, F .25,
  R .25) -> .25/.75 = 1/3, FR 1/3; LL: (BG .5, L .375, D .125) -> 3/7;
  LD: .125/.625 = 1/5.
  """
  t = identity_table(2, 1, 1)
  t[0, :, :, fg(G)] = 0
  t[0, :, :, fg(G), BG], t[0, :, :, fg(G), fg(G)] = 0.2, 0.4
  t[0, :, :, fg(G), fg(F)], t[0, :, :, fg(G), fg(L)] = 0.2, 0.2
  t[1, :, :, fg(F)] = 0
  t[1, :, :, fg(F), fg(F)], t[1, :, :, fg(F), fg(R)] = 0.5, 0.5
  t[1, :, :, fg(L)] = 0
  t[1, :, :, fg(L), fg(L)], t[1, :, :, fg(L), fg(D)] = 0.75, 0.25
  init = np.zeros((1, 1, NUM_ACSS), np.float32)
  init[..., fg(G)] = 1
  return t, init


def test_toy_table_by_hand():
  got, want = both(*toy_table(), k=5, eps=0.1)
  expected = [parse_actions(s) for s in ("GG", "LL", "FF", "FR", "LD")]
  np.testing.assert_array_equal(got.actions, expected)
  np.testing.assert_allclose(got.probs, [0.5, 0.1875, 0.125, 0.125, 0.0625], rtol=1e-6)
  np.testing.assert_allclose(got.images[:, :, 0, 0],
                             [[2 / 3, 2 / 3], [0.5, 3 / 7], [0.5, 1 / 3], [0.5, 1 / 3], [0.5, 0.2]], atol=1e-6)
  np.testing.assert_array_equal(got.waypoints, 0.0)
  assert got.valid.all() and float(got.probs.sum()) == pytest.approx(1.0)
  assert_same(got, want)


def test_toy_table_eps_cuts_and_invalid_rows():
  # eps = .3 leaves only G at step 0 (F and L have .25), so one row is valid.
  got, want = both(*toy_table(), k=3, eps=0.3)
  np.testing.assert_array_equal(got.valid, [True, False, False])
  np.testing.assert_array_equal(got.actions, [[G, G], [-1, -1], [-1, -1]])
  np.testing.assert_allclose(got.probs, [0.5, 0.0, 0.0])
  assert not got.images[1:].any() and not got.waypoints[1:].any()
  assert_same(got, want)


def test_toy_table_small_beam_keeps_the_best():
  # One branch per state still finds the top 3 (the FG rows are pixel-independent).
  got, want = both(*toy_table(), k=3, eps=0.1, beam_per_state=1)
  np.testing.assert_array_equal(got.actions, [[G, G], [L, L], [F, F]])
  assert_same(got, want)


def test_frame_without_fg_keeps_the_waypoint_and_forks_there():
  """3x3 image, the object at pixel (0, 2).

  Step 0: every FG row is BG .7, FG-F .3: the only fork is F (prob 1), and the
  object's P(FG) drops to .3 < .5, so the frame has no FG and the waypoint
  stays (0, 2).  Step 1: at (0, 2) the FG rows say R .6, L .4, everywhere else
  G 1; the branch reads (0, 2), not the image centre.
  """
  t = identity_table(2, 3, 3)
  t[0, :, :, FG_OFFSET:] = 0
  t[0, :, :, FG_OFFSET:, BG], t[0, :, :, FG_OFFSET:, fg(F)] = 0.7, 0.3
  t[1, :, :, FG_OFFSET:] = 0
  t[1, :, :, FG_OFFSET:, fg(G)] = 1.0
  t[1, 0, 2, FG_OFFSET:] = 0
  t[1, 0, 2, FG_OFFSET:, fg(R)], t[1, 0, 2, FG_OFFSET:, fg(L)] = 0.6, 0.4
  init = np.zeros((3, 3, NUM_ACSS), np.float32)
  init[..., BG] = 1
  init[0, 2, BG], init[0, 2, fg(G)] = 0, 1
  got, want = both(t, init, k=3, eps=0.1)
  np.testing.assert_array_equal(got.actions, [[F, R], [F, L], [-1, -1]])
  np.testing.assert_allclose(got.probs, [0.6, 0.4, 0.0], rtol=1e-6)
  np.testing.assert_allclose(got.waypoints[:2], np.broadcast_to([0.0, 2.0], (2, 2, 2)))
  np.testing.assert_allclose(got.images[:2, 0, 0, 2], [0.3, 0.3], rtol=1e-6)
  np.testing.assert_allclose(got.images[:2, 1, 0, 2], [0.18 / 0.88, 0.12 / 0.82], rtol=1e-5)
  assert float(got.images[:2].sum()) == pytest.approx(float(got.images[:2, :, 0, 2].sum()))
  assert_same(got, want)


def test_current_frame_without_fg_forks_at_the_centre():
  # No FG now: the centroid defaults to the centre (1, 1), the state to uniform.
  t = identity_table(1, 3, 3)
  t[0, :, :, FG_OFFSET:] = 0
  t[0, :, :, FG_OFFSET:, fg(N)] = 1.0
  t[0, 1, 1, FG_OFFSET:] = 0
  t[0, 1, 1, FG_OFFSET:, fg(P)] = 1.0
  init = np.zeros((3, 3, NUM_ACSS), np.float32)
  init[..., BG] = 1
  got, want = both(t, init, k=2, eps=0.1)
  np.testing.assert_array_equal(got.actions, [[P], [-1]])
  np.testing.assert_allclose(got.probs, [1.0, 0.0])
  np.testing.assert_allclose(got.waypoints[0], [[1.0, 1.0]])
  assert_same(got, want)


# --- exactness against brute force and the reference ---------------------------

# ``prunes``: more sequences survive eps than the beam (8 * k) holds, so the
# per-state beam, not plain enumeration, is what makes the result exact.
@pytest.mark.parametrize("length,k,eps,seed,prunes", [
    (2, 5, 0.0, 0, True), (3, 5, 0.1, 1, False), (4, 3, 0.05, 2, True), (5, 2, 0.02, 3, True),
    (4, 8, 0.15, 4, False)])
def test_shared_rows_equal_brute_force(length, k, eps, seed, prunes):
  transitions, init = synthetic.shared_rows(np.random.default_rng(seed), length=length, height=4, width=4)
  fg_rows, init_fg = transitions[:, 0, 0, FG_OFFSET:, FG_OFFSET:], init[..., FG_OFFSET:].sum((0, 1))
  want_actions, want_probs, want_valid = dec.brute_force_topk(fg_rows, init_fg, k=k, eps=eps)
  got = dec.decode(transitions, init, k=k, eps=eps)
  np.testing.assert_array_equal(got.valid, want_valid)
  np.testing.assert_array_equal(got.actions, want_actions)
  np.testing.assert_allclose(got.probs, want_probs, rtol=2e-5)
  surviving = dec.brute_force_topk(fg_rows, init_fg, k=10**5, eps=eps)[2].sum()
  assert (surviving > NUM_ACTIONS * k) == prunes


@pytest.mark.parametrize("seed", [0, 1])
def test_equals_exhaustive_reference_when_the_beam_holds_every_branch(seed):
  transitions, init = synthetic.moving_blob(np.random.default_rng(seed), length=3, height=10, width=10)
  got = jax.tree.map(np.asarray, dec.decode(transitions, init, k=8, eps=0.1, beam_per_state=64))
  want = dec.decode_reference(transitions, init, k=8, eps=0.1, beam_per_state=10**9)
  assert want.valid.all()
  assert_same(got, want)


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_equals_reference_with_the_same_beam(seed):
  transitions, init = synthetic.moving_blob(np.random.default_rng(seed), length=6, height=14, width=12)
  got, want = both(transitions, init, k=5, eps=0.1)
  assert_same(got, want)


@pytest.mark.parametrize("length,unroll", [(1, 1), (2, 2), (3, True)])
@pytest.mark.parametrize("fork_at", ["centroid", "segment"])
def test_short_horizons_equal_reference(length, unroll, fork_at):
  """L = 1 (no step after the root: an empty scan, a one-column lineage) up to 3, rolled and unrolled."""
  transitions, init = synthetic.moving_blob(np.random.default_rng(11), length=length, height=10, width=10,
                                            fork_rate=0.5)
  got = jax.tree.map(np.asarray, dec.decode(transitions, init, k=5, eps=0.1, fork_at=fork_at, unroll=unroll))
  assert got.actions.shape == (5, length)
  assert_same(got, dec.decode_reference(transitions, init, k=5, eps=0.1, fork_at=fork_at))


@pytest.mark.parametrize("seed", [2, 3])
def test_fork_at_segment_equals_reference(seed):
  transitions, init = synthetic.moving_blob(np.random.default_rng(seed), length=5, height=12, width=10)
  got, want = both(transitions, init, k=5, eps=0.1, fork_at="segment")
  assert_same(got, want)


def test_fork_at_segment_reads_the_objects_not_the_gap_between_them():
  """Two objects (pixels 0 and 4 of a 1x5 image): the centroid falls on BG pixel 2, whose untrained FG row
  says D; the objects' rows say F.  The paper's rule forks at the centroid (D); ``segment`` reads the objects."""
  t = identity_table(1, 1, 5)
  t[0, 0, :, fg(G)] = 0
  t[0, 0, [0, 4], fg(G), fg(F)] = 1.0
  t[0, 0, [1, 2, 3], fg(G), fg(D)] = 1.0
  init = np.zeros((1, 5, NUM_ACSS), np.float32)
  init[..., BG] = 1
  init[0, [0, 4], BG], init[0, [0, 4], fg(G)] = 0, 1
  for fork_at, action in (("centroid", D), ("segment", F)):
    got, want = both(t, init, k=2, eps=0.1, fork_at=fork_at)
    assert_same(got, want)
    assert got.actions[0, 0] == action and got.valid.tolist() == [True, False]
  with pytest.raises(ValueError, match="fork_at"):
    dec.decode(t, init, fork_at="blob")


def test_probabilities_sum_to_one_with_eps_zero():
  transitions, init = synthetic.moving_blob(np.random.default_rng(5), length=2, height=8, width=8)
  got = dec.decode(transitions, init, k=64, eps=0.0, beam_per_state=8)  # all 8**2 sequences
  assert bool(got.valid.all())
  assert float(got.probs.sum()) == pytest.approx(1.0, abs=1e-5)
  assert np.all(np.diff(np.asarray(got.probs)) <= 0)
  want = dec.decode_reference(transitions, init, k=64, eps=0.0, beam_per_state=8)
  assert_same(jax.tree.map(np.asarray, got), want)


# --- the jitted decoder as a program --------------------------------------------

def test_shapes_dtypes_and_eval_shape():
  length, height, width, k = 3, 5, 6, 4
  transitions = jax.ShapeDtypeStruct((length, height, width, NUM_ACSS, NUM_ACSS), jnp.float32)
  init = jax.ShapeDtypeStruct((height, width, NUM_ACSS), jnp.float32)
  out = jax.eval_shape(functools.partial(dec.decode, k=k), transitions, init)
  assert out.actions.shape == (k, length) and out.actions.dtype == jnp.int32
  assert out.probs.shape == (k,) and out.probs.dtype == jnp.float32
  assert out.images.shape == (k, length, height, width) and out.images.dtype == jnp.float32
  assert out.waypoints.shape == (k, length, 2) and out.waypoints.dtype == jnp.float32
  assert out.valid.shape == (k,) and out.valid.dtype == jnp.bool_


def test_vmap_and_decode_batch_equal_one_robot_at_a_time():
  rngs = [np.random.default_rng(10 + i) for i in range(3)]
  pairs = [synthetic.moving_blob(r, length=4, height=8, width=8) for r in rngs]
  transitions = np.stack([p[0] for p in pairs])
  init = np.stack([p[1] for p in pairs])
  batched = dec.decode_batch(transitions, init, k=3)
  mapped = jax.vmap(lambda t, s: dec.decode(t, s, k=3))(transitions, init)
  for i in range(3):
    one = dec.decode(transitions[i], init[i], k=3)
    for out in (batched, mapped):
      chex.assert_trees_all_close(jax.tree.map(lambda x: x[i], out), one, rtol=1e-6, atol=1e-6)


def test_decode_batch_of_one_robot_is_the_unbatched_decode():
  """A batch of one runs ``decode``'s program (faster on a CPU than the vmapped one): the same numbers."""
  transitions, init = synthetic.moving_blob(np.random.default_rng(21), length=5, height=8, width=9, fork_rate=0.5)
  options = dict(k=5, eps=0.1, fork_at="segment", stop_at=5)
  batched = dec.decode_batch(transitions[None], init[None], **options)
  chex.assert_trees_all_equal(jax.tree.map(lambda x: x[0], batched), dec.decode(transitions, init, **options))
  mapped = jax.vmap(lambda t, s: dec.decode(t, s, **options))(transitions[None], init[None])
  chex.assert_trees_all_close(batched, mapped, rtol=1e-6, atol=1e-6)
  chex.assert_trees_all_equal_shapes(batched, mapped)


def test_decode_inside_an_outer_jit():
  transitions, init = synthetic.moving_blob(np.random.default_rng(9), length=3, height=6, width=6)
  outer = jax.jit(lambda t, s: dec.decode(t, s, k=2, eps=0.1))
  chex.assert_trees_all_close(outer(transitions, init), dec.decode(transitions, init, k=2), atol=1e-6)


def test_one_trace_for_repeated_calls(monkeypatch):
  counted = jax.jit(chex.assert_max_traces(beam_lib._decode, n=1), static_argnames=("config",))
  monkeypatch.setattr(beam_lib, "_decode_one", counted)
  rng = np.random.default_rng(7)
  for eps in (0.1, np.float32(0.2), jnp.float32(0.05), np.float64(0.1)):
    transitions, init = synthetic.moving_blob(rng, length=3, height=6, width=6)
    out = dec.decode(transitions.astype(np.float64), init, k=2, eps=eps, fg_threshold=0.5)
    jax.block_until_ready(out)


def drop_table():
  """One pixel, three steps, FG-G now.  Step 0 forks F .4 / D .6; after D the next task forks G .5 / F .5."""
  t = identity_table(3, 1, 1)
  t[0, :, :, fg(G)] = 0
  t[0, :, :, fg(G), fg(F)], t[0, :, :, fg(G), fg(D)] = 0.4, 0.6
  t[1, :, :, fg(D)] = 0
  t[1, :, :, fg(D), fg(G)], t[1, :, :, fg(D), fg(F)] = 0.5, 0.5
  init = np.zeros((1, 1, NUM_ACSS), np.float32)
  init[..., fg(G)] = 1
  return t, init


def test_stop_at_drop_by_hand():
  """One pixel, three steps, FG-G now.  Step 0 forks F .4 / D .6; after D the next task forks G .5 / F .5.
  The paper ranks the whole 3-step sequences: FFF .4 beats DGG and DFF (.3 each).  With stop_at=D the
  drop ends its branch (DDD .6: the probability of what runs up to the drop), and it ranks first."""
  t, init = drop_table()
  paper, _ = both(t, init, k=3, eps=0.1)
  assert [parse_actions("FFF"), parse_actions("DGG"), parse_actions("DFF")] == [list(r) for r in paper.actions]  # tie: G < F
  np.testing.assert_allclose(paper.probs, [0.4, 0.3, 0.3], rtol=1e-5)
  got, want = both(t, init, k=3, eps=0.1, stop_at=D)
  assert_same(got, want)
  assert [list(r) for r in got.actions[:2]] == [parse_actions("DDD"), parse_actions("FFF")]
  np.testing.assert_allclose(got.probs[:2], [0.6, 0.4], rtol=1e-5)
  assert not got.valid[2]
  with pytest.raises(ValueError, match="stop_at"):
    dec.decode(t, init, k=3, stop_at=8)


@pytest.mark.parametrize("seed,fork_at", [(2, "centroid"), (3, "segment")])
def test_stop_at_equals_reference(seed, fork_at):
  transitions, init = synthetic.moving_blob(np.random.default_rng(seed), length=6, height=12, width=10,
                                            fork_rate=0.5)
  got, want = both(transitions, init, k=5, eps=0.1, fork_at=fork_at, stop_at=D)
  assert_same(got, want)


def test_unroll_gives_the_same_result():
  transitions, init = synthetic.moving_blob(np.random.default_rng(5), length=5, height=8, width=8, fork_rate=0.5)
  rolled = dec.decode(transitions, init, k=3, fork_at="segment")
  chex.assert_trees_all_equal(rolled, dec.decode(transitions, init, k=3, fork_at="segment", unroll=True))
  with pytest.raises(ValueError, match="unroll"):
    dec.decode(transitions, init, k=3, unroll=0)


def test_default_formulation_per_backend():
  """``plane_gather="auto"`` is the backend's formulation ("take" on a CPU, "pallas" on a GPU: tests/test_fused.py
  holds the kernel to "take" and the reference); an unknown one is refused."""
  t, s = synthetic.moving_blob(np.random.default_rng(20), length=6, height=10, width=12, fork_rate=0.5)
  options = dict(k=5, eps=0.1, fork_at="segment", stop_at=D)
  chex.assert_trees_all_equal(dec.decode(t, s, **options),
                              dec.decode(t, s, **options, plane_gather=dec.default_plane_gather()))
  assert dec.default_plane_gather("cpu") == "take" and dec.default_plane_gather("gpu") == "pallas"
  assert beam_lib.PLANE_GATHERS == ("take", "pallas")
  with pytest.raises(ValueError, match="plane_gather"):
    dec.decode(t, s, k=3, plane_gather="onehot")


def test_impl_is_set_where_the_config_is_made():
  """``DecodeConfig.impl`` picks the formulation, not the backend the decode happens to run on: the GPU's
  (gathers by jnp.take, products-and-sums, unroll 2) run here with XLA's plane gathers decodes what the
  CPU's does (one-hot matmul gathers and segment sums, unroll 1); None is the default backend's; an unknown
  impl is refused where it is named."""
  t, s = synthetic.moving_blob(np.random.default_rng(21), length=7, height=10, width=12, fork_rate=0.5)
  options = dict(k=5, eps=0.05, fork_at="segment", stop_at=D, distinct_steps=3)
  gpu = dec.DecodeConfig(**options, impl="gpu").resolved()
  assert (gpu.unroll, gpu.plane_gather) == (2, "pallas")
  cpu = dec.DecodeConfig(**options, impl="cpu").resolved()
  assert (cpu.unroll, cpu.plane_gather) == (1, "take")
  assert dec.DecodeConfig(**options).resolved() == dec.DecodeConfig(**options, impl=platform.default_impl()).resolved()
  got, want = dec.decode(t, s, dataclasses.replace(gpu, plane_gather="take")), dec.decode(t, s, cpu)
  # The same rows; the numbers up to the order of float additions (the CPU's segment sums are one matmul).
  np.testing.assert_array_equal(got.actions, want.actions)
  np.testing.assert_array_equal(got.valid, want.valid)
  for name in ("probs", "step_probs", "images", "waypoints"):
    np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-5, atol=1e-6)
  with pytest.raises(ValueError, match="impl"):
    dec.DecodeConfig(impl="tpu")


@pytest.mark.parametrize("fork_at,stop_at", [("centroid", None), ("segment", D)])
def test_propagate_equals_its_numpy_oracle(fork_at, stop_at):
  """``take``'s propagation against ``reference.py`` at its tolerances (the whole decoder)."""
  transitions, init = synthetic.moving_blob(np.random.default_rng(40), length=5, height=9, width=11, fork_rate=0.5)
  options = dict(k=5, eps=0.1, fork_at=fork_at, stop_at=stop_at)
  assert_same(dec.decode(transitions, init, **options, plane_gather="take"),
              dec.decode_reference(transitions, init, **options))


def test_decode_config():
  """One frozen, hashable value: checked when made, the same as the keyword options, an unknown one refused."""
  transitions, init = synthetic.moving_blob(np.random.default_rng(41), length=4, height=6, width=6)
  config = dec.DecodeConfig(k=3, eps=0.05, fork_at="segment", stop_at=D)
  assert config == dec.DecodeConfig(k=np.int64(3), eps=np.float64(0.05), fork_at="segment", stop_at=D)
  assert hash(config) == hash(dec.DecodeConfig(k=3, eps=0.05, fork_at="segment", stop_at=D))
  chex.assert_trees_all_equal(dec.decode(transitions, init, config),
                              dec.decode(transitions, init, k=3, eps=0.05, fork_at="segment", stop_at=D))
  chex.assert_trees_all_equal(dec.decode(transitions, init, config, k=2),
                              dec.decode(transitions, init, k=2, eps=0.05, fork_at="segment", stop_at=D))
  for bad, match in [(dict(k=0), "k must be"), (dict(eps=float("nan")), "eps must be"),
                     (dict(fork_at="edge"), "fork_at must be"), (dict(stop_at=8), "stop_at must be"),
                     (dict(unroll=0), "unroll must be"), (dict(prefix_steps=0), "prefix_steps must be"),
                     (dict(beam_per_state=0), "beam_per_state must be"), (dict(plane_gather="x"), "plane_gather")]:
    with pytest.raises(ValueError, match=match):
      dec.DecodeConfig(**bad)
  with pytest.raises(TypeError, match="unknown decoder option"):
    dec.decode(transitions, init, beam=3)
  with pytest.raises(dataclasses.FrozenInstanceError):
    config.k = 4


def test_select_per_state_equals_a_two_key_sort():
  """The counting selection against ``lax.sort`` on (key, lex rank), ties and invalid entries included."""
  rng = np.random.default_rng(0)
  entries, bps = 3 * NUM_ACTIONS, 3
  cand = rng.choice([0.0, 0.125, 0.25, 0.5], size=(entries, NUM_ACTIONS)).astype(np.float32)  # many ties
  ok = rng.uniform(size=cand.shape) < 0.7
  lex = rng.permutation(entries).astype(np.int32)
  parent, probs, valid = (np.asarray(x) for x in beam_lib.select_per_state(
      jnp.asarray(cand), jnp.asarray(ok), jnp.asarray(lex), bps))
  key = np.where(ok, -cand, 1.0).T
  for a in range(NUM_ACTIONS):
    order = sorted(range(entries), key=lambda e: (key[a, e], lex[e]))[:bps]
    np.testing.assert_array_equal(parent[a * bps:(a + 1) * bps], order)
    np.testing.assert_array_equal(valid[a * bps:(a + 1) * bps], key[a, order] <= 0)
    np.testing.assert_allclose(probs[a * bps:(a + 1) * bps], np.where(key[a, order] <= 0, -key[a, order], 0.0))
  keys = rng.permutation(50).astype(np.int32)
  np.testing.assert_array_equal(np.asarray(beam_lib.lex_ranks(jnp.asarray(keys))), np.argsort(np.argsort(keys)))


def test_deterministic():
  transitions, init = synthetic.moving_blob(np.random.default_rng(8), length=3, height=6, width=6)
  chex.assert_trees_all_equal(dec.decode(transitions, init, k=2), dec.decode(transitions, init, k=2))


def test_bad_inputs_are_refused():
  transitions, init = toy_table()
  with pytest.raises(ValueError, match="init_states"):
    dec.decode(transitions, init[..., :5], k=2)
  with pytest.raises(ValueError, match="transitions"):
    dec.decode(transitions[..., :5], init, k=2)
  with pytest.raises(ValueError, match="beam_per_state"):
    dec.decode(transitions, init, k=9, beam_per_state=1)


# --- prefix probabilities ------------------------------------------------------

def test_prefix_probs_of_the_toy_table_by_hand():
  """GG .5, LL .1875, FF .125, FR .125, LD .0625: after one fork G .5, L .25, F .25, F .25, L .25; after two
  (or more: clipped to L) the whole probabilities; 0 in the invalid rows."""
  t, init = toy_table()
  for m, expected in ((1, [0.5, 0.25, 0.25, 0.25, 0.25, 0.0]), (2, [0.5, 0.1875, 0.125, 0.125, 0.0625, 0.0]),
                      (3, [0.5, 0.1875, 0.125, 0.125, 0.0625, 0.0])):
    got, want = both(t, init, k=6, eps=0.1, prefix_steps=m)
    np.testing.assert_allclose(got.prefix_probs, expected, rtol=1e-6)
    np.testing.assert_allclose(want.prefix_probs, expected, rtol=1e-6)


def test_prefix_probs_after_a_drop_are_the_whole_probability():
  """With stop_at=D a branch that drops at step 0 (DDD .6) has its whole probability after any m forks."""
  t, init = drop_table()
  got, want = both(t, init, k=2, eps=0.1, stop_at=D, prefix_steps=3)
  np.testing.assert_allclose(got.prefix_probs, [0.6, 0.4], rtol=1e-6)
  np.testing.assert_allclose(got.prefix_probs, got.probs, rtol=1e-6)
  np.testing.assert_allclose(want.prefix_probs, got.prefix_probs, rtol=1e-6)


@pytest.mark.parametrize("seed,fork_at,stop_at,m", [(11, "segment", D, 3), (12, "centroid", None, 2),
                                                     (13, "segment", None, 1), (14, "centroid", D, 9)])
def test_prefix_probs_equal_the_reference(seed, fork_at, stop_at, m):
  """The jitted decoder's prefix probabilities are the NumPy reference's (and never below the whole ones)."""
  transitions, init = synthetic.moving_blob(np.random.default_rng(seed), length=6, height=10, width=9,
                                            fork_rate=0.5)
  got, want = both(transitions, init, k=5, eps=0.1, fork_at=fork_at, stop_at=stop_at, prefix_steps=m)
  assert_same(got, want)
  np.testing.assert_allclose(got.prefix_probs, want.prefix_probs, rtol=1e-5, atol=1e-7)
  assert np.all(got.prefix_probs >= got.probs - 1e-7)
  batch = jax.tree.map(np.asarray, dec.decode_batch(transitions[None], init[None], k=5, eps=0.1, fork_at=fork_at,
                                                    stop_at=stop_at, prefix_steps=m))
  np.testing.assert_allclose(batch.prefix_probs[0], got.prefix_probs, rtol=1e-6)
  with pytest.raises(ValueError, match="prefix_steps"):
    dec.decode(transitions, init, k=5, prefix_steps=0)


def test_gather_beams_is_take_bit_for_bit():
  """The CPU's formulation of the planes' entry gathers, one-hot matmuls: the same floats as jnp.take (zeros, small
  normal values and repeated indices included); other axes and integer arrays go through jnp.take."""
  rng = np.random.default_rng(0)
  planes = np.maximum(rng.random((5, 7, 24), dtype=np.float32) ** 8, 1e-30).astype(np.float32)
  planes[0, 0, :4] = 0.0
  index = jnp.asarray(rng.integers(0, 24, size=24), jnp.int32).at[:3].set(5)
  np.testing.assert_array_equal(beam_lib.gather_beams(jnp.asarray(planes), index, axis=-1, matmul=True),
                                np.take(planes, np.asarray(index), axis=-1))
  np.testing.assert_array_equal(beam_lib.gather_beams(jnp.asarray(planes), index[:5] % 5, axis=0, matmul=True),
                                np.take(planes, np.asarray(index[:5]) % 5, axis=0))
  lineage = jnp.arange(24 * 3, dtype=jnp.int32).reshape(3, 24)
  np.testing.assert_array_equal(beam_lib.gather_beams(lineage, index, axis=-1, matmul=True),
                                np.take(np.asarray(lineage), np.asarray(index), axis=-1))


# --- per-step probabilities and the distinct-prefix list --------------------------

def test_step_probs_of_the_toy_table_by_hand():
  """GG .5, LL .1875, FF .125, FR .125, LD .0625: after one fork .5 .25 .25 .25 .25, after two the whole p."""
  t, init = toy_table()
  got, want = both(t, init, k=6, eps=0.1)
  expected = [[0.5, 0.5], [0.25, 0.1875], [0.25, 0.125], [0.25, 0.125], [0.25, 0.0625], [0.0, 0.0]]
  np.testing.assert_allclose(got.step_probs, expected, rtol=1e-6)
  np.testing.assert_allclose(want.step_probs, expected, rtol=1e-6)


def test_step_probs_are_zero_past_a_drop():
  """DDD .6 ends at its first D: P(first 1) = .6, then 0; FFF .4 has .4 at every step."""
  t, init = drop_table()
  got, want = both(t, init, k=2, eps=0.1, stop_at=D)
  np.testing.assert_allclose(got.step_probs, [[0.6, 0.0, 0.0], [0.4, 0.4, 0.4]], rtol=1e-6)
  np.testing.assert_allclose(want.step_probs, got.step_probs, rtol=1e-6)


@pytest.mark.parametrize("seed,fork_at,stop_at,distinct", [(21, "segment", D, None), (22, "centroid", None, None),
                                                           (23, "segment", D, 3), (24, "centroid", None, 1)])
def test_step_probs_equal_the_reference(seed, fork_at, stop_at, distinct):
  """JAX = NumPy per-step probabilities, nonincreasing along a row, with prefix_probs their column m - 1."""
  transitions, init = synthetic.moving_blob(np.random.default_rng(seed), length=7, height=10, width=9,
                                            fork_rate=0.5)
  got, want = both(transitions, init, k=5, eps=0.1, fork_at=fork_at, stop_at=stop_at, distinct_steps=distinct)
  assert_same(got, want)
  np.testing.assert_allclose(got.step_probs, want.step_probs, rtol=1e-5, atol=1e-7)
  assert np.all(np.diff(got.step_probs, axis=1) <= 1e-7)
  assert np.all(got.step_probs[got.valid, 0] > 0) and np.all(got.step_probs[~got.valid] == 0)
  if stop_at is None:   # with stop_at a row that drops early has 0 after its drop, prefix_probs its whole p
    np.testing.assert_allclose(got.prefix_probs, got.step_probs[:, 2], rtol=1e-6)
  batch = jax.tree.map(np.asarray, dec.decode_batch(transitions[None], init[None], k=5, eps=0.1, fork_at=fork_at,
                                                    stop_at=stop_at, distinct_steps=distinct))
  np.testing.assert_allclose(batch.step_probs[0], got.step_probs, rtol=1e-6)


@pytest.mark.parametrize("length,k,eps,seed,m", [
    (4, 5, 0.0, 0, 3), (5, 3, 0.05, 2, 2), (5, 5, 0.02, 3, 3), (4, 8, 0.1, 4, 1), (6, 5, 0.05, 5, 3),
    (3, 5, 0.05, 6, 3)])
def test_distinct_prefixes_equal_brute_force(length, k, eps, seed, m):
  """Where the plain top-k is exact (FG rows shared by all pixels), so is the distinct-prefix list: the k most
  probable m-step prefixes, each completed by its most probable continuation, ranked by probability."""
  transitions, init = synthetic.shared_rows(np.random.default_rng(seed), length=length, height=4, width=4)
  fg_rows, init_fg = transitions[:, 0, 0, FG_OFFSET:, FG_OFFSET:], init[..., FG_OFFSET:].sum((0, 1))
  want_actions, want_probs, want_valid = dec.brute_force_topk(fg_rows, init_fg, k=k, eps=eps, distinct_steps=m)
  got = jax.tree.map(np.asarray, dec.decode(transitions, init, k=k, eps=eps, distinct_steps=m))
  np.testing.assert_array_equal(got.valid, want_valid)
  np.testing.assert_array_equal(got.actions, want_actions)
  np.testing.assert_allclose(got.probs, want_probs, rtol=2e-5)
  prefixes = [tuple(r[:m]) for r, v in zip(got.actions, got.valid) if v]
  assert len(set(prefixes)) == len(prefixes)
  assert np.all(np.diff(got.probs[got.valid]) <= 0)
  if m >= length:   # nothing to make distinct: the plain top-k
    np.testing.assert_array_equal(got.actions, dec.brute_force_topk(fg_rows, init_fg, k=k, eps=eps)[0])


def test_distinct_prefixes_cover_more_next_moves():
  """A run whose end is uncertain: the plain top-3 are FFF with three lengths of the run; the distinct list
  keeps the best of those and adds the other next moves."""
  rng = np.random.default_rng(0)
  transitions, init = synthetic.shared_rows(rng, length=6, height=4, width=4)
  plain = jax.tree.map(np.asarray, dec.decode(transitions, init, k=5, eps=0.0))
  distinct = jax.tree.map(np.asarray, dec.decode(transitions, init, k=5, eps=0.0, distinct_steps=3))
  assert len({tuple(r[:3]) for r in distinct.actions}) >= len({tuple(r[:3]) for r in plain.actions})
  np.testing.assert_array_equal(distinct.actions[0], plain.actions[0])
  with pytest.raises(ValueError, match="distinct_steps"):
    dec.DecodeConfig(distinct_steps=0)


def test_keep_host_memory_sets_glibc_and_changes_no_number():
  """On glibc it is applied (a Linux CI host), and a decode after it is the decode before it, bit for bit."""
  import sys
  t, s = synthetic.moving_blob(np.random.default_rng(22), length=5, height=10, width=12, fork_rate=0.5)
  before = dec.decode(t, s, k=3, fork_at="segment", stop_at=D)
  applied = platform.keep_host_memory()
  if sys.platform.startswith("linux"):
    assert applied, "mallopt refused a setting"
  chex.assert_trees_all_equal(dec.decode(t, s, k=3, fork_at="segment", stop_at=D), before)
