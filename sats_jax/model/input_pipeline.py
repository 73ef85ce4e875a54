"""Where training windows come from: a dataset folder or in-memory arrays, split 80/20.

A ``Source`` is one split: host arrays (placed on the devices once, replicated),
its number of windows, and a jittable ``gather(arrays, ids) -> batch`` that
builds the batch of windows ``ids`` on device.  Two kinds:

* ``dataset_sources(dir, ...)``: a ``sats_jax.data.store`` folder, split by
  sequence instance with ``windows.split_episodes`` (the paper's 80/20), each
  side packed with ``windows.pack_episodes``; a batch is ``windows.gather_windows``
  of rows of ``windows.window_index``.  The coupling to the data layer's API is
  ``_dataset_split`` and ``_packed_source`` (and ``losses.transition_pairs``).
* ``mixture_sources(dirs, weights, ...)``: several dataset folders (generated
  ones and recordings, ``data.recording``) packed together, each split 80/20
  on its own; training windows are resampled so that dataset ``d`` makes a
  ``weights[d] / sum(weights)`` share of an epoch (a small recording is
  repeated, a large dataset thinned); held-out windows are all kept.
* ``array_sources(examples, ...)``: a dict of stacked examples (the fields
  below with a leading [N]), for tests and for data made without the store;
  held out by ``episode`` when the dict has it, else by example.

A batch is a dict of (``Windows`` fields without ``episode`` / ``t``)::

  obs_actions    [B, c] int32
  obs_frames     [B, c, H, W, 3] uint8
  future_actions [B, L] int32
  future_valid   [B, L] bool
  init_state     [B, H, W] int32
  future_states  [B, L, H, W] int32
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from sats_jax.actions import NUM_ACSS, NUM_ACTIONS
from sats_jax.data import windows as W
from sats_jax.model.configs import ModelConfig

BATCH_FIELDS = W.BATCH_FIELDS
_DTYPES = {"obs_actions": np.int32, "obs_frames": np.uint8, "future_actions": np.int32,
           "future_valid": np.bool_, "init_state": np.int32, "future_states": np.int32}


@dataclasses.dataclass(frozen=True)
class Source:
  """One split of windows.

  Attributes:
    arrays: pytree of NumPy arrays the batches are gathered from.
    size: number of windows.
    gather: ``(arrays, ids [B] int32) -> batch dict``, traceable (runs inside jit).
    description: for logs, e.g. ``"gm: 40 episodes, 1200 windows"``.
  """
  arrays: Any
  size: int
  gather: Callable[[Any, Any], dict]
  description: str


def example_shapes(config: ModelConfig) -> dict[str, tuple[int, ...]]:
  """Per-example shape of each batch field under ``config``."""
  h, w = config.image_size
  c, big_l = config.c, config.L
  return {"obs_actions": (c,), "obs_frames": (c, h, w, 3), "future_actions": (big_l,),
          "future_valid": (big_l,), "init_state": (h, w), "future_states": (big_l, h, w)}


def abstract_batch(config: ModelConfig, batch_size: int) -> dict[str, jax.ShapeDtypeStruct]:
  return {k: jax.ShapeDtypeStruct((batch_size, *s), _DTYPES[k]) for k, s in example_shapes(config).items()}


def synthetic_batch(config: ModelConfig, batch_size: int, seed: int = 0) -> dict[str, np.ndarray]:
  """Random (valid) examples of the right shapes: benchmarks and tests."""
  rng = np.random.default_rng(seed)
  shapes = example_shapes(config)
  batch = {}
  for k, shape in shapes.items():
    shape = (batch_size, *shape)
    if k == "obs_frames":
      batch[k] = rng.integers(0, 256, shape, dtype=np.uint8)
    elif k == "future_valid":
      batch[k] = np.ones(shape, bool)
    else:
      high = NUM_ACTIONS if k.endswith("actions") else NUM_ACSS
      batch[k] = rng.integers(0, high, shape).astype(np.int32)
  return batch


# --- in-memory arrays ------------------------------------------------------------------

def check_examples(examples: Mapping[str, Any], config: ModelConfig, what: str = "examples") -> dict:
  """Validates stacked examples against ``config``; returns them as NumPy in the batch dtypes.

  Raises:
    ValueError: naming the missing or mismatched field.
  """
  if not isinstance(examples, Mapping):
    raise ValueError(f"{what} must be a dict of stacked arrays, got {type(examples).__name__}")
  missing = [k for k in BATCH_FIELDS if k not in examples]
  if missing:
    raise ValueError(f"{what} lack {', '.join(missing)}; required: {', '.join(BATCH_FIELDS)}")
  out = {k: np.asarray(examples[k]) for k in BATCH_FIELDS}
  n = len(out["obs_actions"])
  if n < 1:
    raise ValueError(f"{what} are empty")
  for k, shape in example_shapes(config).items():
    if out[k].shape != (n, *shape):
      raise ValueError(f"{what}: {k} must have shape {(n, *shape)} for config c={config.c}, L={config.L}, "
                       f"image {config.image_size[0]}x{config.image_size[1]}; got {out[k].shape}")
  if out["obs_frames"].dtype != np.uint8:
    raise ValueError(f"{what}: obs_frames must be uint8 (0..255; the model normalises), got {out['obs_frames'].dtype}")
  for k, high in (("obs_actions", NUM_ACTIONS), ("future_actions", NUM_ACTIONS),
                  ("init_state", NUM_ACSS), ("future_states", NUM_ACSS)):
    if not np.issubdtype(out[k].dtype, np.integer):
      raise ValueError(f"{what}: {k} must be integer indices, got {out[k].dtype}")
    if out[k].min() < 0 or out[k].max() >= high:
      raise ValueError(f"{what}: {k} must be in [0, {high}), got range [{out[k].min()}, {out[k].max()}]")
  if "episode" in examples:
    out["episode"] = np.asarray(examples["episode"]).reshape(-1)
    if len(out["episode"]) != n:
      raise ValueError(f"{what}: episode must have {n} entries, got {len(out['episode'])}")
  return {k: v.astype(_DTYPES.get(k, v.dtype), copy=False) for k, v in out.items()}


def _take(arrays, ids):
  return {k: jnp.take(arrays[k], ids, axis=0) for k in BATCH_FIELDS}


def _array_source(examples: dict, rows: np.ndarray, what: str) -> Source:
  arrays = {k: examples[k][rows] for k in BATCH_FIELDS}
  return Source(arrays, len(rows), _take, f"{what}: {len(rows)} windows")


def _holdout(n: int, fraction: float, seed: int) -> np.ndarray:
  """Which of n items are held out: round(n * fraction), at least 1 when n >= 2, none when n < 2."""
  if n < 2:
    return np.zeros(n, bool)
  k = min(max(int(np.floor(n * fraction + 0.5)), 1), n - 1)
  held = np.zeros(n, bool)
  held[np.random.default_rng(seed).permutation(n)[:k]] = True
  return held


def array_sources(examples: Mapping[str, Any], config: ModelConfig, eval_examples: Mapping[str, Any] | None = None,
                  test_fraction: float = 0.2, seed: int = 0) -> tuple[Source, Source | None]:
  """(train, test) sources from stacked examples.

  Args:
    examples: dict of the batch fields with a leading [N] (and optionally
      ``episode`` [N]: then whole episodes are held out).
    config: the model config the shapes must match.
    eval_examples: the held-out examples, if given apart (then nothing is split off).
    test_fraction: held-out share of the episodes (or examples).
    seed: the split's seed.

  Returns:
    ``(train, test)``; ``test`` is None when there is nothing to hold out.
  """
  examples = check_examples(examples, config)
  n = len(examples["obs_actions"])
  if eval_examples is not None:
    held_out = check_examples(eval_examples, config, "eval examples")
    return (_array_source(examples, np.arange(n), "train"),
            _array_source(held_out, np.arange(len(held_out["obs_actions"])), "test"))
  if "episode" in examples:
    episodes, which = np.unique(examples["episode"], return_inverse=True)
    test = _holdout(len(episodes), test_fraction, seed)[which]
  else:
    test = _holdout(n, test_fraction, seed)
  train = _array_source(examples, np.flatnonzero(~test), "train")
  return train, (_array_source(examples, np.flatnonzero(test), "test") if test.any() else None)


# --- dataset folders ---------------------------------------------------------------------

def _dataset_split(dataset, test_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
  if test_fraction == 0:   # nothing held out (fine-tuning on every recorded task)
    return np.arange(len(dataset), dtype=np.int64), np.zeros(0, np.int64)
  return W.split_episodes(dataset.meta, test_fraction=test_fraction, seed=seed)


def _packed_source(dataset, ids: np.ndarray, config: ModelConfig, what: str,
                   min_context: int | None = None, packed=None, table=None) -> Source | None:
  """Episodes ``ids`` packed on one time axis, with their (e, t) window table (t >= min_context).

  ``packed`` and ``table`` given (a mixture): they are used as they are.
  """
  if packed is None:
    if not len(ids):
      return None
    packed = W.pack_episodes(dataset, ids)
    table = W.window_index(packed.length, context=config.c, min_context=min_context)
  if not len(table):
    return None
  c, big_l = config.c, config.L

  def gather(arrays, window_ids):
    packed_arrays, rows = arrays
    rows = jnp.take(rows, window_ids, axis=0)
    windows = W.gather_windows(packed_arrays, rows[:, 0], rows[:, 1], context=c, future=big_l)
    return {k: getattr(windows, k) for k in BATCH_FIELDS}

  return Source((packed, table), len(table), gather,
                f"{what}: {len(packed.length)} episodes, {len(table)} windows")


def _load_checked(data_dir, config: ModelConfig):
  """The complete, verified dataset of a folder, with frames of the config's size."""
  from sats_jax.data import store  # pylint: disable=g-import-not-at-top
  dataset = store.load_dataset(data_dir, verify=True)
  if not dataset.complete:
    raise store.DatasetError(f"{data_dir}: the dataset is incomplete (its writer is still open or was killed); "
                             "finish it (rerun sats generate with the same --out) before using it")
  if tuple(dataset.image_size) != tuple(config.image_size):
    h, w = dataset.image_size
    raise ValueError(f"{data_dir} has {h}x{w} frames but the model config expects "
                     f"{config.image_size[0]}x{config.image_size[1]}; pass --image-size {h} "
                     "or use data of the config's size")
  return dataset


