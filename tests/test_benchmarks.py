"""The benchmark scripts' own logic that a GPU result leans on (what they time is timed on the GPU)."""

import numpy as np

from benchmarks import decoder_speed


def _outputs(name, actions, probs):
  return {f"{name}/actions": np.asarray(actions), f"{name}/probs": np.asarray(probs, np.float32),
          f"{name}/images": np.zeros((2, 3, 4, 4), np.float32), f"{name}/waypoints": np.zeros((2, 3, 2), np.float32),
          f"{name}/valid": np.array([True, True])}


def test_compare_outputs_checks_actions_exactly_and_the_rest_within_tolerance():
  name = "bfloat16/unroll_1_cast_slots"   # variant names hold a slash
  base = _outputs(name, [[1, 2, 3], [1, 2, 4]], [0.6, 0.3])
  close = _outputs(name, [[1, 2, 3], [1, 2, 4]], [0.6004, 0.3])
  far = _outputs(name, [[1, 2, 3], [1, 2, 4]], [0.61, 0.3])
  other_actions = _outputs(name, [[1, 2, 3], [1, 2, 5]], [0.6, 0.3])
  assert decoder_speed.compare_outputs(base, close)[name]["within_tolerance"]
  assert not decoder_speed.compare_outputs(base, far)[name]["within_tolerance"]
  report = decoder_speed.compare_outputs(base, other_actions)[name]
  assert not report["actions_and_valid_equal"] and not report["within_tolerance"]
  assert decoder_speed.compare_outputs(base, _outputs("float32/unroll_1", [[0, 0, 0]] * 2, [0, 0])) == {}


def test_plane_layout_probe_arms_compute_the_same_planes():
  """The probe's entry-major arms are beam.propagate's arithmetic with the axes moved: equal planes."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from benchmarks import plane_layout_probe as P  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(1)
  entries = 8 * P.BEAM_PER_STATE
  raw = rng.random((5, 6, 3, entries), np.float32)
  planes = tuple(jnp.asarray(raw[:, :, i] / raw.sum(2)) for i in range(3))
  t = rng.random((5, 6, 10, 10), np.float32)
  t = jnp.asarray(t / t.sum(-1, keepdims=True))
  parent = jnp.asarray(rng.integers(0, entries, entries), jnp.int32)
  arms = P.arms()
  want = arms["pixel_take"](planes, parent, t)
  for name in ("pixel_onehot", "entry_t", "entry"):
    given = planes if name.startswith("pixel") else tuple(jnp.moveaxis(x, -1, 0) for x in planes)
    got = jax.jit(arms[name])(given, parent, t)
    if not name.startswith("pixel"):
      got = tuple(jnp.moveaxis(x, 0, -1) for x in got)
    for a, b in zip(got, want):
      np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
  # The centroid arms (the Pallas kernel at two tile sizes, interpreted here, and its XLA counterpart).
  with_centroid = jax.jit(arms["pixel_onehot_centroid"])(planes, parent, t)
  for name in ("pallas_t32_w4", "pallas_t16_w2"):
    got = jax.jit(arms[name])(planes, parent, t)
    for a, b in zip(got, with_centroid):
      np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
  assert float(jnp.max(with_centroid[3])) > 0
