"""Tests of the network N and its loss: shapes, stochastic rows, the split API, hand-checked losses.

The ``paper`` config is only ever traced (``jax.eval_shape``), never run on the CPU.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sats_jax.actions import FG_OFFSET, NUM_ACSS, NUM_ACTIONS
from sats_jax.model import configs as C
from sats_jax.model import evaluate as E
from sats_jax.model import input_pipeline as I
from sats_jax.model import losses
from sats_jax.model import network as N

TINY = C.get_config("small", image_size=16, c=3, L=4, conv_features=4, mlp_features=16, visual_features=8,
                    lstm_layers=2, lstm_features=16).model
S = NUM_ACSS


def _apply(config, params, frames, actions):
  return N.SatsNetwork(config).apply({"params": params}, frames, actions)


@functools.lru_cache(maxsize=None)
def _forward(config):
  """The jitted forward of one example (the eager one is slow on the CPU)."""
  return jax.jit(functools.partial(_apply, config))


def _random_params(config, seed=0):
  """Params of the right shapes drawn by NumPy (compiling the initialisers costs seconds on a CPU)."""
  rng = np.random.default_rng(seed)
  shapes = jax.eval_shape(lambda k: N.init_params(config, k), jax.random.key(0))
  scale = lambda s: 1.0 / np.sqrt(max(int(np.prod(s.shape[:-1])), 1))
  return jax.tree.map(lambda s: (scale(s) * rng.normal(size=s.shape)).astype(np.float32), shapes)


@pytest.fixture(scope="module")
def tiny_params():
  return _random_params(TINY)


@pytest.fixture(scope="module")
def tiny_example():
  batch = I.synthetic_batch(TINY, 1, seed=3)
  return batch["obs_frames"][0], batch["obs_actions"][0]


def test_paper_shapes_without_compute():
  config = C.get_config("paper").model
  assert (config.image_size, config.c, config.L) == ((64, 64), 10, 20)
  params = jax.eval_shape(lambda k: N.init_params(config, k), jax.random.key(0))
  # The paper's layers: 3 conv 5x5x128, MLP 2048 -> 96, LSTM 4 x 512 on 96 + 8 inputs, 3 deconvs.
  enc, rec, dec = params["encoder"], params["recurrent"], params["decoder"]
  assert enc["conv0"]["kernel"].shape == (5, 5, 3, 128)
  assert enc["conv2"]["kernel"].shape == (5, 5, 128, 128)
  assert enc["mlp_hidden"]["kernel"].shape == (8 * 8 * 128, 2048)
  assert enc["mlp_out"]["kernel"].shape == (2048, 96)
  assert sorted(k for k in rec if k.startswith("cells")) == [f"cells_{i}" for i in range(4)]
  assert rec["cells_0"]["ii"]["kernel"].shape == (96 + NUM_ACTIONS, 512)
  assert rec["action_head"]["kernel"].shape == (512, NUM_ACTIONS)
  assert dec["mlp_hidden"]["kernel"].shape == (512, 2048)
  assert dec["mlp_out"]["kernel"].shape == (2048, 96)
  assert dec["deconv0"]["kernel"].shape == (5, 5, 128, 128)
  assert dec["deconv2"]["kernel"].shape == (5, 5, 128, S * S)
  assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(params))
  assert 28e6 < N.param_count(params) < 29e6
  frames, actions = N.example_inputs(config)
  for dtype, logits_dtype in (("float32", jnp.float32), ("bfloat16", jnp.bfloat16)):
    cfg = dataclasses.replace(config, dtype=dtype)
    action_logits, transition_logits = jax.eval_shape(
        lambda p, f, a, cfg=cfg: _apply(cfg, p, f, a), params, frames, actions)
    assert action_logits.shape == (20, NUM_ACTIONS) and action_logits.dtype == jnp.float32
    assert transition_logits.shape == (20, 64, 64, S, S) and transition_logits.dtype == logits_dtype
  # The split API (encode a frame, one LSTM step, predict) has the same shapes.
  model = N.SatsNetwork(config)
  features = jax.eval_shape(lambda p, f: model.apply({"params": p}, f, method=model.encode), params, frames)
  assert features.shape == (10, 96)
  carry = N.initial_carry(config)
  carry2 = jax.eval_shape(lambda p, c, x: model.apply({"params": p}, c, x, jnp.int32(1), method=model.observe),
                          params, carry, jax.ShapeDtypeStruct((96,), jnp.float32))
  assert jax.tree.map(lambda x: x.shape, carry2) == jax.tree.map(lambda x: x.shape, carry)
  outs = jax.eval_shape(lambda p, c: model.apply({"params": p}, c, method=model.predict), params, carry)
  assert outs[1].shape == (20, 64, 64, S, S)


def test_small_config_runs_and_rows_are_stochastic():
  config = C.get_config("small").model
  assert config.image_size == (32, 32) and (config.c, config.L, config.lstm_layers) == (10, 20, 4)
  params = _random_params(config)
  batch = I.synthetic_batch(config, 1, seed=0)
  action_logits, transition_logits = _forward(config)(params, batch["obs_frames"][0], batch["obs_actions"][0])
  assert action_logits.shape == (20, NUM_ACTIONS)
  assert transition_logits.shape == (20, 32, 32, S, S)
  probs = np.asarray(N.transition_probs(transition_logits))
  np.testing.assert_allclose(probs.sum(-1), 1.0, atol=1e-5)
  assert probs.min() >= 0.0
  assert np.isfinite(np.asarray(action_logits)).all()


def test_split_api_equals_call(tiny_params, tiny_example):
  frames, actions = tiny_example
  model = N.SatsNetwork(TINY)
  want = _forward(TINY)(tiny_params, frames, actions)
  features = model.apply({"params": tiny_params}, frames, method=model.encode)
  carry = N.initial_carry(TINY)
  for i in range(TINY.c):  # one new frame at a time, as an online caller would
    one = model.apply({"params": tiny_params}, frames[i:i + 1], method=model.encode)[0]
    np.testing.assert_allclose(one, features[i], rtol=1e-5, atol=1e-6)
    carry = model.apply({"params": tiny_params}, carry, one, actions[i], method=model.observe)
  got = model.apply({"params": tiny_params}, carry, method=model.predict)
  for g, w in zip(got, want):
    np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-5)
  assert want[1].shape == (TINY.L, 16, 16, S, S)


def test_batched_by_vmap_equals_one_by_one(tiny_params):
  batch = I.synthetic_batch(TINY, 3, seed=5)
  fn = jax.jit(jax.vmap(functools.partial(_apply, TINY), in_axes=(None, 0, 0)))
  action_logits, _ = fn(tiny_params, batch["obs_frames"], batch["obs_actions"])
  for b in range(3):
    one, _ = _forward(TINY)(tiny_params, batch["obs_frames"][b], batch["obs_actions"][b])
    np.testing.assert_allclose(action_logits[b], one, rtol=1e-4, atol=1e-5)


def test_bf16_compute_keeps_float32_params(tiny_params, tiny_example):
  cfg = dataclasses.replace(TINY, dtype="bfloat16")
  params = jax.eval_shape(lambda k: N.init_params(cfg, k), jax.random.key(0))
  assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(params))
  frames, actions = tiny_example
  a16, t16 = _forward(cfg)(tiny_params, frames, actions)
  a32, t32 = _forward(TINY)(tiny_params, frames, actions)
  assert t16.dtype == jnp.bfloat16 and a16.dtype == jnp.float32
  np.testing.assert_allclose(np.asarray(t16, np.float32), t32, atol=0.1)
  np.testing.assert_allclose(N.transition_probs(t16).sum(-1), 1.0, atol=1e-5)


@pytest.mark.parametrize("kernel", [1, 2, 3, 4, 5])
def test_subpixel_conv_transpose_is_flax_conv_transpose(kernel):
  """Same params (names, shapes, init) and the same output as nn.ConvTranspose(stride 2, SAME), to float32 rounding."""
  import flax.linen as nn
  x = jax.random.normal(jax.random.key(kernel), (2, 3, 5, 7, 6))   # two batch axes, odd and non-square maps
  ref = nn.ConvTranspose(4, (kernel, kernel), strides=(2, 2), padding="SAME")
  new = N.SubpixelConvTranspose(4, (kernel, kernel))
  params = ref.init(jax.random.key(0), x)
  for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(new.init(jax.random.key(0), x))):
    np.testing.assert_array_equal(a, b)
  params = jax.tree.map(lambda a: a + jax.random.normal(jax.random.key(1), a.shape), params)  # a nonzero bias
  want, got = ref.apply(params, x), new.apply(params, x)
  assert got.shape == want.shape == (2, 3, 10, 14, 4)
  np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("kernel", [2, 3, 5])
@pytest.mark.parametrize("im2col", [False, True])
def test_phase_softmax_is_the_softmax_of_the_logits(kernel, im2col):
  """softmax_states: the layer's [S, S] outputs per pixel, row-softmaxed before the depth-to-space, are
  transition_probs of the plain layer's logits (the same params), to the order of the sums."""
  x = jax.random.normal(jax.random.key(kernel), (2, 3, 5, 7, 6))
  plain = N.SubpixelConvTranspose(9, (kernel, kernel), im2col=im2col)
  params = plain.init(jax.random.key(0), x)
  params = jax.tree.map(lambda a: 3 * a + jax.random.normal(jax.random.key(1), a.shape), params)
  logits = plain.apply(params, x).reshape(2, 3, 10, 14, 3, 3)
  got = N.SubpixelConvTranspose(9, (kernel, kernel), im2col=im2col, softmax_states=3).apply(params, x)
  assert got.shape == (2, 3, 10, 14, 3, 3) and got.dtype == jnp.float32
  want = np.asarray(logits, np.float64)
  want = np.exp(want - want.max(-1, keepdims=True))
  np.testing.assert_allclose(got, want / want.sum(-1, keepdims=True), rtol=1e-5, atol=1e-6)
  with pytest.raises(ValueError, match="softmax_states=2 needs features = 4"):
    N.SubpixelConvTranspose(9, (kernel, kernel), softmax_states=2).apply(params, x)


