"""Windows: episodes -> training examples (observed steps, future actions, ACSS targets).

The convention (the decoder's contract, ``sats_jax.decode``).  For an episode of
``T`` actions ``a`` and ``T + 1`` frames ``f`` / labels ``seg`` (frame ``i`` is
what the camera shows when action ``i`` is issued) and a current time ``t``
with ``context <= t <= T - 1``:

* observed: ``obs_actions = a[t-c .. t-1]``, ``obs_frames = f[t-c .. t-1]``;
* the current per-pixel state: ``init_state = acss(seg[t-1], a[t-1])``
  (t = 0: ``acss(seg[0], START_ACTION)``, below);
* future step ``j = 0 .. L-1``: ``future_actions[j] = a[t+j]`` and
  ``future_states[j] = acss(seg[t+j], a[t+j])``;
* transition ``j`` is ``state[j-1] -> state[j]`` with ``state[-1] =
  init_state`` (``transition_pairs``): ``transitions[0]`` takes the current
  state to the first predicted step, and the action of the FG state reached by
  transition ``j`` is ``future_actions[j]``;
* warm start: a window may also start early, ``min_context <= t < context``
  (``window_index(..., min_context=m)``, m >= 0).  Observed slots before the
  episode's start are padding: action ``NO_ACTION`` (-1; its one-hot is all
  zeros) and the episode's first frame ``f[0]``.  So the model can suggest
  right after the first command of a task instead of after ``c`` of them.
* cold start, ``t = 0`` (m = 0): no step observed, every slot is padding (so
  the frames are ``f[0]``, the view at the task's start), and the current
  state is ``acss(seg[0], START_ACTION)``: the task before ended with its drop
  (``sats_jax.actions.START_ACTION`` = D).  The model then suggests the whole
  task, its first command (the grip) included.
* ``future_valid[j]`` is ``t + j <= T - 1``.  Past the end the targets are
  padding (they repeat the last valid step, so every value is a valid index)
  and the loss must mask them.  The frame after the last action, ``f[T]``, has
  no action and is never a target.

``acss(label, action)`` is ``sats_jax.actions.acss_state``: BG -> BG, RA -> RA,
FG -> FG-<action>.

On device, episodes are packed along one time axis (``pack_episodes``), the
flat list of (episode, t) windows comes from ``window_index``, and
``gather_windows`` (jitted; ``context`` and ``future`` static; ``batch_windows``
un-jitted) builds a batch.
``windows_reference`` is the plain NumPy oracle.  ``split_episodes`` is the
paper's 80/20 split, by sequence instance and stratified by sequence type.
"""

from __future__ import annotations

import zlib
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from sats_jax.actions import NO_ACTION, START_ACTION, acss_state

CONTEXT = 10  # c: observed steps (paper, section IV-E)
FUTURE = 20   # L: predicted steps


class Windows(NamedTuple):
  """Training examples; a batch adds a leading [B] to every field."""
  obs_actions: Any     # [c] int32 action indices a[t-c .. t-1] (NO_ACTION before the start)
  obs_frames: Any      # [c, H, W, 3] uint8 frames f[t-c .. t-1] (f[0] before the start)
  future_actions: Any  # [L] int32 a[t .. t+L-1] (padding past the end)
  future_valid: Any    # [L] bool t + j <= T - 1
  init_state: Any      # [H, W] int32 ACSS index acss(seg[t-1], a[t-1]) (t = 0: acss(seg[0], START_ACTION))
  future_states: Any   # [L, H, W] int32 ACSS index acss(seg[t+j], a[t+j])
  episode: Any         # [] int32 the episode's id (its index in the dataset)
  t: Any               # [] int32 the current time


# What a training batch holds: the ``Windows`` fields the train step reads (not ``episode`` and ``t``).
BATCH_FIELDS = ("obs_actions", "obs_frames", "future_actions", "future_valid", "init_state", "future_states")


class PackedEpisodes(NamedTuple):
  """Episodes on one time axis: episode e's slot i is ``start[e] + i``, i = 0 .. T_e."""
  actions: Any     # [N] int32, N = sum_e (T_e + 1); slot T_e (no action) repeats a[T_e - 1]
  rgb: Any         # [N, H, W, 3] uint8
  seg: Any         # [N, H, W] uint8 labels BG=0 RA=1 FG=2
  start: Any       # [E] int32 first slot of episode e
  length: Any      # [E] int32 T_e, actions of episode e
  episode_id: Any  # [E] int32 the id reported in Windows.episode


def normalize_frames(frames):
  """uint8 frames -> float32 in [-1, 1] (NumPy in, NumPy out; JAX in, JAX out)."""
  xp = jnp if isinstance(frames, jax.Array) else np
  return xp.asarray(frames, xp.float32) / 127.5 - 1.0


