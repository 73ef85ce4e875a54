"""The network N as a stream: encode each frame once, keep the last c features.

A robot shows one new frame per action, and a prediction needs the last ``c``
(frame, action) pairs.  ``SatsNetwork.__call__`` encodes all ``c`` frames on
every call, although ``c - 1`` of them were encoded by the previous call: in
``paper`` the encoder is most of a window's FLOPs (three 5x5 convolutions of
128 filters per frame).  This module keeps a buffer of the encoded features
instead, so a new step encodes ONE frame:

* ``init_stream(config) -> StreamState``: an empty buffer (a new task);
* ``push(params, state, frame, action, *, config) -> StreamState``: encodes
  ``frame`` (``SatsNetwork.encode`` on one frame) and shifts it and ``action``
  into the buffer, the oldest pair out;
* ``window_logits(params, state, *, config) -> (action_logits [L, A],
  transition_logits [L, H, W, S, S])``: ``observe_sequence`` over the ``c``
  buffered steps from ``initial_carry``, then ``predict``.  This is
  ``SatsNetwork.__call__`` on the window of the last ``c`` pushed frames and
  actions, up to float rounding of the encoder's batch size (tested to 1e-5
  in float32).

Before ``c`` pushes the buffer is a warm-start window as
``sats_jax.data.windows`` pads one: the slots before the task's first step
hold action ``NO_ACTION`` (-1, an all-zero one-hot) and the features of the
task's first frame (the first push fills every slot with them).  So after
``n < c`` pushes ``window_logits`` is the full forward on
``predictor.pad_window(f[0 .. n-1], a[0 .. n-1])``; whether the model may be
asked that is the training's ``min_context`` (``is_ready``).

The window convention is ``sats_jax.data.windows``'s and ``assist.predictor``'s:
push ``(f[i], a[i])``, the frame shown when action ``i`` was issued, so after
pushing step ``t - 1`` the buffer holds ``f[t-c .. t-1]`` and ``a[t-c .. t-1]``,
oldest first, and the prediction is of ``a[t ..]``.

The LSTM cannot simply be carried over from call to call: the network was
trained on windows that start from the zero carry, so the window of the last
``c`` pushes must be observed from ``initial_carry``.  Re-running the ``c``
observed steps on every call (what ``SatsNetwork.__call__`` does) puts ``c x
lstm_layers`` dependent cell steps (40 in ``paper``) before the ``L x
lstm_layers`` of the prediction, each a few small kernels on a GPU.  So the
stream keeps ``c`` LSTM carries in flight instead, ``slots``: slot ``m mod c``
holds the window that is complete once ``m`` pairs were pushed; the push that
made the count ``m - c + 1`` (the first pair of that window) reset it to
``initial_carry``.  A push resets the slot read last (it starts the window
``c`` pushes later) and advances all ``c`` slots by one observed step,
batched: ``lstm_layers`` dependent steps per call instead of ``c x
lstm_layers``, the same FLOPs.  Once ``c`` pairs were pushed ``window_carry``
reads its slot; before that (a warm-start window, padded) it runs the ``c``
steps over the buffer as before.  Both give the carry of ``observe_sequence``
on the window, up to float rounding (the batch size of the matmuls; tested to
1e-5 in float32).

With the ``lax.cond`` that picks slot or buffer on the device, the step was
no faster on an H100 than re-running the buffer: the cond waits on the host
for its predicate, as a loop iteration does.  So the host makes the choice
(``window_carry(all_full=True)``, ``streaming.step(window="slots")``); with
the params cast once that is ``decoder_speed.py``'s ``*_cast_slots``
variants (``benchmarks/results/decoder_e2e_<device>.json``).  A batch in which some robot is still within its first ``c`` pushes runs both
paths for every robot under the cond (``all_full``).

Why a shift and not a ring index for the buffer: it is ``c x F`` numbers (960
in ``paper``), so shifting it costs nothing next to one encoder pass, and it
stays oldest-first, which is the order ``observe_sequence`` reads.

Everything here is pure and written for ONE robot: ``jax.jit`` it with
``config`` static, ``jax.vmap`` it over robots (``state``, ``frame`` and
``action`` mapped, ``params`` not).  The features are kept in the compute
dtype (``config.dtype``), as ``encode`` returns them inside ``__call__``, so a
bfloat16 config streams exactly what its full forward computes.  This module
does not import the decoder (``sats_jax.decode`` is downstream of the model);
``sats_jax.assist.streaming`` composes the two into one jitted step.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from sats_jax.actions import NO_ACTION
from sats_jax.model import network
from sats_jax.model.configs import ModelConfig




class StreamState(NamedTuple):
  """One robot's observation buffer (a batch of robots adds a leading [B] to every field)."""
  features: jax.Array  # [c, F] compute dtype: encoded frames of the last c pushes, oldest first
  actions: jax.Array   # [c] int32: the actions issued at those frames (NO_ACTION before the first)
  count: jax.Array     # [] int32: pushes since init_stream (the buffer is full when >= c)
  slots: network.RecurrentState  # every leaf with a leading [c]: the LSTM carries in flight (module doc)