@pytest.mark.parametrize("phase_softmax", [False, True])
def test_predict_probs_is_transition_probs_of_the_logits(tiny_params, tiny_example, phase_softmax, monkeypatch):
  """SatsNetwork(probs=True) gives transition_probs of its logits under either formulation of the impl."""
  from sats_jax import platform
  impl = platform.default_impl()
  monkeypatch.setitem(platform.FASTEST, impl, dataclasses.replace(platform.FASTEST[impl], phase_softmax=phase_softmax))
  frames, actions = tiny_example
  model = N.SatsNetwork(TINY)
  a, logits = model.apply({"params": tiny_params}, frames, actions)
  a2, probs = model.apply({"params": tiny_params}, frames, actions, probs=True)
  np.testing.assert_array_equal(a, a2)
  assert probs.dtype == jnp.float32 and probs.shape == logits.shape
  np.testing.assert_allclose(probs, N.transition_probs(logits), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
@pytest.mark.parametrize("kernel,padding", [((1, 1), ((0, 0), (0, 0))), ((2, 3), ((0, 1), (1, 1))),
                                            ((3, 3), ((1, 1), (2, 0)))])
def test_stride1_conv_is_lax_conv(kernel, padding, dtype):
  """The CPU's im2col matmul computes what lax.conv_general_dilated does (the GPU's path), to float rounding."""
  x = jax.random.normal(jax.random.key(0), (3, 6, 5, 4)).astype(dtype)
  k = jax.random.normal(jax.random.key(1), kernel + (4, 7)).astype(dtype)
  want = jax.lax.conv_general_dilated(x, k, (1, 1), padding, dimension_numbers=("NHWC", "HWIO", "NHWC"))
  got = N.stride1_conv(x, k, padding, im2col=True)
  assert got.shape == want.shape and got.dtype == want.dtype
  tol = 5e-2 if dtype == "bfloat16" else 1e-5
  np.testing.assert_allclose(np.asarray(got, np.float32), np.asarray(want, np.float32), rtol=tol, atol=tol)


def test_subpixel_taps_by_hand():
  # 5x5, 'SAME' (lax pads the dilated input by 3 low): even outputs read taps 1, 3 at offsets -1, 0;
  # odd outputs taps 0, 2, 4 at -1, 0, +1 (5 marks no tap).
  taps, lo = N.subpixel_taps(5)
  np.testing.assert_array_equal(taps, [[1, 0], [3, 2], [5, 4]])
  assert lo == 1


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_fused_lstm_cell_is_flax_optimized_lstm_cell(dtype):
  import flax.linen as nn
  carry = (0.3 * jax.random.normal(jax.random.key(1), (2, 16)), 0.3 * jax.random.normal(jax.random.key(2), (2, 16)))
  x = jax.random.normal(jax.random.key(3), (2, 5)).astype(dtype)
  ref = nn.OptimizedLSTMCell(16, dtype=jnp.dtype(dtype))
  new = N.FusedLSTMCell(16, dtype=jnp.dtype(dtype))
  params = ref.init(jax.random.key(0), carry, x)
  assert jax.tree.structure(params) == jax.tree.structure(new.init(jax.random.key(0), carry, x))
  for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(new.init(jax.random.key(0), carry, x))):
    np.testing.assert_array_equal(a, b)
  params = jax.tree.map(lambda a: a + 0.3 * jax.random.normal(jax.random.key(4), a.shape), params)
  tol = dict(rtol=1e-6, atol=1e-6) if dtype == "float32" else dict(rtol=0, atol=3e-2)
  for a, b in zip(jax.tree.leaves(new.apply(params, carry, x)), jax.tree.leaves(ref.apply(params, carry, x))):
    np.testing.assert_allclose(np.asarray(a, np.float32), np.asarray(b, np.float32), **tol)


