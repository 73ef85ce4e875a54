"""The network N of SATS (paper section III-C, Fig. 3): CNN encoder, stacked LSTM, transition decoder.

Written for ONE example (``jax.vmap`` adds the batch, in the loss and in the
evaluation); ``config`` (a ``ModelConfig``) is static.

* ``encode(frames [n, H, W, 3] uint8) -> features [n, F]``: frames normalised to
  [-1, 1], then 3 x (conv k x k, stride 1, SAME padding -> leaky-ReLU -> 2x2/2
  max-pool), flatten, Dense(mlp) -> ReLU, Dense(F) -> tanh.  F = 96 in ``paper``.
* ``observe(carry, features [F], action []) -> carry``: one LSTM step on the
  concatenation [features, one_hot(action)] (96 + 8 = 104 in ``paper``);
  ``observe_sequence`` scans it over the c observed steps.
* ``predict(carry) -> (action_logits [L, A], transition_logits [L, H, W, S, S])``:
  the L rows of the paper's output matrix O and their decoding.
* ``__call__(obs_frames [c, H, W, 3], obs_actions [c])`` = encode, observe the c
  steps from ``initial_carry``, predict.  ``softmax(transition_logits, -1)`` is
  the decoder's ``transitions`` (``transitions[j, h, w, s, t]`` = P(pixel goes
  s -> t at transition j)); ``transition_probs`` does it.

Where the paper is vague, what we chose (and why):

1. Convolutions use SAME padding, so three 2x2/2 poolings take 64x64 to exactly
   8x8x128 (VALID would give 4x4 from 64 and lose the mirror symmetry).
2. Activations ("a combination of tanh, relu and leaky-relu"): leaky-ReLU (0.2)
   after every conv and transposed conv but the last, ReLU on the 2048-unit MLP
   layers, tanh on the 96-unit features (bounded, like the one-hot action they
   are concatenated with).  The last transposed conv is linear: it emits logits.
3. The future rows.  The LSTM keeps running L more steps after the c observed
   ones.  Its input at future step j is [q_j, p_{j-1}]: a learned query q_j (F
   numbers; it takes the place of the absent frame's features and tells each
   step which row it is) and the LSTM's own previous action prediction p_{j-1} =
   softmax(action_logits[j-1]) (p_{-1} is the one-hot of the last observed
   action).  Feeding its own prediction back (not the ground truth) keeps
   training and inference identical.
4. A row of O is [h_j, W_a h_j + b_a]: the top cell's 512 outputs are the
   "encoded transitions" and a linear head gives the |A| action logits (the
   LSTM's tanh-bounded outputs cannot be confident logits themselves).
5. From 96 units to an image: Dense(96 -> H/8 * W/8 * 128) -> leaky-ReLU,
   reshaped to [H/8, W/8, 128], then 3 transposed convs (k x k, stride 2, SAME)
   mirroring the encoder: 128, 128, then S * S = 100 filters, reshaped to
   [H, W, S, S].  So the decoder has one more dense layer than the paper names.
6. The LSTM carry is kept in float32 under the bfloat16 compute option, so
   rounding does not accumulate over the c + L recurrent steps.
7. Initialisation: flax's defaults (LeCun-normal kernels, orthogonal LSTM
   recurrences, zero biases) except the LSTM forget-gate biases, set to 1 by
   ``init_params`` as TensorFlow's LSTM cells do (the paper's framework): the
   4-layer LSTM leaves its initial plateau about twice as fast.

Sizes of ``paper`` (64x64): 28.6 M parameters (``param_count``), most in the
encoder's Dense(8192 -> 2048) and the LSTM.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from sats_jax.data import windows as W
from sats_jax.model.configs import POOLINGS, ModelConfig

LEAK = 0.2
FORGET_BIAS = 1.0


class RecurrentState(NamedTuple):
  """The LSTM's carry between observed steps (one example; a batch adds leading axes)."""
  cells: Any        # lstm_layers x (c [lstm_features], h [lstm_features]) float32
  prev_action: Any  # [A] float32: one-hot of the last observed action (softmax of the last prediction)


def compute_dtype(config: ModelConfig):
  return jnp.bfloat16 if config.dtype == "bfloat16" else jnp.float32