def folder_source(data_dir: str | os.PathLike, config: ModelConfig) -> Source:
  """Every episode of a folder as one source of full windows (t >= c): a test set no model trained on.

  Raises:
    sats_jax.data.store.DatasetError: a missing, incomplete or corrupt folder.
    ValueError: frames of another size than the config's, or no full window.
  """
  dataset = _load_checked(data_dir, config)
  source = _packed_source(dataset, np.arange(len(dataset)), config, f"{dataset.name} (all)")
  if source is None:
    raise ValueError(f"{data_dir}: no full window: every episode has at most c={config.c} actions")
  return source


def dataset_sources(data_dir: str | os.PathLike, config: ModelConfig, test_fraction: float = 0.2,
                    seed: int = 0, min_context: int | None = None) -> tuple[Source, Source | None]:
  """(train, test) sources from a dataset folder, split by sequence instance.

  Training windows start at ``t >= min_context`` (default c; smaller adds the
  warm-start windows of ``sats_jax.data.windows``); held-out windows are
  always full (t >= c), the paper's evaluation.

  Raises:
    sats_jax.data.store.DatasetError: a missing, incomplete or corrupt folder.
    ValueError: frames of another size than the config's, or no training window.
  """
  dataset = _load_checked(data_dir, config)
  train_ids, test_ids = _dataset_split(dataset, test_fraction, seed)
  name = dataset.name
  train = _packed_source(dataset, train_ids, config, f"{name} train", min_context)
  if train is None:
    raise ValueError(f"{data_dir}: no training window: every training episode has at most "
                     f"{config.c if min_context is None else min_context} actions")
  return train, _packed_source(dataset, test_ids, config, f"{name} test")