@pytest.mark.parametrize("dtype,rows", [("bfloat16", 2), ("float32", 1)])
def test_vector_matmul_rows(dtype, rows):
  """A 1-D matmul: 2 equal rows for 16-bit compute by default (a GEMM on a GPU), the vector in float32;
  any row count gives the vector's product (to the dtype's rounding), and 2-D inputs are left alone."""
  x = jax.random.normal(jax.random.key(0), (24,)).astype(dtype)
  kernel = jax.random.normal(jax.random.key(1), (24, 40)).astype(dtype)

  def lhs_shapes(x, rows=None):
    return [eqn.invars[0].aval.shape for eqn in jax.make_jaxpr(lambda a, b: N.vector_matmul(a, b, rows))(
        x, kernel).jaxpr.eqns if eqn.primitive.name == "dot_general"]

  assert lhs_shapes(x) == [(rows, 24) if rows > 1 else (24,)]
  assert lhs_shapes(x, 3) == [(3, 24)]
  want = np.asarray(jnp.dot(x.astype(jnp.float32), kernel.astype(jnp.float32)))
  tol = dict(rtol=1e-5, atol=1e-5) if dtype == "float32" else dict(rtol=0, atol=0.25)
  for forced in (None, 1, 2, 3):
    np.testing.assert_allclose(np.asarray(N.vector_matmul(x, kernel, forced), np.float32), want, **tol)
  assert lhs_shapes(x[None].repeat(3, 0), 2) == [(3, 24)]


