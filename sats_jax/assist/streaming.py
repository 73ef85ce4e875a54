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
   (the network's transitions, ``probs=True``, and ``init_states_from(seg, last action)``), and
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
* ``StreamInference(params, config, robots, decode)``: the assistant's
  inference for B robots (``Assistant`` predicts through it for a
  ``ModelPredictor``), the fastest way to run the stream: params cast once
  (``network.inference_params``), pushes queued and counted on the host, so
  each call runs a program without the device-side cond (the window's LSTM
  re-run over the buffers, or read from the slots once every robot asked for
  has ``c`` pushes).  On a CPU it runs the network and the decoder as two
  programs (``platform.FASTEST["cpu"].stream_split``), which there take less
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
import numpy as np

from sats_jax import decode as dec
from sats_jax import platform
from sats_jax.assist.rules import RULES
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


def _init_states(seg, last_action):
  """One window's decoder ``init_states`` from its segmentation and last action (``init_states_from``)."""
  return init_states_from(jnp.asarray(seg)[None], jnp.asarray(last_action)[None])[0]


def _ready(state, config, options: StreamOptions):
  """Whether the stream suggests yet.  A stream holds encoded pushed frames only: a cold-start suggestion
  (no push yet, min_context = 0) comes from ModelPredictor's padded window; the stream starts suggesting
  after its first push.  window="slots" reads a slot, which holds the window's carry only once c pairs
  were pushed."""
  ready = config.c if options.min_context is None else max(options.min_context, 1)
  return is_ready(state, max(ready, config.c) if options.window == "slots" else ready)


def _window_transitions(params, state, *, config, options: StreamOptions, all_full=None):
  if options.window != "auto":
    all_full = options.window == "slots"   # chosen on the host: no cond in the program
  return incremental.window_logits(params, state, config=config, unroll=options.unroll, all_full=all_full,
                                   probs=True)[1]


def _predict(params, state, seg, eps, *, config, options: StreamOptions, all_full=None):
  transitions = _window_transitions(params, state, config=config, options=options, all_full=all_full)
  return _decode_ready(transitions, _init_states(seg, state.actions[-1]), eps,
                       _ready(state, config, options), decode=options.decode)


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
  _, transitions = network.SatsNetwork(config, unroll=options.unroll).apply({"params": params}, frames, actions,
                                                                           probs=True)
  return dec.decode_traced(transitions, _init_states(seg, actions[-1]), options.decode, eps)


# The jitted entry points; ``step`` and ``step_batch`` donate the state (argument 1).
_predict_jit = jax.jit(_predict, static_argnames=("config", "options", "all_full"))
_step_jit = jax.jit(_step, static_argnames=("config", "options", "all_full"), donate_argnums=(1,))
_step_batch_jit = jax.jit(_step_batch, static_argnames=("config", "options", "chunk"), donate_argnums=(1,))
_window_jit = jax.jit(_window, static_argnames=("config", "options"))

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


def _decode_rows(transitions, init_states, eps, *, decode: dec.DecodeConfig) -> dec.Suggestions:
  """``decode_batch`` inside a trace: one robot's unbatched program for B = 1 (its numbers), else a vmap."""
  if transitions.shape[0] == 1:
    return jax.tree.map(lambda x: x[None], dec.decode_traced(transitions[0], init_states[0], decode, eps))
  return jax.vmap(lambda t, s: dec.decode_traced(t, s, decode, eps))(transitions, init_states)


def _select(mask, new, old):
  """Per robot (a leading [B] on every leaf): ``new`` where ``mask``, else ``old``."""
  return jax.tree.map(lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b), new, old)


def _advance(params, states, fresh, push, prime, frames, actions, *, config):
  """One round of ``StreamInference``'s updates for B robots: the rows of ``fresh`` restart
  (``init_stream``), then the rows of ``push`` push ``(frames, actions)`` and the rows of ``prime``
  fill their buffer with the encoding of ``frames`` (a cold start; nothing pushed)."""
  states = _select(fresh, init_stream_batch(config, fresh.shape[0]), states)
  features = jax.vmap(lambda f: incremental.encode_frame(params, f, config=config))(frames)
  pushed = jax.vmap(lambda s, f, a: incremental.push_features(params, s, f, a, config=config))(
      states, features, actions)
  primed = states._replace(features=jnp.broadcast_to(features[:, None], states.features.shape).astype(
      states.features.dtype))
  return _select(push, pushed, _select(prime, primed, states))


