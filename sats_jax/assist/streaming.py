"""One robot's prediction per new frame, on device: streaming model -> transitions -> decoder.

``predictor.ModelPredictor`` takes whole windows and re-encodes all ``c``
frames on every call, and the assistant then decodes in a second call.  A
robot loop that wants suggestions after every action (the paper's ~250 ms,
our target 2 ms p50 on one H100) calls ``step`` instead: one jitted function
that

1. encodes ONLY the new frame and shifts it into the robot's buffer of encoded
   features, and advances the ``c`` LSTM carries in flight by one observed
   step (``sats_jax.model.incremental``),
2. reads the carry of the window of the last ``c`` pushes (the LSTM over the
   buffer before ``c`` pushes) and predicts the ``L`` rows,
3. turns them into the decoder's inputs exactly as ``predictor`` does
   (``transition_probs``, ``init_states_from(seg, last action)``), and
4. decodes them (``sats_jax.decode.decode``),

with nothing going back to the host in between.  The composition lives here,
in the assist layer, because the model must not import the decoder (data flows
model -> decoder -> operator); ``predictor.py`` is this layer's other adapter
to the model and ``assistant.py`` already imports both.

* ``step(params, state, frame, action, seg, *, config, k, eps) -> (state,
  Suggestions)``: push + predict + decode, the call per new frame;
* ``predict_and_decode(params, state, seg, ...) -> Suggestions``: the same on the
  buffer as it is (no push);
* ``step_batch``: ``step`` vmapped over robots (``chunk`` bounds the robots in
  flight at once: the transitions of 1024 robots at 64x64, L = 20 are 33 GB);
* ``predict_window_and_decode(params, frames, actions, seg, ...)``: the same
  prediction from a whole window without reuse (all ``c`` frames encoded), in
  one jit too: the baseline the benchmark compares with;
* ``RobotStream(params, config, ...)``: one robot's loop around ``step``, the
  fastest way to call it: params cast once (``network.inference_params``) and
  the pushes counted on the host, so each call runs a program without the
  device-side cond (``window="buffer"`` before ``c`` pushes, ``"slots"``
  after), with the scans unrolled as fast as measured on the backend
  (``default_stream_unroll``: 5 on a GPU).  What it runs on a GPU after ``c``
  pushes in bfloat16 is ``decoder_speed.py``'s ``bfloat16/unroll_5_cast_slots``
  variant, against ``bfloat16/unroll_1`` for ``step`` with float32 params and
  ``window="auto"`` (``benchmarks/results/decoder_e2e_<device>.json``).  On a
  CPU it runs the step as two programs, the network's then the decoder's
  (``default_stream_split``), which there take less than the one.

``seg`` is the segmentation (BG=0 RA=1 FG=2) of the frame pushed last, and the
state the first transition starts from is ``acss(seg, last pushed action)``,
the convention of ``sats_jax.data.windows``.  A window of fewer than ``c``
pushes is padded as that module's warm-start windows are
(``incremental``'s docstring); until ``min_context`` pairs were pushed (default
``c``; pass the train config's ``min_context`` for a model trained with
warm-start windows; 0 counts as 1 here, since a stream holds only pushed
frames: a task's cold-start list comes from ``ModelPredictor``) every
suggestion row is invalid (the contract's fill: ``valid`` False, ``probs``
0, ``actions`` -1, zero images and waypoints).  Decoding uses the
assistant's rules, ``fork_at="segment"`` and ``stop_at=D``.

Each jitted entry point compiles once per (network config, ``StreamOptions``,
shapes): what it compiles in is one frozen ``StreamOptions`` (the decoder's
``DecodeConfig``, ``min_context``, the LSTM's ``unroll`` and the ``window``),
and ``eps`` travels as a float32 array, so a new value does not retrace.
``step`` and ``step_batch`` donate the state they are given: use the state
they return (the old one's buffers are reused for it).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from sats_jax import decode as dec
from sats_jax.actions import ACTION_INDEX
from sats_jax.assist.predictor import init_states_from
from sats_jax.model import incremental, network
from sats_jax.model.configs import ModelConfig
from sats_jax.model.incremental import StreamState, init_stream, is_ready  # noqa: F401 (re-exported)

WINDOWS = ("auto", "slots", "buffer")
# The assistant's rules (``Assistant(fork_at="segment", stop_at_drop=True)``, its distinct next moves).
ASSISTANT_DECODE = dec.DecodeConfig(fork_at="segment", stop_at=ACTION_INDEX["D"], distinct_steps=dec.DecodeConfig().prefix_steps)


@dataclasses.dataclass(frozen=True)
class StreamOptions:
  """What a streaming call compiles in besides the network's config: one static argument.

  Attributes:
    decode: the decoder's options (``eps`` not among them: it is traced).
    min_context: suggest once this many pairs were pushed (None: ``c``).
    unroll: the LSTM scans' unroll factor.
    window: where the window's LSTM carry comes from (``predict_and_decode`` says).
  """
  decode: dec.DecodeConfig
  min_context: int | None = None
  unroll: int | bool = 1
  window: str = "auto"

  def __post_init__(self):
    dec.check_unroll(self.unroll)
    if self.window not in WINDOWS:
      raise ValueError(f"window={self.window!r}: expected one of {', '.join(WINDOWS)}")


def _stream_options(*, k=5, eps=0.1, beam_per_state=None, min_context=None, unroll=1, decode_unroll=None,
                    window="auto", plane_gather="auto", decode_config: dec.DecodeConfig | None = None):
  """The public functions' arguments -> ``(StreamOptions, eps as a float32 array)``.

  ``decode_config`` (default ``ASSISTANT_DECODE``) with ``k``, ``beam_per_state``, ``plane_gather`` and
  the decoder's unroll (``decode_unroll``, else ``unroll``) replaced.
  """
  decode = dec.DecodeConfig.of(ASSISTANT_DECODE if decode_config is None else decode_config, k=k, eps=eps,
                               beam_per_state=beam_per_state, plane_gather=plane_gather,
                               unroll=unroll if decode_unroll is None else decode_unroll)
  # eps travels as an array (one dtype, whatever the caller passed): a new value never retraces.
  eps = jnp.asarray(decode.eps, jnp.float32)
  return StreamOptions(decode=dataclasses.replace(decode, eps=0.0), min_context=min_context, unroll=unroll,
                       window=window), eps


def mask_unready(suggestions: dec.Suggestions, ready) -> dec.Suggestions:
  """All rows invalid (the contract's fill values) where ``ready`` is False; unchanged where True."""
  valid = suggestions.valid & ready
  return suggestions.replace(
      actions=jnp.where(valid[..., None], suggestions.actions, dec.INVALID_ACTION),
      probs=jnp.where(valid, suggestions.probs, 0.0),
      images=jnp.where(valid[..., None, None, None], suggestions.images, 0.0),
      waypoints=jnp.where(valid[..., None, None], suggestions.waypoints, 0.0),
      valid=valid,
      prefix_probs=None if suggestions.prefix_probs is None else jnp.where(valid, suggestions.prefix_probs, 0.0),
      step_probs=None if suggestions.step_probs is None else jnp.where(valid[..., None], suggestions.step_probs, 0.0))


def _decoder_inputs(transition_logits, seg, last_action):
  """The network's transition logits of one window -> the decoder's ``(transitions, init_states)``."""
  transitions = network.transition_probs(transition_logits)
  return transitions, init_states_from(jnp.asarray(seg)[None], jnp.asarray(last_action)[None])[0]


def _ready(state, config, options: StreamOptions):
  """Whether the stream suggests yet.  A stream holds encoded pushed frames only: a cold-start suggestion
  (no push yet, min_context = 0) comes from ModelPredictor's padded window; the stream starts suggesting
  after its first push.  window="slots" reads a slot, which holds the window's carry only once c pairs
  were pushed."""
  ready = config.c if options.min_context is None else max(options.min_context, 1)
  return is_ready(state, max(ready, config.c) if options.window == "slots" else ready)


def _window_logits(params, state, *, config, options: StreamOptions, all_full=None):
  if options.window != "auto":
    all_full = options.window == "slots"   # chosen on the host: no cond in the program
  return incremental.window_logits(params, state, config=config, unroll=options.unroll, all_full=all_full)[1]


def _predict(params, state, seg, eps, *, config, options: StreamOptions, all_full=None):
  transition_logits = _window_logits(params, state, config=config, options=options, all_full=all_full)
  return _decode_ready(*_decoder_inputs(transition_logits, seg, state.actions[-1]), eps,
                       _ready(state, config, options), decode=options.decode)


def _push_and_inputs(params, state, frame, action, seg, *, config, options: StreamOptions):
  """``_step`` up to the decoder: ``(state, transitions, init_states, ready)`` (``RobotStream``'s split)."""
  state = incremental.push(params, state, frame, action, config=config)
  transitions, init_states = _decoder_inputs(_window_logits(params, state, config=config, options=options),
                                             seg, state.actions[-1])
  return state, transitions, init_states, _ready(state, config, options)


def _decode_ready(transitions, init_states, eps, ready, *, decode: dec.DecodeConfig):
  return mask_unready(dec.decode_traced(transitions, init_states, decode, eps), ready)


def _step(params, state, frame, action, seg, eps, *, config, options: StreamOptions, all_full=None):
  state = incremental.push(params, state, frame, action, config=config)
  return state, _predict(params, state, seg, eps, config=config, options=options, all_full=all_full)


def _step_batch(params, states, frames, actions, segs, eps, *, config, options: StreamOptions, chunk):
  # After this push every robot has a full window (the usual case): one predicate for the batch keeps
  # window_carry's cond a cond under the vmap, so the LSTM does not re-run the buffers too.
  all_full = jnp.all(states.count + 1 >= config.c) if options.window == "auto" else None

  def one(inputs):
    state, frame, action, seg = inputs
    return _step(params, state, frame, action, seg, eps, config=config, options=options, all_full=all_full)

  inputs = (states, frames, actions, segs)
  if chunk is None or chunk >= frames.shape[0]:
    return jax.vmap(one)(inputs)
  return jax.lax.map(one, inputs, batch_size=chunk)  # vmap over chunks of robots, the chunks in sequence


def _window(params, frames, actions, seg, eps, *, config, options: StreamOptions):
  _, transition_logits = network.SatsNetwork(config, unroll=options.unroll).apply({"params": params}, frames, actions)
  return dec.decode_traced(*_decoder_inputs(transition_logits, seg, actions[-1]), options.decode, eps)


# The jitted entry points; ``step`` and ``step_batch`` donate the state (argument 1).
_predict_jit = jax.jit(_predict, static_argnames=("config", "options", "all_full"))
_step_jit = jax.jit(_step, static_argnames=("config", "options", "all_full"), donate_argnums=(1,))
_step_batch_jit = jax.jit(_step_batch, static_argnames=("config", "options", "chunk"), donate_argnums=(1,))
_window_jit = jax.jit(_window, static_argnames=("config", "options"))
_push_and_inputs_jit = jax.jit(_push_and_inputs, static_argnames=("config", "options"), donate_argnums=(1,))
_decode_ready_jit = jax.jit(_decode_ready, static_argnames=("decode",))


def predict_and_decode(params, state: StreamState, seg, *, config: ModelConfig, k: int = 5, eps=0.1,
                       beam_per_state: int | None = None, min_context: int | None = None,
                       unroll: int | bool = 1, decode_unroll: int | bool | None = None,
                       window: str = "auto", plane_gather: str = "auto",
                       decode_config: dec.DecodeConfig | None = None) -> dec.Suggestions:
  """Suggestions from the buffered window (jitted; no push).

  Args:
    params: the network's params (the ``params`` collection).
    state: the robot's ``StreamState``.
    seg: [H, W] uint8 segmentation of the frame pushed last.
    config: the network's ``ModelConfig`` (static).
    k: suggestions (static).
    eps: the decoder's fork threshold (traced: a new value does not retrace).
    beam_per_state: the decoder's branches per FG state (static; default k).
    min_context: suggest once this many pairs were pushed (static; default c).
    unroll: the unroll factor of the LSTM scans and of the decoder's step
      scan (static; True: every step inlined, fewer kernel launches on a
      GPU, a longer compile; the result does not depend on it).
    decode_unroll: the decoder's step scan's own unroll factor (static;
      None: ``unroll``), e.g. the decoder inlined and the LSTM rolled.
    window: where the window's LSTM carry comes from (static): ``"auto"``
      picks on the device (a ``lax.cond``: the slot once ``c`` pairs were
      pushed, else the buffer); ``"slots"`` always reads the slot, with no
      cond, and every row is invalid until ``c`` pairs were pushed (for a
      caller that counts its pushes: switch to it after the c-th); ``"buffer"``
      re-runs the LSTM over the buffer on every call.  The suggestions are
      the same (up to float rounding) wherever they are valid.
    plane_gather: the decoder's ``plane_gather`` (static; ``DecodeConfig``
      says what each does): a compile option, the same suggestions up to
      float rounding.
    decode_config: the decoder's other options (default ``ASSISTANT_DECODE``,
      the assistant's rules); ``k``, ``eps``, ``beam_per_state``,
      ``plane_gather`` and the unroll above replace its own.

  Returns:
    ``Suggestions`` (``actions [k, L]``, ``probs [k]``, ``images [k, L, H, W]``,
    ``waypoints [k, L, 2]``, ``valid [k]``); all invalid until
    ``is_ready(state, min_context)``.
  """
  options, eps = _stream_options(k=k, eps=eps, beam_per_state=beam_per_state, min_context=min_context,
                                  unroll=unroll, decode_unroll=decode_unroll, window=window,
                                  plane_gather=plane_gather, decode_config=decode_config)
  return _predict_jit(params, state, jnp.asarray(seg, jnp.uint8), eps, config=config, options=options)


def step(params, state: StreamState, frame, action, seg, *, config: ModelConfig, k: int = 5, eps=0.1,
         beam_per_state: int | None = None, min_context: int | None = None,
         unroll: int | bool = 1, decode_unroll: int | bool | None = None,
         window: str = "auto", plane_gather: str = "auto",
         decode_config: dec.DecodeConfig | None = None) -> tuple[StreamState, dec.Suggestions]:
  """The call per new frame: push (encode one frame) + predict + decode, one jit.

  Args:
    params: the network's params.
    state: the robot's ``StreamState`` (donated: use the one returned).
    frame: [H, W, 3] uint8, the frame shown when ``action`` was issued.
    action: [] int, that action.
    seg: [H, W] uint8 segmentation of ``frame``.
    config, k, eps, beam_per_state, min_context, unroll, decode_unroll, window, plane_gather, decode_config: as
      for ``predict_and_decode`` (``window="slots"`` once this push makes ``c``).

  Returns:
    ``(new state, Suggestions)``; the suggestions are those of
    ``predict_and_decode`` on the new state.
  """
  options, eps = _stream_options(k=k, eps=eps, beam_per_state=beam_per_state, min_context=min_context,
                                  unroll=unroll, decode_unroll=decode_unroll, window=window,
                                  plane_gather=plane_gather, decode_config=decode_config)
  return _step_jit(params, state, jnp.asarray(frame, jnp.uint8), jnp.asarray(action, jnp.int32),
                   jnp.asarray(seg, jnp.uint8), eps, config=config, options=options)


def step_batch(params, states: StreamState, frames, actions, segs, *, config: ModelConfig, k: int = 5, eps=0.1,
               beam_per_state: int | None = None, min_context: int | None = None,
               chunk: int | None = None, unroll: int | bool = 1,
               decode_unroll: int | bool | None = None, window: str = "auto",
               plane_gather: str = "auto",
               decode_config: dec.DecodeConfig | None = None) -> tuple[StreamState, dec.Suggestions]:
  """``step`` for B robots in one jitted call (``jax.vmap`` over robots).

  Args:
    params: the network's params, shared by the robots.
    states: ``StreamState`` with a leading [B] (``jax.vmap(lambda _: init_stream(config))``
      or a stack of single states); donated: use the ones returned.
    frames: [B, H, W, 3] uint8.
    actions: [B] int.
    segs: [B, H, W] uint8.
    config, k, eps, beam_per_state, min_context, unroll, decode_unroll, window, plane_gather, decode_config: as
      for ``step``, shared by the batch (``"auto"`` decides for the whole batch at once: the slots when every
      robot has ``c`` pushes).
    chunk: at most this many robots in flight at once (static; None: all B).
      The chunks run one after the other inside the same call, which bounds
      the memory of the [chunk, L, H, W, S, S] transitions.

  Returns:
    ``(new states, Suggestions)``, each with a leading [B].
  """
  options, eps = _stream_options(k=k, eps=eps, beam_per_state=beam_per_state, min_context=min_context,
                                  unroll=unroll, decode_unroll=decode_unroll, window=window,
                                  plane_gather=plane_gather, decode_config=decode_config)
  return _step_batch_jit(params, states, jnp.asarray(frames, jnp.uint8), jnp.asarray(actions, jnp.int32),
                         jnp.asarray(segs, jnp.uint8), eps, config=config, options=options, chunk=chunk)


def init_stream_batch(config: ModelConfig, robots: int) -> StreamState:
  """``init_stream`` for ``robots`` robots (a leading [B] on every field)."""
  return jax.tree.map(lambda x: jnp.broadcast_to(x, (robots,) + x.shape), init_stream(config))


def predict_window_and_decode(params, frames, actions, seg, *, config: ModelConfig, k: int = 5, eps=0.1,
                              beam_per_state: int | None = None, unroll: int | bool = 1) -> dec.Suggestions:
  """The same prediction from a whole window, without reuse: all c frames encoded (one jit).

  Args:
    params: the network's params.
    frames: [c, H, W, 3] uint8, the window ``f[t-c .. t-1]``, oldest first.
    actions: [c] int, ``a[t-c .. t-1]``.
    seg: [H, W] uint8 segmentation of ``frames[-1]``.
    config, k, eps, beam_per_state, unroll: as for ``predict_and_decode``.

  Returns:
    ``Suggestions``.
  """
  options, eps = _stream_options(k=k, eps=eps, beam_per_state=beam_per_state, unroll=unroll)
  return _window_jit(params, jnp.asarray(frames, jnp.uint8), jnp.asarray(actions, jnp.int32),
                     jnp.asarray(seg, jnp.uint8), eps, config=config, options=options)


def default_stream_unroll(backend: str | None = None) -> int:
  """``RobotStream``'s scan unroll on ``backend`` (default: JAX's): the fastest measured there.

  On an H100 in bfloat16, of the unrolls 1, 2, 4, 5, 10 and all, 4 and 5 were the fastest and all the
  slowest (``benchmarks/results/decoder_e2e_<device>.json``); on a 2-core CPU, 64x64, 1 against 5
  (``benchmarks/cpu_latency.py``'s ``stream_unroll_p50_ms``).
  """
  return 1 if (backend or jax.default_backend()) == "cpu" else 5


def default_stream_split(backend: str | None = None) -> bool:
  """Whether ``RobotStream`` runs its step as two programs on ``backend`` (default: JAX's): the network's
  (push, window, transitions) then the decoder's.  On a 2-core CPU at 64x64 the two take less than the
  one (``benchmarks/cpu_latency.py``: ``stream_p50_ms`` against ``stream_one_program_p50_ms``); on a
  GPU the one program is ``decoder_e2e``'s measured step."""
  return (backend or jax.default_backend()) == "cpu"


class RobotStream:
  """One robot's stream of predictions: ``step`` with params cast once and the window chosen on the host.

  ``step(frame, action, seg) -> Suggestions`` is ``streaming.step`` on the
  robot's state; the suggestions are the same (up to float rounding) as
  ``step``'s with ``window="auto"``.  Two programs are compiled, one for the
  first ``c - 1`` pushes (``window="buffer"``) and one for the rest
  (``"slots"``); ``reset()`` starts a new task.

  Args:
    params: the network's params (float32; cast here once to the compute dtype).
    config: the network's ``ModelConfig``.
    k, eps, beam_per_state, min_context, unroll, decode_unroll, plane_gather, decode_config: as for ``step``;
      ``unroll`` defaults to ``default_stream_unroll()``, the fastest measured on the backend.
    split: run each step as two programs, the network's then the decoder's (default
      ``default_stream_split()``, the faster on the backend); the same suggestions.
  """

  def __init__(self, params, config: ModelConfig, *, k: int = 5, eps=0.1, beam_per_state: int | None = None,
               min_context: int | None = None, unroll: int | bool | None = None,
               decode_unroll: int | bool | None = None, plane_gather: str = "auto",
               decode_config: dec.DecodeConfig | None = None, split: bool | None = None):
    unroll = default_stream_unroll() if unroll is None else unroll
    self.split = default_stream_split() if split is None else bool(split)
    self.config = config
    self.params = network.inference_params(params, config)
    options, self._eps = _stream_options(k=k, eps=eps, beam_per_state=beam_per_state, min_context=min_context,
                                          unroll=unroll, decode_unroll=decode_unroll, plane_gather=plane_gather,
                                          decode_config=decode_config)
    self._options = {w: dataclasses.replace(options, window=w) for w in ("buffer", "slots")}
    self.reset()

  def reset(self) -> None:
    """A new task: nothing pushed."""
    self.state = init_stream(self.config)
    self.pushed = 0

  def step(self, frame, action, seg) -> dec.Suggestions:
    """Pushes (frame, action) and returns the suggestions; ``seg`` is ``frame``'s segmentation."""
    options = self._options["slots" if self.pushed + 1 >= self.config.c else "buffer"]
    inputs = (self.params, self.state, jnp.asarray(frame, jnp.uint8), jnp.asarray(action, jnp.int32),
              jnp.asarray(seg, jnp.uint8))
    if self.split:
      self.state, transitions, init_states, ready = _push_and_inputs_jit(*inputs, config=self.config,
                                                                         options=options)
      suggestions = _decode_ready_jit(transitions, init_states, self._eps, ready, decode=options.decode)
    else:
      self.state, suggestions = _step_jit(*inputs, self._eps, config=self.config, options=options)
    self.pushed += 1
    return suggestions
