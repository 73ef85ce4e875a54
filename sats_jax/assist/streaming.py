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

* ``step(params, state, frame, action, seg, *, config, options) -> (state,
  Suggestions)``: push + predict + decode, the call per new frame;
* ``predict_and_decode(params, state, seg, ...) -> Suggestions``: the same on the
  buffer as it is (no push);
* ``step_batch``: ``step`` vmapped over robots (``chunk`` bounds the robots in
  flight at once: the transitions of 1024 robots at 64x64, L = 20 are 33 GB);
* ``predict_window_and_decode(params, frames, actions, seg, ...)``: the same
  prediction from a whole window without reuse (all ``c`` frames encoded), in
  one jit too: the baseline the benchmark compares with;
* ``RobotStream(params, config, options)``: one robot's loop around ``step``,
  the fastest way to call it: params cast once (``network.inference_params``)
  and the pushes counted on the host, so each call runs a program without the
  device-side cond (``window="buffer"`` before ``c`` pushes, ``"slots"``
  after).  On a CPU it runs the step as two programs, the network's then the
  decoder's (``platform.FASTEST["cpu"].stream_split``), which there take less
  than the one.

Every option is a field of one frozen ``StreamOptions`` (the decoder's
``DecodeConfig`` in it); left unset, the LSTM's and the decoder's unroll are
the impl's fastest (``platform.FASTEST``: 5 on a GPU, 1 on a CPU), as is the
decoder's plane formulation.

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
assistant's rules (``assistant.RULES``) unless the options say otherwise.