def _advance_and_inputs(params, states, fresh, push, prime, frames, actions, segs, *, config, unroll, all_full):
  """``_advance``, then every robot's window: ``(states, transitions, init_states, action_probs)``."""
  states = _advance(params, states, fresh, push, prime, frames, actions, config=config)
  action_logits, transitions = jax.vmap(lambda s: incremental.window_logits(
      params, s, config=config, unroll=unroll, all_full=all_full, probs=True))(states)
  return (states, transitions, init_states_from(segs, states.actions[:, -1]),
          jax.nn.softmax(action_logits.astype(jnp.float32), axis=-1))


def _advance_and_decode(params, states, fresh, push, prime, frames, actions, segs, eps, *, config, unroll,
                        all_full, decode):
  states, transitions, init_states, action_probs = _advance_and_inputs(
      params, states, fresh, push, prime, frames, actions, segs, config=config, unroll=unroll, all_full=all_full)
  return states, _decode_rows(transitions, init_states, eps, decode=decode), action_probs


_advance_jit = jax.jit(_advance, static_argnames=("config",), donate_argnums=(1,))
_advance_and_inputs_jit = jax.jit(_advance_and_inputs, static_argnames=("config", "unroll", "all_full"),
                                  donate_argnums=(1,))
_advance_and_decode_jit = jax.jit(_advance_and_decode, static_argnames=("config", "unroll", "all_full", "decode"),
                                  donate_argnums=(1,))
_decode_rows_jit = jax.jit(_decode_rows, static_argnames=("decode",))


