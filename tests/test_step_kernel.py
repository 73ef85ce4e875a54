"""A decoder step as one Pallas kernel (``plane_gather="kernel"``): interpreted here, lowered for Triton too.

The same suggestions as XLA's steps (``"take"``) up to the order of float additions, and exact where the
decoder is exact (brute force over shared FG rows) and against the NumPy reference.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sats_jax import decode as dec
from sats_jax.actions import ACTION_INDEX, FG_OFFSET
from sats_jax.decode import beam as beam_lib
from sats_jax.decode import step_kernel, synthetic

D = ACTION_INDEX["D"]
KERNEL = dict(plane_gather="kernel")


def _assert_near(got, want):
  np.testing.assert_array_equal(got.actions, want.actions)
  np.testing.assert_array_equal(got.valid, want.valid)
  np.testing.assert_allclose(got.probs, want.probs, rtol=1e-6, atol=1e-9)
  np.testing.assert_allclose(got.images, want.images, atol=1e-6)
  np.testing.assert_allclose(got.waypoints, want.waypoints, atol=1e-5)
  np.testing.assert_allclose(got.step_probs, want.step_probs, rtol=1e-6, atol=1e-9)
  np.testing.assert_allclose(got.prefix_probs, want.prefix_probs, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("fork_at,stop_at,distinct", [("centroid", None, None), ("segment", D, 3),
                                                      ("centroid", D, 2), ("segment", None, None)])
def test_kernel_decode_equals_take_and_reference(fork_at, stop_at, distinct):
  """One robot and a batch of two (the kernel vmapped: a grid axis per robot); 120 pixels over 4 tiles."""
  pairs = [synthetic.moving_blob(np.random.default_rng(40 + i), length=6, height=10, width=12, fork_rate=0.5)
           for i in range(2)]
  t, s = np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
  options = dict(k=5, eps=0.1, fork_at=fork_at, stop_at=stop_at, distinct_steps=distinct)
  _assert_near(dec.decode(t[0], s[0], **options, **KERNEL), dec.decode(t[0], s[0], **options, plane_gather="take"))
  _assert_near(dec.decode_batch(t, s, **options, **KERNEL), dec.decode_batch(t, s, **options, plane_gather="take"))
  ref = dec.decode_reference(t[1], s[1], **options)
  got = dec.decode(t[1], s[1], **options, **KERNEL)
  np.testing.assert_array_equal(got.actions, ref.actions)
  np.testing.assert_allclose(got.probs, ref.probs, rtol=1e-5, atol=1e-7)
  np.testing.assert_allclose(got.images, ref.images, atol=1e-5)
  np.testing.assert_allclose(got.waypoints, ref.waypoints, atol=1e-4)


@pytest.mark.parametrize("length,k,eps,seed,m", [(4, 5, 0.0, 0, None), (5, 2, 0.02, 3, None), (4, 8, 0.15, 4, None),
                                                 (5, 3, 0.05, 2, 2), (6, 5, 0.05, 5, 3)])
def test_kernel_equals_brute_force(length, k, eps, seed, m):
  """Exact where the beam is (FG rows shared by all pixels): 16, 24, 40 and 64 entries (no padded lane)."""
  transitions, init = synthetic.shared_rows(np.random.default_rng(seed), length=length, height=4, width=4)
  fg_rows, init_fg = transitions[:, 0, 0, FG_OFFSET:, FG_OFFSET:], init[..., FG_OFFSET:].sum((0, 1))
  want_actions, want_probs, want_valid = dec.brute_force_topk(fg_rows, init_fg, k=k, eps=eps, distinct_steps=m)
  got = dec.decode(transitions, init, k=k, eps=eps, distinct_steps=m, **KERNEL)
  np.testing.assert_array_equal(got.valid, want_valid)
  np.testing.assert_array_equal(got.actions, want_actions)
  np.testing.assert_allclose(got.probs, want_probs, rtol=2e-5)


@pytest.mark.parametrize("fork_at,stop_at", [("centroid", None), ("segment", D)])
def test_kernel_short_horizons(fork_at, stop_at):
  """L = 1 (no step: no kernel runs), L = 2 (only the first step's kernel) and L = 3 (one step in the scan)."""
  t, s = synthetic.moving_blob(np.random.default_rng(7), length=3, height=6, width=6, fork_rate=0.5)
  options = dict(k=3, eps=0.1, fork_at=fork_at, stop_at=stop_at)
  for length in (1, 2, 3):
    _assert_near(dec.decode(t[:length], s, **options, **KERNEL),
                 dec.decode(t[:length], s, **options, plane_gather="take"))


@pytest.mark.parametrize("programs", [1, 3, 64])
def test_kernel_programs_split_the_pixels(programs):
  """However many programs share a step's pixels (one, a count that leaves the last one short, more than the
  tiles), every plane is written and the sums are whole."""
  t, s = synthetic.moving_blob(np.random.default_rng(3), length=4, height=9, width=11, fork_rate=0.5)
  config = beam_lib.static_config(dec.DecodeConfig(k=3, fork_at="segment", stop_at=D, impl="cpu", **KERNEL),
                                  t.shape, s.shape)
  want = dec.decode(t, s, k=3, fork_at="segment", stop_at=D, plane_gather="take")
  with pytest.MonkeyPatch.context() as patch:
    patch.setattr(step_kernel, "PROGRAMS", programs)
    # a new function per case: no trace cached with another count
    got = jax.jit(lambda *a: beam_lib._decode(*a, config=config))(  # pylint: disable=protected-access
        jnp.asarray(t), jnp.asarray(s), jnp.float32(0.1), jnp.float32(dec.FG_THRESHOLD))
  _assert_near(got, want)


def test_kernel_lowers_for_triton():
  """The decode as a GPU builds it: Pallas' Triton lowering of every step (no GPU needed to lower), one robot
  and vmapped as decode_batch, with the assistant's rules (two phases: 2 + 17 steps of kernels)."""
  t, s = synthetic.moving_blob(np.random.default_rng(1), length=20, height=16, width=16, fork_rate=0.5)
  config = beam_lib.static_config(dec.DecodeConfig(k=5, fork_at="segment", stop_at=D, distinct_steps=3,
                                                   impl="gpu", **KERNEL), t.shape, s.shape)
  one = lambda t, s: beam_lib._decode(t, s, jnp.float32(0.1), jnp.float32(0.5), config=config)  # noqa: E731  # pylint: disable=protected-access
  for fn, args in ((one, (t, s)), (jax.vmap(one), (np.stack([t, t]), np.stack([s, s])))):
    text = jax.jit(fn).trace(*args).lower(lowering_platforms=("cuda",)).as_text()
    # at least the first step of each phase and one scan body each
    assert text.count("sats_decoder_whole_step") >= 4   # noqa: PLR2004
