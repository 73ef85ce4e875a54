"""The decoder step's Pallas kernel (``plane_gather="pallas"``): interpreted here, lowered for Triton too."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sats_jax import decode as dec
from sats_jax.actions import ACTION_INDEX
from sats_jax.decode import beam as beam_lib
from sats_jax.decode import fused, synthetic
from unittest import mock

D = ACTION_INDEX["D"]


def _inputs(height=7, width=9, beam_per_state=3, length=4, seed=0):
  """Random planes (summing to 1 per pixel), transitions and parents: 63 pixels (not a multiple of
  fused.TILE) and 24 entries (padded to 32 lanes)."""
  rng = np.random.default_rng(seed)
  entries = 8 * beam_per_state
  t = rng.random((length, height, width, 10, 10)).astype(np.float32)
  t /= t.sum(-1, keepdims=True)
  planes = rng.random((3, height, width, entries)).astype(np.float32)
  planes[2] *= rng.random((height, width, entries)) < 0.5   # zero FG in places: conditioning's Z = 0 branch too
  planes /= planes.sum(0)
  parent = rng.integers(0, entries, entries).astype(np.int32)
  return planes, parent, t


def _xla(planes, parent, t, j, threshold, beam_per_state):
  take = lambda x: jnp.take(x, parent, axis=-1)   # noqa: E731
  bg, ra, fg = beam_lib.propagate(*(take(x) for x in planes), parent, t[j], beam_per_state)
  centroid, mass = beam_lib.segment_centroid(fg, jnp.full((parent.shape[0], 2), -1.0), threshold, with_mass=True)
  return bg, ra, fg, mass, centroid


def _fused(planes, parent, t, j, threshold, beam_per_state):
  bg, ra, fg, mass, moments, seg, trace = fused.step_planes(*planes, parent, t, j, threshold, beam_per_state)
  assert seg is None and trace is None
  return bg, ra, fg, mass, beam_lib.mean_over_mass(moments, mass, jnp.full((parent.shape[0], 2), -1.0))


@pytest.mark.parametrize("j", [0, 3])
def test_step_planes_equal_propagate_and_centroid(j):
  planes, parent, t = _inputs()
  want = jax.jit(_xla, static_argnums=5)(planes, parent, t, j, jnp.float32(0.3), 3)
  got = jax.jit(_fused, static_argnums=5)(planes, parent, t, jnp.int32(j), jnp.float32(0.3), 3)
  for name, a, b in zip(("bg", "ra", "fg", "mass", "centroid"), got, want):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6, err_msg=name)
  assert float(jnp.max(want[3])) > 0   # some segments are not empty


@pytest.mark.parametrize("j", [1, 3])   # 3: the last step (its next sums read the last transitions)
def test_step_planes_next_segment_sums(j):
  planes, parent, t = _inputs()
  threshold = jnp.float32(0.3)
  *_, seg, _ = fused.step_planes(*planes, parent, t, jnp.int32(j), threshold, 3, next_segment_sums=True)
  fg = _xla(planes, parent, t, j, threshold, 3)[2]
  want = beam_lib.segment_sums(beam_lib.segment_weight(fg, threshold), t[min(j + 1, 3)], 3)
  np.testing.assert_allclose(seg, want, rtol=1e-5, atol=1e-6)
  assert float(jnp.max(want)) > 0


@pytest.mark.parametrize("segment", [False, True])
def test_step_planes_write_their_row_of_the_trace(segment):
  """With a trace, the kernel writes the children's FG planes into row j (entries :E) and leaves every other
  element as it was; under vmap too (decode_batch's)."""
  pairs = [_inputs(seed=s) for s in (3, 4)]
  planes = np.stack([p[0] for p in pairs], 1)
  parent, t = np.stack([p[1] for p in pairs]), np.stack([p[2] for p in pairs])
  entries, pixels = parent.shape[1], 7 * 9
  before = np.random.default_rng(5).random((2, 4, pixels, entries + 8)).astype(np.float32)   # E' > E

  def step(planes, parent, t, trace):
    out = fused.step_planes(*planes, parent, t, jnp.int32(2), jnp.float32(0.3), 3, next_segment_sums=segment,
                            trace=trace)
    return out[2], out[-1]

  fg, trace = jax.jit(jax.vmap(step, (1, 0, 0, 0)))(planes, parent, t, before)
  want = before.copy()
  want[:, 2, :, :entries] = np.asarray(fg).reshape(2, pixels, entries)
  np.testing.assert_array_equal(trace, want)
  with pytest.raises(ValueError, match="trace must be"):
    fused.step_planes(*planes[:, 0], parent[0], t[0], jnp.int32(2), jnp.float32(0.3), 3, trace=before[0, :, :, :4])
  started = fused.start_trace(jnp.asarray(planes[2, 0]), 4, entries + 8)
  assert started.shape == (4, pixels, entries + 8)
  np.testing.assert_array_equal(started[0, :, :entries], planes[2, 0].reshape(pixels, entries))


def test_step_planes_under_vmap():
  pairs = [_inputs(seed=s) for s in (1, 2)]
  planes = np.stack([p[0] for p in pairs], 1)
  parent, t = np.stack([p[1] for p in pairs]), np.stack([p[2] for p in pairs])
  got = jax.vmap(_fused, (1, 0, 0, None, None, None))(planes, parent, t, jnp.int32(2), jnp.float32(0.3), 3)
  for i in range(2):
    want = _xla(planes[:, i], parent[i], t[i], 2, jnp.float32(0.3), 3)
    for a, b in zip(got, want):
      np.testing.assert_allclose(a[i], b, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("height,width,beam_per_state", [(7, 9, 3), (8, 8, 5), (3, 5, 1), (1, 1, 2)])
def test_kernel_indices_stay_in_range(height, width, beam_per_state):
  """The kernel run program by program on NumPy arrays as its refs: NumPy raises IndexError on an index out of
  range, where the interpreter clamps loads and drops stores (and a GPU would read or write past a buffer).
  Every plane element is written, with the XLA step's numbers; 63, 64, 15 and 1 pixels; 24, 40, 8, 16 entries."""
  planes, parent, t = _inputs(height=height, width=width, beam_per_state=beam_per_state, length=3)
  pixels, entries = height * width, 8 * beam_per_state
  lanes, tiles = fused._lanes(entries), -(-pixels // fused.TILE)   # pylint: disable=protected-access
  outs = [np.full((pixels, entries), np.nan, np.float32) for _ in range(3)]
  sums, seg = np.full((tiles, 3, lanes), np.nan, np.float32), np.full((tiles, 8, lanes), np.nan, np.float32)
  trace = np.full((3, pixels, entries), np.nan, np.float32)
  refs = [np.array([1], np.int32), np.array([0.3], np.float32), parent,
          *(p.reshape(pixels, entries) for p in planes), t.reshape(3, pixels, 10, 10), trace, *outs, sums, seg, trace]
  for i in range(tiles):
    with mock.patch.object(fused.pl, "program_id", lambda axis, i=i: jnp.int32(i)):
      fused._kernel(*refs, num_pixels=pixels, width=width, beam_per_state=beam_per_state,  # pylint: disable=protected-access
                    tile=fused.TILE, segment=True, trace=True)
  want = _xla(planes, parent, t, 1, jnp.float32(0.3), beam_per_state)
  for got, x in zip(outs, want[:3]):
    np.testing.assert_allclose(got, np.asarray(x).reshape(pixels, entries), rtol=1e-6, atol=1e-7)   # no NaN left
  np.testing.assert_allclose(sums[:, 0, :entries].sum(0), want[3], rtol=1e-5, atol=1e-7)
  assert not np.isnan(seg).any()
  np.testing.assert_array_equal(trace[1], outs[2])     # the trace's row 1: the FG planes
  assert np.isnan(trace[[0, 2]]).all()                  # and nothing else


def test_step_planes_lower_for_triton():
  """The kernel as the GPU builds it: Pallas' Triton lowering (no GPU needed to lower), vmapped as decode_batch."""
  planes, parent, t = _inputs(height=8, width=8, beam_per_state=5)
  trace = np.zeros((t.shape[0], 64, parent.shape[0]), np.float32)
  fn = lambda *a: fused.step_planes(*a[:-1], jnp.int32(1), jnp.float32(0.3), 5, next_segment_sums=True,  # noqa: E731
                                    trace=a[-1], interpret=False)
  lowered = jax.jit(jax.vmap(fn)).trace(*(np.stack([x, x]) for x in (*planes, parent, t, trace))).lower(
      lowering_platforms=("cuda",))
  assert "triton" in lowered.as_text()
  started = jax.jit(jax.vmap(lambda fg: fused.start_trace(fg, 4, 48, interpret=False))).trace(
      np.stack([planes[2], planes[2]])).lower(lowering_platforms=("cuda",))
  assert "sats_decoder_trace" in started.as_text()


@pytest.mark.parametrize("fork_at,stop_at,distinct,beam_per_state", [
    ("centroid", None, None, None), ("segment", D, 3, None), ("centroid", D, None, None), ("segment", None, None, None),
    ("segment", D, 1, 2), ("centroid", None, 2, 7)])   # the trace as wide as the wider phase's beam
def test_pallas_decode_equals_take_and_reference(fork_at, stop_at, distinct, beam_per_state):
  pairs = [synthetic.moving_blob(np.random.default_rng(40 + i), length=6, height=10, width=12, fork_rate=0.5)
           for i in range(2)]
  t, s = np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
  options = dict(k=5, eps=0.1, fork_at=fork_at, stop_at=stop_at, distinct_steps=distinct, beam_per_state=beam_per_state)
  for got, want in [(dec.decode(t[0], s[0], **options, plane_gather="pallas"), dec.decode(t[0], s[0], **options)),
                    (dec.decode_batch(t, s, **options, plane_gather="pallas"),
                     dec.decode_batch(t, s, **options, plane_gather="take"))]:
    np.testing.assert_array_equal(got.actions, want.actions)
    np.testing.assert_array_equal(got.valid, want.valid)
    np.testing.assert_allclose(got.probs, want.probs, rtol=1e-6)
    np.testing.assert_allclose(got.images, want.images, atol=1e-6)
    np.testing.assert_allclose(got.waypoints, want.waypoints, atol=1e-5)
    np.testing.assert_allclose(got.step_probs, want.step_probs, rtol=1e-6)
  ref = dec.decode_reference(t[1], s[1], **options)
  got = dec.decode(t[1], s[1], **options, plane_gather="pallas")
  np.testing.assert_array_equal(got.actions, ref.actions)
  np.testing.assert_allclose(got.probs, ref.probs, rtol=1e-5, atol=1e-7)
  np.testing.assert_allclose(got.images, ref.images, atol=1e-5)
  np.testing.assert_allclose(got.waypoints, ref.waypoints, atol=1e-4)


@pytest.mark.parametrize("fork_at,stop_at", [("centroid", None), ("segment", D)])
def test_pallas_short_horizons(fork_at, stop_at):
  """L = 1 (no step: the scan's body is still traced and carries the segment sums) and L = 2 (one step)."""
  t, s = synthetic.moving_blob(np.random.default_rng(7), length=2, height=6, width=6, fork_rate=0.5)
  options = dict(k=3, eps=0.1, fork_at=fork_at, stop_at=stop_at)
  for length in (1, 2):
    got, want = dec.decode(t[:length], s, **options, plane_gather="pallas"), dec.decode(t[:length], s, **options)
    np.testing.assert_array_equal(got.actions, want.actions)
    np.testing.assert_allclose(got.probs, want.probs, rtol=1e-6)
    np.testing.assert_allclose(got.images, want.images, atol=1e-6)
    np.testing.assert_allclose(got.waypoints, want.waypoints, atol=1e-5)