def test_vector_matmul_rows_is_a_config_option(tiny_params, tiny_example):
  """``ModelConfig.vector_matmul_rows`` reaches the LSTM cells: another program, the same outputs."""
  frames, actions = tiny_example
  forced = dataclasses.replace(TINY, vector_matmul_rows=3)
  assert C.incompatible_fields(TINY, forced) == []
  apply = lambda cfg: N.SatsNetwork(cfg).apply({"params": tiny_params}, frames, actions)  # noqa: E731
  assert str(jax.make_jaxpr(lambda: apply(forced))()) != str(jax.make_jaxpr(lambda: apply(TINY))())
  for got, want in zip(apply(forced), apply(TINY)):
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-5)
  with pytest.raises(ValueError, match="vector_matmul_rows"):
    dataclasses.replace(TINY, vector_matmul_rows=0).validate()


def test_inference_params_change_nothing_under_bfloat16(tiny_params, tiny_example):
  """Params cast once to bfloat16 give the bits that float32 params give under bfloat16 compute."""
  cfg = dataclasses.replace(TINY, dtype="bfloat16")
  cast = N.inference_params(tiny_params, cfg)
  assert all(x.dtype == jnp.bfloat16 for x in jax.tree.leaves(cast))
  assert all(N.PACKED_KERNEL in cast["recurrent"][f"cells_{i}"] for i in range(TINY.lstm_layers))
  frames, actions = tiny_example
  for a, b in zip(_forward(cfg)(cast, frames, actions), _forward(cfg)(tiny_params, frames, actions)):
    np.testing.assert_array_equal(np.asarray(a, np.float32), np.asarray(b, np.float32))
  # float32: nothing cast, the kernels packed; the packed kernel is what the cell uses (zeroing it changes the output)
  packed = N.inference_params(tiny_params, TINY)
  for a, b in zip(_forward(TINY)(packed, frames, actions), _forward(TINY)(tiny_params, frames, actions)):
    np.testing.assert_array_equal(a, b)
  broken = jax.tree_util.tree_map_with_path(
      lambda path, x: jnp.zeros_like(x) if N.PACKED_KERNEL in jax.tree_util.keystr(path) else x, packed)
  assert not np.allclose(_forward(TINY)(broken, frames, actions)[0], _forward(TINY)(packed, frames, actions)[0])