def transition_pairs(windows: Windows):
  """The ground-truth transitions of each future step: (from_state, to_state).

  Returns:
    ``(prev_states, next_states)``, both [..., L, H, W] int32: ``prev_states[j]``
    is ``init_state`` for ``j = 0`` and ``future_states[j - 1]`` after;
    ``next_states`` is ``future_states``.  The loss gathers the predicted row of
    ``prev_states[j]`` at each pixel and takes cross-entropy with
    ``next_states[j]``, masked by ``future_valid[j]``.
  """
  xp = jnp if isinstance(windows.future_states, jax.Array) else np
  init = windows.init_state[..., None, :, :]
  prev = xp.concatenate([init, windows.future_states[..., :-1, :, :]], axis=-3)
  return prev, windows.future_states


# --- host side: packing, indexing, splitting ----------------------------------------

def _episode_list(episodes, ids) -> tuple[list[dict], np.ndarray]:
  """(episode dicts, their ids) from a Dataset (by id) or a sequence of dicts."""
  if ids is None:
    ids = np.arange(len(episodes))
  ids = np.asarray(ids, np.int64).reshape(-1)
  if hasattr(episodes, "episode"):
    return [episodes.episode(int(k)) for k in ids], ids
  return [episodes[int(k)] for k in ids], ids


def pack_episodes(episodes, ids: Sequence[int] | None = None) -> PackedEpisodes:
  """Concatenates episodes along time for ``gather_windows`` (NumPy; ``jax.device_put`` it).

  Args:
    episodes: a ``Dataset`` or a sequence of episode dicts (``actions`` [T],
      ``rgb`` [T+1, H, W, 3] uint8, ``seg`` [T+1, H, W]).
    ids: which episodes, in order (default all); packed episode ``e`` is
      ``episodes[ids[e]]`` and reports ``ids[e]`` as its ``Windows.episode``.

  Returns:
    ``PackedEpisodes`` of NumPy arrays.
  """
  eps, ids = _episode_list(episodes, ids)
  if not eps:
    raise ValueError("no episodes to pack")
  lengths = np.array([len(ep["actions"]) for ep in eps], np.int64)
  for k, ep, t in zip(ids, eps, lengths):
    if t < 1 or len(ep["rgb"]) != t + 1 or len(ep["seg"]) != t + 1:
      raise ValueError(f"episode {k}: needs T >= 1 actions and T + 1 frames, got {t} and {len(ep['rgb'])}")
  actions = np.concatenate([np.append(ep["actions"], ep["actions"][-1]) for ep in eps]).astype(np.int32)
  start = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
  if start[-1] + lengths[-1] + 1 > np.iinfo(np.int32).max:
    raise ValueError("too many frames to index with int32")
  return PackedEpisodes(
      actions=actions,
      rgb=np.concatenate([np.asarray(ep["rgb"], np.uint8) for ep in eps]),
      seg=np.concatenate([np.asarray(ep["seg"], np.uint8) for ep in eps]),
      start=start.astype(np.int32),
      length=lengths.astype(np.int32),
      episode_id=ids.astype(np.int32),
  )


def window_index(lengths, context: int = CONTEXT, min_context: int | None = None) -> np.ndarray:
  """Every window (e, t), ``m <= t <= T_e - 1``, episode by episode, t ascending.

  Args:
    lengths: [E] actions per episode (``PackedEpisodes.length``), or a
      ``PackedEpisodes``; ``e`` indexes these episodes.
    context: c, observed steps.
    min_context: m, the fewest real observed steps a window has (0 <= m <= c;
      default c: full windows only).  Windows with ``t < c`` are warm-start
      windows, padded before the episode's start (module docstring).  An
      episode with ``T_e <= m`` has no window.

  Returns:
    [N, 2] int32 rows (e, t), N = sum_e max(0, T_e - m).
  """
  first = context if min_context is None else int(min_context)
  if not 0 <= first <= context:
    raise ValueError(f"min_context must be in [0, c={context}], got {min_context}")
  if isinstance(lengths, PackedEpisodes):
    lengths = lengths.length
  lengths = np.asarray(lengths, np.int64).reshape(-1)
  rows = [np.stack([np.full(t - first, e), np.arange(first, t)], axis=1)
          for e, t in enumerate(lengths) if t > first]
  if not rows:
    return np.zeros((0, 2), np.int32)
  return np.concatenate(rows).astype(np.int32)