def mixture_table(table: np.ndarray, owner: np.ndarray, weights, seed: int = 0) -> np.ndarray:
  """Window rows resampled so that dataset ``d`` (``owner`` of each row) has a ``w_d / sum(w)`` share.

  The epoch keeps its length (``len(table)``); dataset ``d`` gets
  ``round(len(table) * w_d / sum(w))`` rows (at least one when ``w_d > 0``),
  its windows in a fixed random order, repeated as often as needed.

  Args:
    table: [N, 2] window rows.
    owner: [N] int the dataset of each row.
    weights: per dataset, >= 0 (a 0 leaves a dataset out of training).
    seed: the order's seed.

  Returns:
    [M, 2] int32 rows.
  """
  weights = np.asarray(weights, np.float64)
  total = len(table)
  rng = np.random.default_rng(seed)
  parts = []
  for d, w in enumerate(weights):
    rows = table[owner == d]
    if w <= 0 or not len(rows):
      continue
    count = max(1, int(round(total * w / weights.sum())))
    parts.append(rows[np.resize(rng.permutation(len(rows)), count)])
  return np.concatenate(parts).astype(np.int32)


def mixture_sources(data_dirs, weights, config: ModelConfig, test_fraction: float = 0.2, seed: int = 0,
                    min_context: int | None = None) -> tuple[Source, Source | None]:
  """(train, test) sources from several dataset folders mixed with ``weights`` (module docstring).

  Raises:
    sats_jax.data.store.DatasetError: a missing, incomplete or corrupt folder.
    ValueError: weights that do not match the folders or are not >= 0 with one > 0, frames of another
      size than the config's, or a weighted folder without a training window.
  """
  data_dirs = list(data_dirs)
  weights = [1.0] * len(data_dirs) if weights is None else [float(w) for w in weights]
  if len(weights) != len(data_dirs):
    raise ValueError(f"{len(data_dirs)} --data folders but {len(weights)} weights: give one weight per folder")
  if any(not np.isfinite(w) or w < 0 for w in weights) or not any(w > 0 for w in weights):
    raise ValueError(f"dataset weights must be >= 0 with at least one > 0, got {weights}")
  if len(data_dirs) == 1:
    return dataset_sources(data_dirs[0], config, test_fraction, seed, min_context)
  train_eps, test_eps, train_owner, names = [], [], [], []
  for d, data_dir in enumerate(data_dirs):
    dataset = _load_checked(data_dir, config)
    train_ids, test_ids = _dataset_split(dataset, test_fraction, seed)
    lengths = dataset.lengths
    first = config.c if min_context is None else min_context
    if weights[d] > 0 and not np.any(lengths[train_ids] > first):
      raise ValueError(f"{data_dir}: no training window: every training episode has at most {first} actions")
    train_eps += [dataset.episode(int(k)) for k in train_ids]
    train_owner += [d] * len(train_ids)
    test_eps += [dataset.episode(int(k)) for k in test_ids]
    names.append(f"{dataset.name}x{weights[d]:g}")
  packed = W.pack_episodes(train_eps)
  table = W.window_index(packed.length, context=config.c, min_context=min_context)
  table = mixture_table(table, np.asarray(train_owner)[table[:, 0]], weights, seed)
  train = _packed_source(None, None, config, f"mixture {'+'.join(names)} train", packed=packed, table=table)
  test = None
  if test_eps:
    packed = W.pack_episodes(test_eps)
    test = _packed_source(None, None, config, "mixture test", packed=packed,
                          table=W.window_index(packed.length, context=config.c))
  return train, test


def load_sources(data, config: ModelConfig, eval_data=None, test_fraction: float = 0.2,
                 seed: int = 0, min_context: int | None = None, weights=None) -> tuple[Source, Source | None]:
  """A dataset folder (str / PathLike), a list of them (mixed by ``weights``) or a dict of stacked examples
  -> (train, test) sources."""
  if isinstance(data, Mapping):
    return array_sources(data, config, eval_data, test_fraction, seed)
  if isinstance(data, (str, os.PathLike)):
    data = [data]
  if isinstance(data, (list, tuple)) and data and all(isinstance(d, (str, os.PathLike)) for d in data):
    if eval_data is not None:
      raise ValueError("eval_data goes with in-memory examples; a dataset folder is split by itself")
    return mixture_sources(data, weights, config, test_fraction, seed, min_context)
  raise ValueError(f"data must be dataset folders or a dict of stacked examples, got {type(data).__name__}")