def test_config_validation_and_json_round_trip():
  cfg = C.get_config("small", image_size=24, batch_size=4)
  assert C.config_from_dict(cfg.to_dict()) == cfg
  with pytest.raises(ValueError, match="multiples of 8"):
    C.get_config("small", image_size=20)
  with pytest.raises(ValueError, match="unknown config 'huge'"):
    C.get_config("huge")
  with pytest.raises(ValueError, match="unknown config fields"):
    C.get_config("paper", filters=3)
  with pytest.raises(ValueError, match="dtype"):
    C.get_config("paper", dtype="float16")
  diff = C.incompatible_fields(C.get_config("paper").model, C.get_config("small").model)
  assert any(d.startswith("image_size") for d in diff) and any(d.startswith("lstm_features") for d in diff)
  assert not C.incompatible_fields(C.get_config("paper").model, C.get_config("paper", dtype="bfloat16").model)


def test_min_context_defaults_validation_and_old_configs():
  assert C.get_config("paper").train.min_context == 0       # cold-start windows by default
  with pytest.raises(ValueError, match="min_context"):
    C.get_config("small", c=4, min_context=5)
  with pytest.raises(ValueError, match="min_context"):
    C.get_config("small", min_context=-1)
  old = C.get_config("small", c=6).to_dict()
  del old["train"]["min_context"]                            # a config.json saved before the field
  assert C.config_from_dict(old).train.min_context == 6      # reads as full windows only


# --- the loss, by hand -------------------------------------------------------------------------

def _toy_batch():
  """B=1, L=2, a 1x2 image.  Pixel 0: BG -> FG-F -> FG-F; pixel 1: RA -> RA -> BG.  Step 1 invalid."""
  fg_f = FG_OFFSET + 1
  return {
      "future_actions": np.array([[1, 4]], np.int32),           # F, R
      "future_valid": np.array([[True, False]]),
      "init_state": np.array([[[0, 1]]], np.int32),
      "future_states": np.array([[[[fg_f, 1]], [[fg_f, 0]]]], np.int32),
  }


