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
8. Two layers are flax's, computed another way (same params, same init, the
   same output up to float rounding; tested against flax): the LSTM cell
   (``FusedLSTMCell``: one matmul per step instead of ``OptimizedLSTMCell``'s
   two) and the stride-2 transposed convs (``SubpixelConvTranspose``: one
   stride-1 conv on the undilated map, then depth-to-space, instead of a conv
   over a zero-dilated map).  Both are for speed: one robot's prediction is 80
   dependent LSTM steps, and the last transposed conv was its largest kernel.

Sizes of ``paper`` (64x64): 28.6 M parameters (``param_count``), most in the
encoder's Dense(8192 -> 2048) and the LSTM.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax.linen.dtypes import promote_dtype
from flax.linen.recurrent import DenseParams

from sats_jax import platform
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


def vector_matmul(x: jax.Array, kernel: jax.Array, rows: int | None = None) -> jax.Array:
  """``x @ kernel``; a 1-D ``x`` goes through as ``rows`` equal rows (row 0 kept).

  XLA's GPU compiler rewrites a vector x matrix product under 10M multiplies
  (each LSTM cell's [1024] x [1024, 2048] at one robot) into a broadcast
  multiply and a reduce, which it emitted as two kernels with the [1024, 2048]
  product written out between them (an H100 profile: 6 us per cell step, 80
  per prediction).  Two rows keep it a GEMM, which made one robot's step
  faster in bfloat16 on an H100 and slower in float32
  (``benchmarks/results/decoder_e2e_nvidia_h100_80gb_hbm3.json``:
  ``bfloat16/unroll_5_cast_slots`` against ``..._rows1``).  ``rows=None``
  (``ModelConfig.vector_matmul_rows``' default): 2 for 16-bit compute dtypes,
  1 otherwise; an int forces that many rows (1: the vector alone).  The
  network is written for one example, so a vmapped call (training,
  evaluation, step_batch) sees 1-D rows too and computes [B, 2, D] x [D, N]:
  twice the LSTM matmuls' FLOPs, about 0.1 % of the paper network's.
  """
  if rows is None:
    rows = 2 if jnp.dtype(jnp.result_type(x, kernel)).itemsize == 2 else 1
  if x.ndim != 1 or rows <= 1:
    return jnp.dot(x, kernel)
  return jnp.dot(jnp.broadcast_to(x, (rows,) + x.shape), kernel)[0]


class FusedLSTMCell(nn.Module):
  """``nn.OptimizedLSTMCell`` with ONE matmul per step: [inputs, h] @ [input kernels; hidden kernels].

  Its params are ``OptimizedLSTMCell``'s, by name, shape and initializer
  (``ii if ig io`` without bias, ``hi hf hg ho`` with one), so checkpoints and
  ``init`` are the same.  ``OptimizedLSTMCell`` does two matmuls per step
  (inputs, then h) and adds them; one robot's prediction runs
  ``L x lstm_layers`` (80 in ``paper``) of these steps one after the other,
  each a kernel launch or two on a GPU, so the one matmul halves them.  In
  float32 the result equals ``OptimizedLSTMCell``'s up to summation order; in
  bfloat16 the sum of the two halves is no longer rounded to bfloat16 before
  the gates (tested against it).
  """
  features: int
  dtype: Any = None
  param_dtype: Any = jnp.float32
  matmul_rows: int | None = None   # vector_matmul's rows (ModelConfig.vector_matmul_rows)

  @nn.compact
  def __call__(self, carry, inputs):
    c, h = carry
    if self.has_variable("params", PACKED_KERNEL):   # packed once by inference_params
      kernel, bias = self.get_variable("params", PACKED_KERNEL), self.get_variable("params", PACKED_BIAS)
    else:
      kernel, bias = pack_lstm_kernels(self._gate_params(inputs, h))
    x = jnp.concatenate([inputs.astype(jnp.result_type(inputs, h)), h.astype(jnp.result_type(inputs, h))], axis=-1)
    x, kernel, bias = promote_dtype(x, kernel, bias, dtype=self.dtype)
    i, f, g, o = jnp.split(vector_matmul(x, kernel, self.matmul_rows) + bias, 4, axis=-1)
    new_c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
    new_h = jax.nn.sigmoid(o) * jnp.tanh(new_c)
    return (new_c, new_h), new_h

  def _gate_params(self, inputs, h):
    """The gate params as the params tree holds them: {"ii": {"kernel": ...}, "hi": {"kernel", "bias"}, ...}."""
    params = {}
    for gate in "ifgo":  # OptimizedLSTMCell's creation order and names
      kernel, _ = DenseParams(self.features, use_bias=False, param_dtype=self.param_dtype,
                              kernel_init=nn.initializers.lecun_normal(), name=f"i{gate}")(inputs)
      params[f"i{gate}"] = {"kernel": kernel}
      kernel, bias = DenseParams(self.features, use_bias=True, param_dtype=self.param_dtype,
                                 kernel_init=nn.initializers.orthogonal(), name=f"h{gate}")(h)
      params[f"h{gate}"] = {"kernel": kernel, "bias": bias}
    return params