def initial_carry(config: ModelConfig) -> RecurrentState:
  """Zero LSTM state and no previous action: the carry before the first observed step."""
  zeros = jnp.zeros((config.lstm_features,), jnp.float32)
  return RecurrentState(cells=tuple((zeros, zeros) for _ in range(config.lstm_layers)),
                        prev_action=jnp.zeros((config.num_actions,), jnp.float32))


class Encoder(nn.Module):
  """Frames -> visual features: 3 x (conv, leaky-ReLU, 2x2/2 max-pool), Dense-ReLU, Dense-tanh."""
  config: ModelConfig

  @nn.compact
  def __call__(self, frames):
    """[..., H, W, 3] uint8 -> [..., visual_features] (compute dtype)."""
    cfg, dtype = self.config, compute_dtype(self.config)
    k = (cfg.kernel_size, cfg.kernel_size)
    x = W.normalize_frames(jnp.asarray(frames)).astype(dtype)
    for i in range(POOLINGS):
      x = nn.Conv(cfg.conv_features, k, padding="SAME", dtype=dtype, name=f"conv{i}")(x)
      x = nn.max_pool(nn.leaky_relu(x, LEAK), (2, 2), strides=(2, 2))
    x = x.reshape(x.shape[:-3] + (-1,))
    x = nn.relu(nn.Dense(cfg.mlp_features, dtype=dtype, name="mlp_hidden")(x))
    return jnp.tanh(nn.Dense(cfg.visual_features, dtype=dtype, name="mlp_out")(x))


class Recurrent(nn.Module):
  """The stacked LSTM and the action head (one time step per call)."""
  config: ModelConfig

  def setup(self):
    cfg, dtype = self.config, compute_dtype(self.config)
    self.cells = [nn.OptimizedLSTMCell(cfg.lstm_features, dtype=dtype, param_dtype=jnp.float32)
                  for _ in range(cfg.lstm_layers)]
    self.action_head = nn.Dense(cfg.num_actions, dtype=dtype)

  def _advance(self, cells, x):
    new_cells = []
    for cell, carry in zip(self.cells, cells):
      carry, x = cell(carry, x)
      new_cells.append(tuple(v.astype(jnp.float32) for v in carry))
    return tuple(new_cells), x

  def observe_step(self, state: RecurrentState, inputs):
    """(carry, (features [F], action [] int)) -> (carry, None)."""
    features, action = inputs
    dtype = compute_dtype(self.config)
    one_hot = jax.nn.one_hot(action, self.config.num_actions, dtype=jnp.float32)
    x = jnp.concatenate([features.astype(dtype), one_hot.astype(dtype)], axis=-1)
    cells, _ = self._advance(state.cells, x)
    return RecurrentState(cells, one_hot), None

  def future_step(self, state: RecurrentState, query):
    """(carry, query [F]) -> (carry, (row [lstm_features], action_logits [A] float32))."""
    dtype = compute_dtype(self.config)
    x = jnp.concatenate([query.astype(dtype), state.prev_action.astype(dtype)], axis=-1)
    cells, row = self._advance(state.cells, x)
    action_logits = self.action_head(row).astype(jnp.float32)
    return RecurrentState(cells, jax.nn.softmax(action_logits)), (row, action_logits)