def test_loss_by_hand():
  batch = _toy_batch()
  fg_f = FG_OFFSET + 1
  action_logits = np.zeros((1, 2, NUM_ACTIONS), np.float32)
  action_logits[0, 0, 1] = np.log(7.0)     # P(F) = 7 / (7 + 7) = 1/2
  transition_logits = np.zeros((1, 2, 1, 2, S, S), np.float32)
  transition_logits[0, 0, 0, 0, 0, fg_f] = np.log(11.0)   # row BG of pixel 0: P(FG-F) = 11/20
  transition_logits[0, 0, 0, 1, 1, 1] = np.log(31.0)      # row RA of pixel 1: P(RA) = 31/40
  # Rows of states the pixels are not in carry no target: junk there must not matter.
  transition_logits[0, 0, 0, 0, 5, :] = 100.0 * np.arange(S)
  transition_logits[0, 1] = 1e3 * np.random.default_rng(0).normal(size=(1, 2, S, S))  # invalid step
  loss, metrics = losses.loss_and_metrics(jnp.asarray(action_logits), jnp.asarray(transition_logits), batch,
                                          action_weight=2.0)
  want_action = -np.log(0.5)
  want_transition = 0.5 * (-np.log(11 / 20) - np.log(31 / 40))
  np.testing.assert_allclose(metrics["action_loss"], want_action, rtol=1e-5)
  np.testing.assert_allclose(metrics["transition_loss"], want_transition, rtol=1e-5)
  np.testing.assert_allclose(loss, 2.0 * want_action + want_transition, rtol=1e-5)
  assert float(metrics["valid_steps"]) == 1.0
  assert float(metrics["action_accuracy"]) == 1.0
  assert float(metrics["transition_accuracy"]) == 1.0


def test_fg_weight_by_hand():
  """1x2 image, one step: pixel 0 FG-F -> FG-R (an FG row: weight w), pixel 1 BG -> FG-F (a BG row: 1)."""
  fg_f, fg_r = FG_OFFSET + 1, FG_OFFSET + 4
  batch = {"future_actions": np.array([[4]], np.int32), "future_valid": np.array([[True]]),
           "init_state": np.array([[[fg_f, 0]]], np.int32),
           "future_states": np.array([[[[fg_r, fg_f]]]], np.int32)}
  transition_logits = np.zeros((1, 1, 1, 2, S, S), np.float32)
  transition_logits[0, 0, 0, 0, fg_f, fg_r] = np.log(11.0)   # P(FG-R | FG-F) = 11/20
  transition_logits[0, 0, 0, 1, 0, fg_f] = np.log(31.0)      # P(FG-F | BG) = 31/40
  ce_fg_row, ce_bg_row = -np.log(11 / 20), -np.log(31 / 40)
  action_logits = jnp.zeros((1, 1, NUM_ACTIONS))
  for w in (1.0, 4.0):
    _, metrics = losses.loss_and_metrics(action_logits, jnp.asarray(transition_logits), batch, fg_weight=w)
    np.testing.assert_allclose(metrics["transition_loss"], (w * ce_fg_row + ce_bg_row) / (w + 1), rtol=1e-5)
  assert C.get_config("small").train.fg_weight == C.get_config("paper").train.fg_weight
  with pytest.raises(ValueError, match="fg_weight"):
    C.get_config("small", fg_weight=0.0)
  old = C.get_config("small").to_dict()
  del old["train"]["fg_weight"]                              # a config.json saved before the field
  assert C.config_from_dict(old).train.fg_weight == 1.0      # reads as eq. 3


def test_switch_accuracy_counts_only_fg_pixels_that_change_state():
  """1x3 image, one step: FG-R -> FG-F (switch, hit), FG-R -> FG-D (switch, miss), FG-R -> FG-R (no switch)."""
  fg_r, fg_f, fg_d = FG_OFFSET + 4, FG_OFFSET + 1, FG_OFFSET + 5
  batch = {"future_actions": np.array([[1]], np.int32), "future_valid": np.array([[True]]),
           "init_state": np.array([[[fg_r, fg_r, fg_r]]], np.int32),
           "future_states": np.array([[[[fg_f, fg_d, fg_r]]]], np.int32)}
  logits = np.zeros((1, 1, 1, 3, S, S), np.float32)
  logits[0, 0, 0, :, fg_r, fg_f] = 5.0                     # every pixel's FG-R row says "F next"
  _, metrics = losses.loss_and_metrics(jnp.zeros((1, 1, NUM_ACTIONS)), jnp.asarray(logits), batch)
  assert float(metrics["switch_accuracy"]) == pytest.approx(0.5)
  assert float(metrics["transition_accuracy"]) == pytest.approx(1 / 3)