def init_stream(config: ModelConfig) -> StreamState:
  """An empty buffer (a new task): nothing pushed, every action ``NO_ACTION``.

  Args:
    config: the network's ``ModelConfig``.

  Returns:
    A ``StreamState`` with ``count`` 0.
  """
  return StreamState(
      features=jnp.zeros((config.c, config.visual_features), network.compute_dtype(config)),
      actions=jnp.full((config.c,), NO_ACTION, jnp.int32),
      count=jnp.zeros((), jnp.int32),
      slots=_initial_slots(config))


def _initial_slots(config: ModelConfig) -> network.RecurrentState:
  return jax.tree.map(lambda x: jnp.broadcast_to(x, (config.c,) + x.shape), network.initial_carry(config))


def is_ready(state: StreamState, min_context: int | None = None) -> jax.Array:
  """[] bool: at least ``min_context`` pairs were pushed (default c: a full window).

  Args:
    state: the buffer (a batch gives a [B] result).
    min_context: the fewest real steps the model was trained to see (the
      train config's ``min_context``; 1 with warm-start windows).
  """
  return state.count >= (state.actions.shape[-1] if min_context is None else min_context)


def encode_frame(params, frame, *, config: ModelConfig) -> jax.Array:
  """``SatsNetwork.encode`` on one frame.

  Args:
    params: the network's params (the ``params`` collection).
    frame: [H, W, 3] uint8.
    config: the network's ``ModelConfig`` (static).

  Returns:
    [F] features in the compute dtype.
  """
  frames = jnp.asarray(frame, jnp.uint8)[None]
  features = network.SatsNetwork(config).apply({"params": params}, frames, method=network.SatsNetwork.encode)
  return features[0]


def push_features(params, state: StreamState, features, action, *, config: ModelConfig) -> StreamState:
  """Shifts already-encoded ``features`` [F] and ``action`` [] into the buffer (the oldest pair out).

  The first push of a task also writes ``features`` into every older slot of
  the buffer: the warm-start padding repeats the task's first frame.  The
  LSTM slot read last is reset to ``initial_carry`` and every slot observes
  the new pair (the module docstring).
  """
  features = features.astype(state.features.dtype)
  action = jnp.asarray(action, jnp.int32)
  older = jnp.where(state.count == 0, features[None], state.features)
  c = state.actions.shape[-1]
  fresh = jnp.arange(c) == state.count % c
  slots = jax.tree.map(lambda x, x0: jnp.where(fresh.reshape((c,) + (1,) * (x.ndim - 1)), x0[None], x),
                       state.slots, network.initial_carry(config))
  observe = lambda carry: network.SatsNetwork(config).apply(  # noqa: E731
      {"params": params}, carry, features, action, method=network.SatsNetwork.observe)
  return StreamState(
      features=jnp.concatenate([older[1:], features[None]], axis=0),
      actions=jnp.concatenate([state.actions[1:], action.reshape(1)], axis=0),
      count=state.count + 1,
      slots=jax.vmap(observe)(slots))


