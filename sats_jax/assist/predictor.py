"""The one adapter between the assistant and the model: windows in, decoder inputs out.

The assistant needs, for each robot with a full observation window, the
decoder's inputs.  ``Predictor`` is that contract; everything the assistant
knows of ``sats_jax.model`` goes through this file, so a change in the model's
API is fixed here alone:

* ``predict(frames [B, c, H, W, 3] uint8, actions [B, c] int32, segs [B, H, W]
  uint8) -> Prediction``: ``frames[b, i]`` is the frame shown when
  ``actions[b, i]`` was issued (the oldest first), ``segs[b]`` the
  segmentation of the last of them (``frames[b, -1]``);
* ``Prediction.action_probs [B, L, 8]`` (softmax of the action logits),
  ``transitions [B, L, H, W, S, S]`` (row-stochastic, softmax over the last
  axis), ``init_states [B, H, W, S]``: the one-hot of ``acss_state(segs,
  actions[:, -1])``, the state the first transition starts from (the
  convention of ``sats_jax.data.windows``).

``ModelPredictor`` wraps trained params and a ``ModelConfig``: one jitted,
vmapped forward pass for the whole batch (one trace per batch size).
``load_predictor(dir)`` restores it from a ``sats train`` workdir (or one of its
step folders) into an abstract target built with ``jax.eval_shape``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from sats_jax.actions import NO_ACTION, NUM_ACSS, START_ACTION, acss_state


class Prediction(NamedTuple):
  """What the decoder needs for a batch of robots."""
  action_probs: jax.Array  # [B, L, 8] float32 per-step action distribution
  transitions: jax.Array   # [B, L, H, W, S, S] float32 rows sum to 1
  init_states: jax.Array   # [B, H, W, S] float32 one-hot current ACSS state


@runtime_checkable
class Predictor(Protocol):
  """Anything that turns observation windows into a ``Prediction``.

  Attributes:
    context: c, the observed steps a window holds.
    horizon: L, the predicted steps.
    image_size: (H, W) of the frames.
    min_context: (optional; default c) the fewest real steps a window may
      hold: a shorter one is padded in front with ``NO_ACTION`` (-1) and the
      oldest frame (``pad_window``), as the model was trained.
  """
  context: int
  horizon: int
  image_size: tuple[int, int]

  def predict(self, frames, actions, segs) -> Prediction:
    """[B, c, H, W, 3] uint8, [B, c] int32, [B, H, W] uint8 -> ``Prediction`` (batch B)."""
    ...


def init_states_from(segs, last_actions):
  """One-hot ACSS state of each pixel: ``acss_state(seg, last action)``.

  Args:
    segs: [B, H, W] int labels BG=0 RA=1 FG=2 of the last observed frame.
    last_actions: [B] int the action issued at that frame; ``NO_ACTION`` (a
      window with no observed step) reads as ``START_ACTION``, the
      convention of ``sats_jax.data.windows``.

  Returns:
    [B, H, W, S] float32.
  """
  segs = jnp.asarray(segs, jnp.int32)
  last = jnp.asarray(last_actions, jnp.int32)[:, None, None]
  last = jnp.where(last == NO_ACTION, START_ACTION, last)
  return jax.nn.one_hot(acss_state(segs, last), NUM_ACSS, dtype=jnp.float32)


def pad_window(frames, actions, context: int, first_frame=None) -> tuple[np.ndarray, np.ndarray]:
  """A window of ``n <= c`` real steps -> ``c`` slots: ``NO_ACTION`` and the first frame in front.

  The warm-start convention of ``sats_jax.data.windows`` (its first frame is
  the task's first, the reset view).

  Args:
    frames: [n, H, W, 3] uint8, oldest first, 0 <= n <= c.
    actions: [n] int.
    context: c.
    first_frame: [H, W, 3] the task's first frame, needed when n = 0 (a
      cold start: every slot is that frame with ``NO_ACTION``).

  Returns:
    ``(frames [c, H, W, 3] uint8, actions [c] int32)``.
  """
  actions = np.asarray(actions, np.int32).reshape(-1)
  n = len(actions)
  if n == 0:
    if first_frame is None:
      raise ValueError("a window with no step needs the task's first frame (first_frame)")
    return (np.repeat(np.asarray(first_frame, np.uint8)[None], context, axis=0),
            np.full(context, NO_ACTION, np.int32))
  frames = np.asarray(frames, np.uint8)
  if not n <= context or len(frames) != n:
    raise ValueError(f"a window needs 0..{context} steps with one frame each, got {n} actions and {len(frames)} frames")
  pad = context - n
  return (np.concatenate([np.repeat(frames[:1], pad, axis=0), frames]),
          np.concatenate([np.full(pad, NO_ACTION, np.int32), actions]))


def check_window_shapes(predictor, frames, actions, segs) -> None:
  """Raises ValueError naming the first input that does not fit ``predictor``."""
  c, (h, w) = predictor.context, predictor.image_size
  frames, actions, segs = np.shape(frames), np.shape(actions), np.shape(segs)
  if len(frames) != 5 or frames[1:] != (c, h, w, 3):
    raise ValueError(f"frames must be [B, {c}, {h}, {w}, 3] uint8, got {frames}")
  if actions != frames[:2]:
    raise ValueError(f"actions must be [B, {c}] = {frames[:2]}, got {actions}")
  if segs != (frames[0], h, w):
    raise ValueError(f"segs must be [B, {h}, {w}] = {(frames[0], h, w)}, got {segs}")


class ModelPredictor:
  """A trained ``SatsNetwork`` as a ``Predictor`` (jitted, batched over robots)."""

  def __init__(self, params, model_config, min_context: int | None = None):
    """Wraps ``params`` of ``SatsNetwork(model_config)``.

    Args:
      params: the network's params (the ``params`` collection).
      model_config: its ``sats_jax.model.ModelConfig``.
      min_context: the fewest real steps of a window it was trained on (the
        train config's ``min_context``; default c: full windows only; 0: it
        also predicts from a task's first frame alone).
    """
    self.model_config = model_config
    self.context = int(model_config.c)
    self.min_context = self.context if min_context is None else int(min_context)
    if not 0 <= self.min_context <= self.context:
      raise ValueError(f"min_context must be in [0, c={self.context}], got {min_context}")
    self.horizon = int(model_config.L)
    self.image_size = tuple(int(v) for v in model_config.image_size)
    self.params = params
    self._forward = _jitted_forward(model_config)

  def predict(self, frames, actions, segs) -> Prediction:
    """See ``Predictor.predict``; inputs may be NumPy (copied to the device once)."""
    check_window_shapes(self, frames, actions, segs)
    return self._forward(self.params, jnp.asarray(frames, jnp.uint8), jnp.asarray(actions, jnp.int32),
                         jnp.asarray(segs, jnp.uint8))


class _Forward:
  """The jitted forward pass of one architecture, shared by every predictor of it (one compile)."""

  def __init__(self, model_config):
    from sats_jax.model import network  # pylint: disable=g-import-not-at-top
    model = network.SatsNetwork(model_config)

    def forward(params, frames, actions, segs):
      action_logits, transitions = jax.vmap(functools.partial(model.apply, probs=True), in_axes=(None, 0, 0))(
          {"params": params}, frames, actions)
      return Prediction(action_probs=jax.nn.softmax(action_logits.astype(jnp.float32), axis=-1),
                        transitions=transitions,
                        init_states=init_states_from(segs, actions[:, -1]))

    self.fn = forward   # unjitted: tests count its traces (chex.assert_max_traces)
    self._jitted = jax.jit(forward)

  def __call__(self, *args):
    return self._jitted(*args)


@functools.lru_cache(maxsize=8)
def _jitted_forward(model_config) -> _Forward:
  return _Forward(model_config)


def predictor_from_bundle(path) -> ModelPredictor:
  """A ``ModelPredictor`` from a model bundle folder (``sats_jax.assist.bundle`` writes them).

  Raises:
    sats_jax.model.checkpoints.CheckpointError: a missing file, a checksum mismatch, or params that do
      not fit the config (``bundle.load_bundle`` raises it as a ``BundleError``).
  """
  from sats_jax.model import checkpoints as ckpt  # pylint: disable=g-import-not-at-top
  config, params, info = ckpt.load_bundle_params(path)
  return ModelPredictor(params, config.model, min_context=int(info.get("min_context", config.train.min_context)))


def load_predictor(checkpoint_dir, step: int | None = None) -> ModelPredictor:
  """Restores a ``ModelPredictor`` from what ``sats train`` left in its workdir.

  Args:
    checkpoint_dir: the training workdir (``config.json`` + ``checkpoints/``),
      its ``checkpoints`` folder, one step folder ``checkpoints/<step>``, or a
      model bundle (``sats_jax.assist.bundle``).
    step: the step to restore (default: the one named by the path, else the latest).

  Returns:
    The predictor.

  Raises:
    FileNotFoundError: no config or no checkpoint there (the message says what to pass).
    ValueError: a config or checkpoint this version cannot read.
  """
  from sats_jax.model import checkpoints as ckpt  # pylint: disable=g-import-not-at-top
  from sats_jax.model import train  # pylint: disable=g-import-not-at-top
  if ckpt.is_bundle(checkpoint_dir) and step is None:
    return predictor_from_bundle(checkpoint_dir)
  config, state = ckpt.load_workdir_state(checkpoint_dir, step,
                                          lambda config: train.abstract_state(config, train.make_mesh()))
  return ModelPredictor(state.params, config.model, min_context=config.train.min_context)