def test_loss_gradient_only_reaches_the_ground_truth_rows():
  batch = _toy_batch()
  action_logits = jnp.zeros((1, 2, NUM_ACTIONS))
  grad = jax.grad(lambda t: losses.loss_and_metrics(action_logits, t, batch)[0])(jnp.zeros((1, 2, 1, 2, S, S)))
  grad = np.asarray(grad)
  row_mass = np.abs(grad).sum(-1)[0, :, 0]  # [L, W, S]: does row s of pixel w at step j get a gradient?
  nonzero_rows = {tuple(int(v) for v in ix) for ix in np.argwhere(row_mass > 0)}
  assert nonzero_rows == {(0, 0, 0), (0, 1, 1)}  # (step, pixel, from-state): BG at pixel 0, RA at pixel 1


def test_gather_rows_matches_take_along_axis():
  rng = np.random.default_rng(0)
  logits = rng.normal(size=(2, 3, 4, 5, S, S)).astype(np.float32)
  prev = rng.integers(0, S, (2, 3, 4, 5))
  want = np.take_along_axis(logits, prev[..., None, None], axis=-2)[..., 0, :]
  np.testing.assert_allclose(losses.gather_rows(jnp.asarray(logits), jnp.asarray(prev)), want, rtol=1e-6)


def test_rollout_marginals_by_hand():
  """Identity transitions keep the one-hot; a transition that sends BG to FG-F with 0.5 halves it."""
  big = 30.0
  logits = np.full((1, 2, 1, 1, S, S), -big, np.float32)
  for s in range(S):
    logits[0, :, 0, 0, s, s] = big                       # identity at both steps ...
  logits[0, 1, 0, 0, 0, 0] = 0.0
  logits[0, 1, 0, 0, 0, FG_OFFSET + 1] = 0.0             # ... but step 1 sends BG to {BG, FG-F} 50/50
  marg = np.asarray(E.rollout_marginals(jnp.asarray(logits), jnp.zeros((1, 1, 1), jnp.int32)))
  np.testing.assert_allclose(marg[0, 0, 0, 0], np.eye(S)[0], atol=1e-6)
  want = np.zeros(S)
  want[0] = want[FG_OFFSET + 1] = 0.5
  np.testing.assert_allclose(marg[0, 1, 0, 0], want, atol=1e-6)


def test_eval_summary_by_hand():
  sums = {"steps": [2.0, 1.0, 0.0], "action_loss": [1.0, 2.0, 0.0], "transition_loss": [3.0, 0.0, 0.0],
          "action_hits": [2.0, 0.0, 0.0], "transition_hits": [1.0, 1.0, 0.0], "pixel_hits": [1.5, 0.5, 0.0],
          "fg_intersection": 3.0, "fg_predicted": 4.0, "fg_true": 6.0, "examples": 2.0}
  out = E.summarize(sums, action_weight=1.0)
  assert out["action_accuracy_per_step"] == [1.0, 0.0, None]  # no window reaches step 2
  assert out["action_accuracy"] == pytest.approx(2 / 3)
  assert out["loss"] == pytest.approx((3.0 + 3.0) / 3)
  assert out["acss_pixel_accuracy"] == pytest.approx(2 / 3)
  assert out["fg_dice"] == pytest.approx(0.6)
  assert (out["examples"], out["valid_steps"]) == (2, 3)
  assert out["fg_switch_accuracy"] is None                   # no switch counts in these sums
  out = E.summarize({**sums, "switch_hits": 3.0, "switch_pixels": 4.0}, action_weight=1.0)
  assert out["fg_switch_accuracy"] == pytest.approx(0.75)