def split_episodes(meta: Sequence[dict], test_fraction: float = 0.2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
  """The train/test split by sequence instance, stratified by sequence type.

  All episodes with the same (sequence_type, instance) go to the same side.  For
  a type with ``n`` instances, ``round(n * test_fraction)`` of them (at least 1
  and at most ``n - 1`` when ``n >= 2``; none when ``n == 1``) are test.  The
  choice is deterministic for a seed and per type (adding a type leaves the
  others' splits alone).

  Args:
    meta: per-episode metadata (``Dataset.meta``); needs ``sequence_type`` and ``instance``.
    test_fraction: in (0, 1).
    seed: the split's seed.

  Returns:
    ``(train_ids, test_ids)``: sorted int64 episode indices into ``meta``.
  """
  if not 0.0 < test_fraction < 1.0:
    raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
  by_type: dict[str, dict[int, list[int]]] = {}
  for k, m in enumerate(meta):
    by_type.setdefault(str(m["sequence_type"]), {}).setdefault(int(m["instance"]), []).append(k)
  train, test = [], []
  for seq_type in sorted(by_type):
    instances = sorted(by_type[seq_type])
    n = len(instances)
    n_test = 0 if n < 2 else min(max(int(np.floor(n * test_fraction + 0.5)), 1), n - 1)
    rng = np.random.default_rng([seed, zlib.crc32(seq_type.encode())])
    chosen = set(rng.permutation(n)[:n_test].tolist())
    for i, inst in enumerate(instances):
      (test if i in chosen else train).extend(by_type[seq_type][inst])
  return np.array(sorted(train), np.int64), np.array(sorted(test), np.int64)


# --- device side ------------------------------------------------------------------------

def _window(packed: PackedEpisodes, episode, t, context: int, future: int) -> Windows:
  """One example from packed episodes (no batch axis)."""
  start = packed.start[episode]
  length = packed.length[episode]
  obs_steps = t - context + jnp.arange(context, dtype=jnp.int32)   # < 0: before the start (padding)
  obs_slots = start + jnp.maximum(obs_steps, 0)
  obs_actions = jnp.where(obs_steps >= 0, packed.actions[obs_slots], NO_ACTION)
  obs_frames = packed.rgb[obs_slots]
  steps = t + jnp.arange(future, dtype=jnp.int32)
  valid = steps < length
  slots = start + jnp.minimum(steps, length - 1)
  future_actions = packed.actions[slots]
  future_seg = packed.seg[slots].astype(jnp.int32)
  prev = start + jnp.maximum(t - 1, 0)                             # t = 0: seg[0] and START_ACTION
  prev_action = jnp.where(t > 0, packed.actions[prev], START_ACTION)
  return Windows(
      obs_actions=obs_actions,
      obs_frames=obs_frames,
      future_actions=future_actions,
      future_valid=valid,
      init_state=acss_state(packed.seg[prev].astype(jnp.int32), prev_action).astype(jnp.int32),
      future_states=acss_state(future_seg, future_actions[:, None, None]).astype(jnp.int32),
      episode=packed.episode_id[episode],
      t=t,
  )


def batch_windows(packed: PackedEpisodes, episode, t, *, context: int = CONTEXT, future: int = FUTURE) -> Windows:
  """A batch of examples, built on device (``gather_windows`` is this, jitted).

  Call this one inside a caller's jitted step to fuse the gather into it.

  Args:
    packed: ``PackedEpisodes`` (device arrays; NumPy works but is copied each call).
    episode: [B] int32 packed-episode positions (``window_index`` column 0).
    t: [B] int32 current times (column 1); each must satisfy
      ``0 <= t <= T - 1`` (not checked on device); ``t < context`` is a
      warm-start window, padded before the episode's start (t = 0: cold start).
    context: c, static.
    future: L, static.

  Returns:
    ``Windows`` with a leading [B] on every field.
  """
  episode = jnp.asarray(episode, jnp.int32)
  t = jnp.asarray(t, jnp.int32)
  return jax.vmap(_window, in_axes=(None, 0, 0, None, None))(packed, episode, t, context, future)


gather_windows = jax.jit(batch_windows, static_argnames=("context", "future"))


def windows_reference(episodes, index, context: int = CONTEXT, future: int = FUTURE,
                      episode_ids: Sequence[int] | None = None) -> Windows:
  """NumPy oracle of ``gather_windows``, straight from the per-episode arrays.

  Args:
    episodes: a sequence of episode dicts (``actions``, ``rgb``, ``seg``).
    index: [B, 2] rows (position in ``episodes``, t).
    context, future: c and L.
    episode_ids: the id reported for each position (default: the position).

  Returns:
    ``Windows`` of NumPy arrays with a leading [B].
  """
  index = np.asarray(index, np.int64).reshape(-1, 2)
  if not len(index):
    raise ValueError("no windows to build: the index is empty")
  examples = []
  for e, t in index:
    ep = episodes[e]
    a = np.asarray(ep["actions"], np.int32)
    seg = np.asarray(ep["seg"], np.int32)
    big_t = len(a)
    assert 0 <= t <= big_t - 1, (e, t, big_t)
    steps = [min(t + j, big_t - 1) for j in range(future)]
    pad = max(context - t, 0)
    rgb = np.asarray(ep["rgb"], np.uint8)
    examples.append(Windows(
        obs_actions=np.concatenate([np.full(pad, NO_ACTION, np.int32), a[max(t - context, 0):t]]),
        obs_frames=np.concatenate([np.repeat(rgb[:1], pad, axis=0), rgb[max(t - context, 0):t]]),
        future_actions=a[steps],
        future_valid=np.array([t + j <= big_t - 1 for j in range(future)]),
        init_state=(acss_state(seg[t - 1], a[t - 1]) if t else acss_state(seg[0], START_ACTION)).astype(np.int32),
        future_states=np.stack([acss_state(seg[s], a[s]) for s in steps]).astype(np.int32),
        episode=np.int32(e if episode_ids is None else episode_ids[e]),
        t=np.int32(t),
    ))
  return Windows(*(np.stack(field) for field in zip(*examples)))