# FusedLSTMCell's kernel [in + hidden, 4 hidden] and bias [4 hidden], when inference_params packed them.
PACKED_KERNEL, PACKED_BIAS = "packed_kernel", "packed_bias"


def pack_lstm_kernels(cell) -> tuple[jax.Array, jax.Array]:
  """One LSTM cell's gate params (its params subtree: ``{"ii": {"kernel"}, "hi": {"kernel", "bias"}, ...}``).

  Returns ``(kernel, bias)``: the kernel stacks the input kernel over the
  hidden one for each gate, gates in the order i, f, g, o along the last
  axis, so ``[x, h] @ kernel + bias`` is all four gates' pre-activations.
  """
  kernel = jnp.concatenate([jnp.concatenate([cell[f"i{g}"]["kernel"], cell[f"h{g}"]["kernel"]], axis=0)
                            for g in "ifgo"], axis=-1)
  return kernel, jnp.concatenate([cell[f"h{g}"]["bias"] for g in "ifgo"])


def subpixel_taps(kernel_size: int) -> tuple[np.ndarray, int]:
  """Which tap of a stride-2 'SAME' transposed conv each (offset, output phase) of its stride-1 form reads.

  ``lax.conv_transpose(x, K, (2,), 'SAME')`` (flax's ``ConvTranspose``) is a
  correlation of the zero-dilated, padded input with ``K``: output ``y = 2m +
  r`` reads input ``m + d`` through tap ``t = 2d + P - r`` (``P`` the low
  padding ``lax`` picks), when ``0 <= t < k``.  Returns ``(taps [D, 2], lo)``:
  ``taps[d + lo, r]`` is ``t``, or ``k`` where the pair reads no tap, and
  ``lo`` the stride-1 conv's low padding (``-min d``; the high one is ``D - 1 - lo``).
  """
  k = kernel_size
  pad = k - 1 if k < 3 else -(-k // 2)   # lax's _conv_transpose_padding(k, 2, 'SAME'): k+s-2 = k, ceil(k/2)
  d_lo = min(-((pad - r) // 2) for r in (0, 1))
  d_hi = max((k - 1 + r - pad) // 2 for r in (0, 1))
  taps = np.full((d_hi - d_lo + 1, 2), k, np.int32)
  for d in range(d_lo, d_hi + 1):
    for r in (0, 1):
      t = 2 * d + pad - r
      if 0 <= t < k:
        taps[d - d_lo, r] = t
  return taps, -d_lo


def stride1_conv(x: jax.Array, kernel: jax.Array, padding, im2col: bool = False) -> jax.Array:
  """A stride-1 NHWC x HWIO correlation with explicit ``padding`` ``((lo_h, hi_h), (lo_w, hi_w))``.

  ``lax.conv_general_dilated`` (cuDNN on a GPU), or with ``im2col``
  (``platform.FASTEST["cpu"].conv_im2col``) the same as one matmul: the kh x kw shifted copies of the padded input side by side
  (im2col, [N, H, W, kh * kw * in]) times the kernel flattened to
  [kh * kw * in, out].  XLA's CPU convolution runs the operator decoder's
  last layer (20 rows of 32 x 32 x 16 -> 400, 2 x 2 taps) far below the
  host's matmul rate; the matmul form is faster there and gives the same
  numbers (``benchmarks/cpu_latency.py``'s ``model_p50_ms`` measures the
  prediction it is part of).  The copies cost kh * kw times
  the input's memory, which a GPU training the ``paper`` network's 5 x 5,
  128-channel layers at batch 64 should not spend, so the GPU keeps the
  convolution (``ModelConfig.impl`` picks).
  """
  if not im2col:
    return jax.lax.conv_general_dilated(x, kernel, (1, 1), padding, dimension_numbers=("NHWC", "HWIO", "NHWC"))
  (lo_h, hi_h), (lo_w, hi_w) = padding
  kh, kw, cin, cout = kernel.shape
  padded = jnp.pad(x, ((0, 0), (lo_h, hi_h), (lo_w, hi_w), (0, 0)))
  h, w = padded.shape[1] - kh + 1, padded.shape[2] - kw + 1
  columns = jnp.concatenate([padded[:, i:i + h, j:j + w, :] for i in range(kh) for j in range(kw)], axis=-1)
  return jnp.dot(columns, kernel.reshape(kh * kw * cin, cout))


class SubpixelConvTranspose(nn.Module):
  """``nn.ConvTranspose(features, kernel_size, strides=(2, 2), padding="SAME")``, as a stride-1 conv.

  The transposed conv correlates a zero-dilated input, so 3 of every 4
  products it computes are with zeros (cuDNN is handed the dilated, padded
  image).  Here each of the four output phases is its own set of taps of the
  same kernel (``subpixel_taps``): ONE stride-1 conv on the undilated input
  with ``4 x features`` outputs, then depth-to-space.  For the ``paper``
  decoder's last layer (5x5, 128 -> 100 at 64x64) that is 36 % of the
  products.  Params (``kernel [kh, kw, in, features]``, ``bias``) and their
  initializers are ``ConvTranspose``'s; the output equals it up to summation
  order (tested).

  With ``softmax_states = S`` (``features = S * S``) the layer returns each
  pixel's ``[S, S]`` outputs as row-stochastic transitions, float32:
  ``transition_probs`` of the logits, taken before the depth-to-space.  The
  kernel's output columns are put in the order (to state, output phase, from
  state), so the softmax's max and sum over the ``to`` state combine whole
  rows of ``4 S`` contiguous numbers instead of reducing each run of ``S``; a
  second pass then moves every pixel and state to its place.  XLA's CPU
  reduces a minor axis of 10 slowly, so this is the CPU's formulation
  (``platform.FASTEST["cpu"].phase_softmax``): ``benchmarks/cpu_latency.py``
  times the forward with it (``model_p50_ms``) and with the softmax of the
  logits (``model_logits_softmax_p50_ms``).  In float32 the numbers equal
  the softmax of the logits up to the order of the sums (tested); in
  bfloat16 the bias is added in float32 here, in bfloat16 there.
  """
  features: int
  kernel_size: tuple[int, int]
  dtype: Any = None
  param_dtype: Any = jnp.float32
  im2col: bool = False   # stride1_conv's
  softmax_states: int | None = None   # see the class docstring's last paragraph

  @nn.compact
  def __call__(self, x):
    kh, kw = self.kernel_size
    batch_shape = x.shape[:-3]
    x = x.reshape((-1,) + x.shape[-3:])
    kernel = self.param("kernel", nn.initializers.lecun_normal(), (kh, kw, x.shape[-1], self.features),
                        self.param_dtype)
    bias = self.param("bias", nn.initializers.zeros_init(), (self.features,), self.param_dtype)
    x, kernel, bias = promote_dtype(x, kernel, bias, dtype=self.dtype)
    (taps_h, lo_h), (taps_w, lo_w) = subpixel_taps(kh), subpixel_taps(kw)
    padded = jnp.pad(kernel, ((0, 1), (0, 1), (0, 0), (0, 0)))       # index k: the zero tap
    phases = padded[taps_h[:, None, :, None], taps_w[None, :, None, :]]  # [Dh, Dw, 2, 2, in, out]
    dh, dw, _, _, cin, cout = phases.shape
    padding = ((lo_h, dh - 1 - lo_h), (lo_w, dw - 1 - lo_w))
    if self.softmax_states is not None:
      y = self._phase_softmax(x, phases, bias, padding)
      return y.reshape(batch_shape + y.shape[1:])
    phases = phases.transpose(0, 1, 4, 2, 3, 5).reshape(dh, dw, cin, 4 * cout)
    y = stride1_conv(x, phases, padding, self.im2col)
    n, h, w, _ = y.shape
    y = y.reshape(n, h, w, 2, 2, cout).transpose(0, 1, 3, 2, 4, 5).reshape(n, 2 * h, 2 * w, cout)
    y = y + bias
    return y.reshape(batch_shape + y.shape[1:])

  def _phase_softmax(self, x, phases, bias, padding):
    """[N, h, w, in] -> [N, 2h, 2w, S, S] float32 transitions (the class docstring's last paragraph)."""
    s = self.softmax_states
    dh, dw, _, _, cin, cout = phases.shape
    if cout != s * s:
      raise ValueError(f"softmax_states={s} needs features = {s * s}, got {cout}")
    # [Dh, Dw, dy, dx, in, (from, to)] -> columns (to, dy, dx, from)
    kernel = phases.reshape(dh, dw, 2, 2, cin, s, s).transpose(0, 1, 4, 6, 2, 3, 5).reshape(dh, dw, cin, 4 * cout)
    y = stride1_conv(x, kernel, padding, self.im2col).astype(jnp.float32)
    n, h, w, _ = y.shape
    b = jnp.broadcast_to(bias.astype(jnp.float32).reshape(s, s).T[:, None, None, :], (s, 2, 2, s))
    logits = y.reshape(n * h * w, s, 4 * s) + b.reshape(s, 4 * s)
    probs = jax.nn.softmax(logits, axis=1).reshape(n, h, w, s, 2, 2, s)
    return probs.transpose(0, 1, 4, 2, 5, 6, 3).reshape(n, 2 * h, 2 * w, s, s)   # n, y, dy, x, dx, from, to


class Recurrent(nn.Module):
  """The stacked LSTM and the action head (one time step per call)."""
  config: ModelConfig

  def setup(self):
    cfg, dtype = self.config, compute_dtype(self.config)
    self.cells = [FusedLSTMCell(cfg.lstm_features, dtype=dtype, param_dtype=jnp.float32,
                                matmul_rows=cfg.vector_matmul_rows)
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
  def __call__(self, rows, probs: bool = False):
    """[..., lstm_features] -> [..., H, W, S, S] logits (compute dtype); with ``probs`` the transitions
    (``transition_probs`` of them, float32), in the impl's formulation (``platform.Formulation.phase_softmax``)."""
    cfg, dtype = self.config, compute_dtype(self.config)
    s = cfg.num_states
    k = (cfg.kernel_size, cfg.kernel_size)
    h0, w0 = (n // 2 ** POOLINGS for n in cfg.image_size)
    x = nn.relu(nn.Dense(cfg.mlp_features, dtype=dtype, name="mlp_hidden")(rows))
    x = jnp.tanh(nn.Dense(cfg.visual_features, dtype=dtype, name="mlp_out")(x))
    x = nn.leaky_relu(nn.Dense(h0 * w0 * cfg.conv_features, dtype=dtype, name="to_map")(x), LEAK)
    x = x.reshape(x.shape[:-1] + (h0, w0, cfg.conv_features))
    features = (cfg.conv_features,) * (POOLINGS - 1) + (s * s,)
    formulation = platform.fastest(cfg.impl)
    fused = probs and formulation.phase_softmax
    for i, n in enumerate(features):
      last = i == POOLINGS - 1
      x = SubpixelConvTranspose(n, k, dtype=dtype, im2col=formulation.conv_im2col, name=f"deconv{i}",
                                softmax_states=s if fused and last else None)(x)
      if not last:
        x = nn.leaky_relu(x, LEAK)
    if fused:
      return x
    x = x.reshape(x.shape[:-1] + (s, s))
    return transition_probs(x) if probs else x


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

  def predict(self, carry: RecurrentState, probs: bool = False):
    """carry -> (action_logits [L, A] float32, transition_logits [L, H, W, S, S] compute dtype).

    ``probs``: the second output is the transitions instead, ``transition_probs`` of the logits (float32),
    computed in the impl's formulation (``TransitionDecoder``): what inference reads.
    """
    scan = nn.scan(_future_body, variable_broadcast="params", split_rngs={"params": False}, unroll=self.unroll)
    _, (rows, action_logits) = scan(self.recurrent, carry, self.future_queries)
    return action_logits, self.decoder(rows, probs)

  def __call__(self, obs_frames, obs_actions, probs: bool = False):
    """[c, H, W, 3] uint8, [c] int -> (action_logits [L, A], transition_logits [L, H, W, S, S]; with ``probs``
    the transitions, as ``predict``)."""
    carry = self.observe_sequence(initial_carry(self.config), self.encode(obs_frames), obs_actions)
    return self.predict(carry, probs)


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


def inference_params(params, config: ModelConfig):
  """``params`` made ready for inference, once: float leaves in the compute dtype, LSTM kernels packed.

  Every layer casts its float32 params to ``compute_dtype(config)`` when it
  runs (flax's ``promote_dtype``), so under ``bfloat16`` the result of
  ``apply`` is the same with these params (tested bit for bit), but a step no
  longer reads float32 weights and converts them: one robot's prediction
  reads the LSTM's weights ``L x lstm_layers`` times.  Each LSTM cell also
  gets its gate kernels stacked into one (``packed_kernel``, ``packed_bias``,
  beside the gate params, which stay), which ``FusedLSTMCell`` then reads:
  on the H100 XLA otherwise rebuilt that [1024, 2048] kernel inside the
  prediction's loop at every step (seen in a kernel profile).  Not for training
  (the optimizer keeps the float32 gate params).
  """
  dtype = compute_dtype(config)
  if dtype != jnp.float32:
    params = jax.tree.map(lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, params)
  cells = {}
  for name, cell in params["recurrent"].items():
    if name.startswith("cells_") and PACKED_KERNEL not in cell:
      kernel, bias = pack_lstm_kernels(cell)
      cells[name] = {**cell, PACKED_KERNEL: kernel, PACKED_BIAS: bias}
  return {**params, "recurrent": {**params["recurrent"], **cells}}


def param_count(params) -> int:
  return int(sum(x.size for x in jax.tree.leaves(params)))


def transition_probs(transition_logits):
  """Row-stochastic transitions [..., S, S] (float32), the decoder's contract."""
  return jax.nn.softmax(transition_logits.astype(jnp.float32), axis=-1)