def push(params, state: StreamState, frame, action, *, config: ModelConfig) -> StreamState:
  """Encodes ONLY the new frame and shifts it into the buffer; the LSTM slots observe it.

  Args:
    params: the network's params.
    state: the robot's buffer.
    frame: [H, W, 3] uint8, the frame shown when ``action`` was issued.
    action: [] int, the action issued (an index into G F B L R D P N).
    config: the network's ``ModelConfig`` (static).

  Returns:
    The new ``StreamState`` (``count`` + 1).
  """
  return push_features(params, state, encode_frame(params, frame, config=config), action, config=config)


def buffer_carry(params, state: StreamState, *, config: ModelConfig, unroll: int | bool = 1) -> network.RecurrentState:
  """The LSTM carry after the c buffered steps, from ``initial_carry``, run over the buffer (as ``__call__`` does)."""
  return network.SatsNetwork(config, unroll=unroll).apply(
      {"params": params}, network.initial_carry(config), state.features, state.actions,
      method=network.SatsNetwork.observe_sequence)


def window_carry(params, state: StreamState, *, config: ModelConfig, unroll: int | bool = 1,
                 all_full=None) -> network.RecurrentState:
  """The LSTM carry after the c buffered steps, from ``initial_carry``.

  Read from the slot that observed them once ``c`` pairs were pushed, else
  ``buffer_carry`` (a ``lax.cond``: one robot runs one branch).

  Args:
    params, state, config, unroll: as for ``window_logits``.
    all_full: None, or a [] bool computed outside a ``vmap`` over robots
      (whether every robot has ``c`` pushes): then the cond is on it and stays
      a cond under the vmap, where a per-robot predicate would run both
      branches for every robot.  Or a Python bool, the choice made on the
      host, with no cond: True reads the slot (right once ``c`` pairs were
      pushed; before that the slot holds a shorter window's carry, so the
      caller must not use the result), False runs ``buffer_carry``.
  """
  c = state.actions.shape[-1]
  full = state.count >= c
  slot = jax.tree.map(lambda x: jax.lax.dynamic_index_in_dim(x, state.count % c, keepdims=False), state.slots)
  if isinstance(all_full, bool):
    return slot if all_full else buffer_carry(params, state, config=config, unroll=unroll)

  def from_buffer():
    carry = buffer_carry(params, state, config=config, unroll=unroll)
    return jax.tree.map(lambda a, b: jnp.where(full, a, b), slot, carry)

  return jax.lax.cond(full if all_full is None else all_full, lambda: slot, from_buffer)


def window_logits(params, state: StreamState, *, config: ModelConfig, unroll: int | bool = 1, all_full=None,
                  probs: bool = False):
  """The network's output on the buffered window: observe the c steps, then predict.

  Args:
    params: the network's params.
    state: a buffer with at least one push (before ``c`` pushes the window is
      the warm-start padding of the module docstring).
    config: the network's ``ModelConfig`` (static).
    unroll: the LSTM scans' unroll factor (static; ``SatsNetwork.unroll``).
    all_full: see ``window_carry`` (a batch's shared predicate; None for one robot).
    probs: return the transitions instead of their logits (``SatsNetwork.predict``'s ``probs``, static).

  Returns:
    ``(action_logits [L, A] float32, transition_logits [L, H, W, S, S] compute
    dtype)``, as ``SatsNetwork.__call__`` on the window; with ``probs`` the
    transitions [L, H, W, S, S] float32 second.
  """
  carry = window_carry(params, state, config=config, unroll=unroll, all_full=all_full)
  return network.SatsNetwork(config, unroll=unroll).apply({"params": params}, carry, probs,
                                                          method=network.SatsNetwork.predict)


def step_logits(params, state: StreamState, frame, action, *, config: ModelConfig, unroll: int | bool = 1):
  """``push`` then ``window_logits``: (new state, (action_logits, transition_logits))."""
  state = push(params, state, frame, action, config=config)
  return state, window_logits(params, state, config=config, unroll=unroll)