class StreamInference:
  """The assistant's predictions for B robots from their streams: each frame is encoded once, on device.

  What ``Assistant`` predicts through for a ``ModelPredictor`` (``ModelPredictor.inference``), with
  the interface of ``assistant.WindowInference``, its reference for any ``Predictor``:

  * ``reset(i)``: robot ``i`` starts a task (nothing pushed);
  * ``push(i, frame, action)``: robot ``i`` issued ``action`` at ``frame``; queued on the host and
    pushed (encoded, ``incremental.push``) on the next ``suggest``;
  * ``suggest(rows, frames, segs) -> (Suggestions, action_probs)``: the suggestions of the robots
    ``rows`` (a leading axis of ``len(rows)``, device arrays), decoded with ``decode``;
    ``frames[n]`` is robot ``rows[n]``'s current frame and ``segs[n]`` the segmentation of the
    frame it pushed last (of the current frame before its first push).

  A robot with nothing pushed yet (a cold start: the model's ``min_context`` is 0) predicts from
  its current frame in every slot with ``NO_ACTION``, as ``predictor.pad_window`` pads such a
  window: its buffer is primed with that frame's encoding, which the task's first push (of the
  same frame) then writes again.  Every call runs the whole batch of B robots (one trace; the
  rows not asked for are computed and dropped, as the window path pads its batch), the window's
  LSTM carry read from the slots when every robot asked for has ``c`` pushes, else re-run over
  the buffers (two programs, chosen on the host).  On a CPU the network and the decoder run as
  two programs (``platform.FASTEST[...].stream_split``), on a GPU as one.  The suggestions are
  ``WindowInference``'s on the same windows, up to float rounding.

  Args:
    params: the network's params (float32; cast once, ``network.inference_params``).
    config: the network's ``ModelConfig``.
    robots: B.
    decode: the decoder's options (default ``assistant.RULES``); its ``eps`` travels as an array.
    min_context: the fewest pushes a robot is asked for (checked in ``suggest``; None: ``c``).
    unroll: the LSTM scans' unroll (None: the impl's fastest, ``platform.FASTEST[...].stream_unroll``).
    split: the network's and the decoder's programs apart (None: the impl's fastest).
  """

  def __init__(self, params, config: ModelConfig, robots: int, decode: dec.DecodeConfig = RULES, *,
               min_context: int | None = None, unroll: int | bool | None = None, split: bool | None = None):
    if robots < 1:
      raise ValueError(f"StreamInference needs at least one robot, got {robots}")
    options = StreamOptions(decode=decode, min_context=min_context, unroll=unroll).resolved()
    self.config, self.robots, self.decode = config, int(robots), options.decode
    self.unroll = options.unroll
    self.min_context = config.c if min_context is None else int(min_context)
    self.split = platform.FASTEST[self.decode.impl].stream_split if split is None else bool(split)
    self._eps = jnp.asarray(decode.eps, jnp.float32)
    self.params = network.inference_params(params, config)
    h, w = config.image_size
    self._blank = (np.zeros((self.robots, h, w, 3), np.uint8), np.zeros((self.robots, h, w), np.uint8))
    self.states = init_stream_batch(config, self.robots)
    self.pushed = np.zeros(self.robots, np.int64)     # pushes of each robot's task, queued ones included
    self._fresh = np.zeros(self.robots, bool)         # reset since the last call
    self._queue: list[list] = [[] for _ in range(self.robots)]

  def reset(self, i: int) -> None:
    self._queue[i], self.pushed[i], self._fresh[i] = [], 0, True

  def push(self, i: int, frame, action: int) -> None:
    self._queue[i].append((np.asarray(frame, np.uint8), int(action)))
    self.pushed[i] += 1

  def suggest(self, rows, frames, segs) -> tuple[dec.Suggestions, jax.Array]:
    rows = [int(i) for i in rows]
    if not rows:
      raise ValueError("suggest needs at least one robot")
    short = [i for i in rows if self.pushed[i] < self.min_context]
    if short:
      raise ValueError(f"robots {short} have fewer than min_context={self.min_context} pushes")
    # The queued pushes, oldest first, in rounds aligned to the last: every robot's last push goes into the
    # round that also predicts; a cold start (nothing pushed, nothing queued) is primed there too.
    rounds = max(len(q) for q in self._queue)
    for r in range(rounds - 1):
      self.states = _advance_jit(self.params, self.states, *self._round(r - rounds + 1, ()), config=self.config)
    fresh, push, prime, frame_in, action_in = self._round(0, rows, frames)
    seg_in = self._blank[1].copy()
    seg_in[rows] = np.asarray(segs, np.uint8)
    all_full = bool(np.all(self.pushed[rows] >= self.config.c))
    inputs = (self.params, self.states, fresh, push, prime, frame_in, action_in, seg_in)
    if self.split:
      self.states, transitions, init_states, action_probs = _advance_and_inputs_jit(
          *inputs, config=self.config, unroll=self.unroll, all_full=all_full)
      suggestions = _decode_rows_jit(transitions, init_states, self._eps, decode=self.decode)
    else:
      self.states, suggestions, action_probs = _advance_and_decode_jit(
          *inputs, self._eps, config=self.config, unroll=self.unroll, all_full=all_full, decode=self.decode)
    self._queue = [[] for _ in range(self.robots)]
    if rows == list(range(self.robots)):
      return suggestions, action_probs
    index = jnp.asarray(rows)
    return jax.tree.map(lambda x: x[index], suggestions), action_probs[index]

  def warm_up(self) -> None:
    """Compiles every program ``suggest`` can run (both windows), on a copy: no robot's state changes."""
    frames, segs = self._blank
    none = np.zeros(self.robots, bool)
    inputs = (none, none, none, frames, np.zeros(self.robots, np.int32))
    copy = lambda: jax.tree.map(jnp.copy, self.states)
    outputs = [_advance_jit(self.params, copy(), *inputs, config=self.config)]
    for all_full in (False, True):
      if self.split:
        out = _advance_and_inputs_jit(self.params, copy(), *inputs, segs, config=self.config, unroll=self.unroll,
                                      all_full=all_full)
        outputs.append(_decode_rows_jit(*out[1:3], self._eps, decode=self.decode))
      else:
        outputs.append(_advance_and_decode_jit(self.params, copy(), *inputs, segs, self._eps, config=self.config,
                                               unroll=self.unroll, all_full=all_full, decode=self.decode))
    jax.block_until_ready(outputs)

  def _round(self, offset: int, rows, frames=None):
    """One round's host inputs: the queued pair ``offset`` from each queue's end (0: its last), and the
    primes of the cold ``rows`` (``frames`` their current frames); ``_fresh`` is spent by the first round."""
    frame_in, _ = self._blank
    frame_in, action_in = frame_in.copy(), np.zeros(self.robots, np.int32)
    push = np.zeros(self.robots, bool)
    for i, queue in enumerate(self._queue):
      if len(queue) >= 1 - offset:
        frame_in[i], action_in[i] = queue[len(queue) - 1 + offset]
        push[i] = True
    prime = np.zeros(self.robots, bool)
    for n, i in enumerate(rows):
      if self.pushed[i] == 0:
        frame_in[i], prime[i] = frames[n], True
    fresh, self._fresh = self._fresh, np.zeros(self.robots, bool)
    return fresh, push, prime, frame_in, action_in