Each jitted entry point compiles once per (network config, ``StreamOptions``,
shapes): the options' ``eps`` (``decode.eps``) travels as a float32 array,
so a new value does not retrace.
``step`` and ``step_batch`` donate the state they are given: use the state
they return (the old one's buffers are reused for it).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from sats_jax import decode as dec
from sats_jax import platform
from sats_jax.assist.assistant import RULES
from sats_jax.assist.predictor import init_states_from
from sats_jax.model import incremental, network
from sats_jax.model.configs import ModelConfig
from sats_jax.model.incremental import StreamState, init_stream, is_ready  # noqa: F401 (re-exported)

WINDOWS = ("auto", "slots", "buffer")


@dataclasses.dataclass(frozen=True)
class StreamOptions:
  """Everything a streaming call takes besides the network's config: one static argument.

  Attributes:
    decode: the decoder's options (default ``assistant.RULES``, the assistant's); its ``eps`` is traced
      (a new value does not retrace), its ``unroll`` None follows ``unroll`` below.
    min_context: suggest once this many pairs were pushed (None: ``c``).
    unroll: the LSTM scans' unroll factor (an int >= 1 or True: all steps inlined; None: the impl's fastest,
      ``platform.FASTEST[...].stream_unroll``).  The result does not depend on it.
    window: where the window's LSTM carry comes from: ``"auto"`` picks on the
      device (a ``lax.cond``: the slot once ``c`` pairs were pushed, else the
      buffer); ``"slots"`` always reads the slot, with no cond, and every row
      is invalid until ``c`` pairs were pushed (for a caller that counts its
      pushes: switch to it after the c-th); ``"buffer"`` re-runs the LSTM over
      the buffer on every call.  The suggestions are the same (up to float
      rounding) wherever they are valid.
  """
  decode: dec.DecodeConfig = RULES
  min_context: int | None = None
  unroll: int | bool | None = None
  window: str = "auto"

  def __post_init__(self):
    if not isinstance(self.decode, dec.DecodeConfig):
      raise TypeError(f"StreamOptions.decode must be a DecodeConfig, got {type(self.decode).__name__}")
    if self.unroll is not None:
      dec.check_unroll(self.unroll)
    if self.window not in WINDOWS:
      raise ValueError(f"window={self.window!r}: expected one of {', '.join(WINDOWS)}")

  def resolved(self) -> "StreamOptions":
    """The options as a call compiles them: the impl, both unrolls and the plane formulation set
    (``platform.FASTEST`` where left unset) and ``eps`` zeroed (it travels as an array)."""
    impl = platform.resolve(self.decode.impl)
    unroll = platform.FASTEST[impl].stream_unroll if self.unroll is None else self.unroll
    decode = dataclasses.replace(self.decode, impl=impl, eps=0.0,
                                 unroll=unroll if self.decode.unroll is None else self.decode.unroll).resolved()
    return dataclasses.replace(self, decode=decode, unroll=unroll)

  def eps(self) -> jax.Array:
    """The decoder's ``eps`` as the float32 array the jitted calls take."""
    return jnp.asarray(self.decode.eps, jnp.float32)


def _compiled(options: StreamOptions) -> tuple[StreamOptions, jax.Array]:
  if not isinstance(options, StreamOptions):
    raise TypeError(f"options must be a StreamOptions, got {type(options).__name__}")
  return options.resolved(), options.eps()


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

DEFAULT = StreamOptions()


def predict_and_decode(params, state: StreamState, seg, *, config: ModelConfig,
                       options: StreamOptions = DEFAULT) -> dec.Suggestions:
  """Suggestions from the buffered window (jitted; no push).

  Args:
    params: the network's params (the ``params`` collection).
    state: the robot's ``StreamState``.
    seg: [H, W] uint8 segmentation of the frame pushed last.
    config: the network's ``ModelConfig`` (static).
    options: ``StreamOptions`` (static but for ``decode.eps``).

  Returns:
    ``Suggestions`` (``actions [k, L]``, ``probs [k]``, ``images [k, L, H, W]``,
    ``waypoints [k, L, 2]``, ``valid [k]``, ``prefix_probs [k]``, ``step_probs [k, L]``); all invalid
    until ``is_ready(state, options.min_context)``.
  """
  options, eps = _compiled(options)
  return _predict_jit(params, state, jnp.asarray(seg, jnp.uint8), eps, config=config, options=options)


def step(params, state: StreamState, frame, action, seg, *, config: ModelConfig,
         options: StreamOptions = DEFAULT) -> tuple[StreamState, dec.Suggestions]:
  """The call per new frame: push (encode one frame) + predict + decode, one jit.

  Args:
    params: the network's params.
    state: the robot's ``StreamState`` (donated: use the one returned).
    frame: [H, W, 3] uint8, the frame shown when ``action`` was issued.
    action: [] int, that action.
    seg: [H, W] uint8 segmentation of ``frame``.
    config, options: as for ``predict_and_decode`` (``window="slots"`` once this push makes ``c``).

  Returns:
    ``(new state, Suggestions)``; the suggestions are those of
    ``predict_and_decode`` on the new state.
  """
  options, eps = _compiled(options)
  return _step_jit(params, state, jnp.asarray(frame, jnp.uint8), jnp.asarray(action, jnp.int32),
                   jnp.asarray(seg, jnp.uint8), eps, config=config, options=options)


def step_batch(params, states: StreamState, frames, actions, segs, *, config: ModelConfig,
               options: StreamOptions = DEFAULT, chunk: int | None = None) -> tuple[StreamState, dec.Suggestions]:
  """``step`` for B robots in one jitted call (``jax.vmap`` over robots).

  Args:
    params: the network's params, shared by the robots.
    states: ``StreamState`` with a leading [B] (``init_stream_batch`` or a stack of single states);
      donated: use the ones returned.
    frames: [B, H, W, 3] uint8.
    actions: [B] int.
    segs: [B, H, W] uint8.
    config, options: as for ``step``, shared by the batch (``window="auto"`` decides for the whole batch
      at once: the slots when every robot has ``c`` pushes).
    chunk: at most this many robots in flight at once (static; None: all B).
      The chunks run one after the other inside the same call, which bounds
      the memory of the [chunk, L, H, W, S, S] transitions.

  Returns:
    ``(new states, Suggestions)``, each with a leading [B].
  """
  options, eps = _compiled(options)
  return _step_batch_jit(params, states, jnp.asarray(frames, jnp.uint8), jnp.asarray(actions, jnp.int32),
                         jnp.asarray(segs, jnp.uint8), eps, config=config, options=options, chunk=chunk)


def init_stream_batch(config: ModelConfig, robots: int) -> StreamState:
  """``init_stream`` for ``robots`` robots (a leading [B] on every field)."""
  return jax.tree.map(lambda x: jnp.broadcast_to(x, (robots,) + x.shape), init_stream(config))


def predict_window_and_decode(params, frames, actions, seg, *, config: ModelConfig,
                              options: StreamOptions = DEFAULT) -> dec.Suggestions:
  """The same prediction from a whole window, without reuse: all c frames encoded (one jit).

  Args:
    params: the network's params.
    frames: [c, H, W, 3] uint8, the window ``f[t-c .. t-1]``, oldest first.
    actions: [c] int, ``a[t-c .. t-1]``.
    seg: [H, W] uint8 segmentation of ``frames[-1]``.
    config, options: as for ``predict_and_decode`` (``min_context`` and ``window`` do not apply).

  Returns:
    ``Suggestions``.
  """
  options, eps = _compiled(options)
  return _window_jit(params, jnp.asarray(frames, jnp.uint8), jnp.asarray(actions, jnp.int32),
                     jnp.asarray(seg, jnp.uint8), eps, config=config, options=options)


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
    options: as for ``step`` (its ``window`` is chosen here).
    split: run each step as two programs, the network's then the decoder's (None: the impl's fastest,
      ``platform.FASTEST[...].stream_split``); the same suggestions.
  """

  def __init__(self, params, config: ModelConfig, options: StreamOptions = DEFAULT, *, split: bool | None = None):
    options, self._eps = _compiled(options)
    self.split = platform.FASTEST[options.decode.impl].stream_split if split is None else bool(split)
    self.config = config
    self.options = options
    self.params = network.inference_params(params, config)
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