class TransitionDecoder(nn.Module):
  """Encoded rows -> per-pixel transition logits: Dense-ReLU, Dense-tanh, Dense, 3 transposed convs."""
  config: ModelConfig

  @nn.compact
  def __call__(self, rows):
    """[..., lstm_features] -> [..., H, W, S, S] logits (compute dtype)."""
    cfg, dtype = self.config, compute_dtype(self.config)
    s = cfg.num_states
    k = (cfg.kernel_size, cfg.kernel_size)
    h0, w0 = (n // 2 ** POOLINGS for n in cfg.image_size)
    x = nn.relu(nn.Dense(cfg.mlp_features, dtype=dtype, name="mlp_hidden")(rows))
    x = jnp.tanh(nn.Dense(cfg.visual_features, dtype=dtype, name="mlp_out")(x))
    x = nn.leaky_relu(nn.Dense(h0 * w0 * cfg.conv_features, dtype=dtype, name="to_map")(x), LEAK)
    x = x.reshape(x.shape[:-1] + (h0, w0, cfg.conv_features))
    features = (cfg.conv_features,) * (POOLINGS - 1) + (s * s,)
    for i, n in enumerate(features):
      x = nn.ConvTranspose(n, k, strides=(2, 2), padding="SAME", dtype=dtype, name=f"deconv{i}")(x)
      if i < POOLINGS - 1:
        x = nn.leaky_relu(x, LEAK)
    return x.reshape(x.shape[:-1] + (s, s))


def _observe_body(recurrent: Recurrent, state, inputs):
  return recurrent.observe_step(state, inputs)


def _future_body(recurrent: Recurrent, state, query):
  return recurrent.future_step(state, query)


class SatsNetwork(nn.Module):
  """N: (c observed frames and actions) -> (L future action logits, L per-pixel transition logits).

  ``unroll`` is the LSTM scans' unroll factor (``lax.scan``'s: an int, or True
  for all steps inlined).  It changes how the loops are compiled, not the
  params or the result (up to float rounding): a latency option for one-robot
  inference on a GPU, where each loop iteration's kernels are launched one by
  one.
  """
  config: ModelConfig
  unroll: int | bool = 1

  def setup(self):
    cfg = self.config
    self.encoder = Encoder(cfg)
    self.recurrent = Recurrent(cfg)
    self.decoder = TransitionDecoder(cfg)
    self.future_queries = self.param("future_queries", nn.initializers.normal(0.5),
                                     (cfg.L, cfg.visual_features), jnp.float32)

  def encode(self, frames):
    """[n, H, W, 3] uint8 frames -> [n, F] visual features (reusable across calls)."""
    return self.encoder(frames)

  def observe(self, carry: RecurrentState, features, action) -> RecurrentState:
    """Advances the LSTM by one observed step (features [F] of ``encode``, action [] int)."""
    carry, _ = self.recurrent.observe_step(carry, (features, action))
    return carry

  def observe_sequence(self, carry: RecurrentState, features, actions) -> RecurrentState:
    """``observe`` scanned over [n, F] features and [n] actions."""
    scan = nn.scan(_observe_body, variable_broadcast="params", split_rngs={"params": False}, unroll=self.unroll)
    carry, _ = scan(self.recurrent, carry, (features, jnp.asarray(actions, jnp.int32)))
    return carry

  def predict(self, carry: RecurrentState):
    """carry -> (action_logits [L, A] float32, transition_logits [L, H, W, S, S] compute dtype)."""
    scan = nn.scan(_future_body, variable_broadcast="params", split_rngs={"params": False}, unroll=self.unroll)
    _, (rows, action_logits) = scan(self.recurrent, carry, self.future_queries)
    return action_logits, self.decoder(rows)

  def __call__(self, obs_frames, obs_actions):
    """[c, H, W, 3] uint8, [c] int -> (action_logits [L, A], transition_logits [L, H, W, S, S])."""
    carry = self.observe_sequence(initial_carry(self.config), self.encode(obs_frames), obs_actions)
    return self.predict(carry)


def example_inputs(config: ModelConfig) -> tuple[jax.ShapeDtypeStruct, jax.ShapeDtypeStruct]:
  """Abstract (obs_frames, obs_actions) of one example, for ``init`` and ``eval_shape``."""
  h, w = config.image_size
  return (jax.ShapeDtypeStruct((config.c, h, w, 3), jnp.uint8),
          jax.ShapeDtypeStruct((config.c,), jnp.int32))


def init_params(config: ModelConfig, key) -> dict:
  """Float32 params of ``SatsNetwork(config)`` (``jax.eval_shape`` it for shapes).

  Flax's init, then every LSTM forget-gate bias set to ``FORGET_BIAS`` (1): the
  default of TensorFlow's LSTM cells, which the paper's model used, and what
  gets a 4-layer LSTM off its initial plateau (Jozefowicz et al., 2015).
  """
  frames, actions = example_inputs(config)
  params = jax.jit(SatsNetwork(config).init)(key, jnp.zeros(frames.shape, frames.dtype),
                                             jnp.zeros(actions.shape, actions.dtype))["params"]
  cells = {name: {**cell, "hf": {**cell["hf"], "bias": cell["hf"]["bias"] + FORGET_BIAS}}
           for name, cell in params["recurrent"].items() if name.startswith("cells_")}
  return {**params, "recurrent": {**params["recurrent"], **cells}}


def param_count(params) -> int:
  return int(sum(x.size for x in jax.tree.leaves(params)))


def transition_probs(transition_logits):
  """Row-stochastic transitions [..., S, S] (float32), the decoder's contract."""
  return jax.nn.softmax(transition_logits.astype(jnp.float32), axis=-1)
