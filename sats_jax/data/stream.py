"""Training windows from a stream of fresh autopilot episodes, generated on the device and never stored.

A fixed dataset shows the network the same 2,200 episodes again and again;
the world makes a new one in milliseconds on a GPU.  ``EpisodeStream`` makes
*pools* of fresh episodes with the dataset's own generator
(``autopilot.plan_instances``: its sequence types, tau noise, backgrounds,
yaws and, for ``real``, its look) and rolls them out with the MJX world on
the device (``autopilot.make_rollout``; ``backend="cpu"``: MuJoCo C, for
tests), so the frames go from the renderer to the learner without the host
store in between.  The trainer (``model.train.train_and_evaluate(stream=...)``)
trains ``refresh_steps`` steps on pool ``k`` while pool ``k + 1`` is
dispatched behind them, then switches; a batch's windows are drawn
uniformly, with replacement, from the pool's windows.

Seeds.  Pool ``k`` is ``plan_instances(dataset, instances, seed=STREAM_SEED_BASE + k)``.
Datasets are generated with small seeds (``sats generate --seed``, 0 by
default: the held-out split of the shipped data) and missions plan theirs at
``MISSION_SEED_OFFSET + seed`` (``assist.operators``; calibration missions at
``TRAINING_SEED_BASE`` and up, evaluations below), so a stream never replays a
held-out or mission episode as long as mission seeds stay below
``MISSION_SEED_LIMIT`` (checked by the tests; ``data`` does not import ``assist``).
The pools a run used are written to its workdir (``stream.json``) with every
checkpoint; a resumed run goes on with the next pool.

Shapes.  A pool's episodes are padded to a multiple of ``length_multiple``
actions, and never to less than an earlier pool's, so one program (rollout,
window gather) serves every pool after the longest so far.  A pool is ``PackedEpisodes`` with episode ``e`` at slots
``e * (T + 1) ...`` and a window table ``[B * T, 2]`` (its first ``size`` rows real).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sats_jax.data import autopilot as AP
from sats_jax.data import windows as W

STREAM_SEED_BASE = 2_000_003     # plan seed of pool 0; pool k: STREAM_SEED_BASE + k
MISSION_SEED_LIMIT = 900_000     # mission seeds stay below this (plan seeds MISSION_SEED_OFFSET + seed)
STREAM_FILE = "stream.json"


@dataclasses.dataclass(frozen=True)
class StreamConfig:
  """What a stream generates and how long each pool trains.

  Attributes:
    dataset: the generator's dataset (``real``, ``gm``, ``wb``, ``pb``).
    instances: episodes per sequence type and pool (gm: 22 types, so 8 make 176 episodes).
    refresh_steps: train steps on one pool before the next.
    share: the stream's share of each batch (the rest from the ``--data`` training split); (0, 1].
    backend: ``mjx`` (on the device) or ``cpu`` (MuJoCo C, one episode at a time: tests).
    yaws: camera yaws drawn per episode (the dataset's: 0).
    length_multiple: pools are padded to a multiple of this many actions (few shapes, few compiles).
    pools: None (default): every pool fresh; P: the first P pools' episodes again and again (pool k is
      pool k mod P, rolled out anew: the compute of a stream, the data of a fixed set of P pools; the
      data-scaling experiment's 1x, 5x, 25x).
  """
  dataset: str = "gm"
  instances: int = 8
  refresh_steps: int = 100
  share: float = 1.0
  backend: str = "mjx"
  yaws: tuple[float, ...] = (0.0,)
  length_multiple: int = 32
  pools: int | None = None

  def validate(self) -> "StreamConfig":
    if self.dataset not in AP.SCENE_OF:
      raise ValueError(f"unknown stream dataset {self.dataset!r}; choose one of {', '.join(AP.SCENE_OF)}")
    if self.instances < 1 or self.refresh_steps < 1 or self.length_multiple < 1:
      raise ValueError(f"stream instances, refresh_steps and length_multiple must be >= 1, got {self.instances}, "
                       f"{self.refresh_steps} and {self.length_multiple}")
    if self.pools is not None and self.pools < 1:
      raise ValueError(f"stream pools must be >= 1 (or None: every pool fresh), got {self.pools}")
    if not 0 < self.share <= 1:
      raise ValueError(f"the stream's share of a batch must be in (0, 1], got {self.share}")
    if self.backend not in ("mjx", "cpu"):
      raise ValueError(f"stream backend must be mjx or cpu, got {self.backend!r}")
    return self

  def to_dict(self) -> dict:
    return {**dataclasses.asdict(self), "yaws": list(self.yaws)}


def pool_seed(k: int) -> int:
  """The plan seed of pool ``k``."""
  if k < 0:
    raise ValueError(f"pool index must be >= 0, got {k}")
  return STREAM_SEED_BASE + int(k)


class Pool(NamedTuple):
  """One pool's windows on the device (``arrays``, what ``batch`` reads) and what it holds."""
  arrays: tuple        # (PackedEpisodes, table [B * T, 2] int32, size [] int32)
  index: int           # k
  seed: int            # its plan seed
  episodes: int
  windows: int


def _padded_length(lengths, multiple: int) -> int:
  return int(-(-max(lengths) // multiple) * multiple)


class EpisodeStream:
  """Pools of fresh episodes at a model's image size, as window sources (module docstring)."""

  def __init__(self, config: StreamConfig, image_size, context: int, min_context: int | None):
    from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
    from sats_jax.world import camera as K  # pylint: disable=g-import-not-at-top
    self.config = config.validate()
    self.context, self.min_context = int(context), min_context
    h, w = (int(v) for v in image_size)
    self.cam = K.CameraConfig(height=h, width=w)
    self.world = G._world(AP.SCENE_OF[config.dataset], config.backend)  # pylint: disable=protected-access
    self.length = 0   # the padded length of the pools so far (actions)

  def seed(self, k: int) -> int:
    """The plan seed of the ``k``-th pool a run trains on (``pool_seed(k mod pools)`` with ``pools``)."""
    return pool_seed(k if self.config.pools is None else k % self.config.pools)

  def instances(self, k: int) -> list:
    """The ``k``-th pool's planned episodes (host; no rollout)."""
    return AP.plan_instances(self.config.dataset, self.config.instances, seed=self.seed(k), yaws=self.config.yaws)

  def pool(self, k: int, sharding=None) -> Pool:
    """Pool ``k``, rolled out and packed on the device (dispatched: nothing waits for it here but a compile).

    ``sharding``: a ``NamedSharding`` splitting the leading axis over a mesh (the trainer's batch sharding):
    the episodes are rolled out split over its devices, each device filming its share (the pool is padded
    to a multiple of the devices with copies of its last episode, which no window reads).  None: the
    default device.
    """
    real = self.instances(k)
    devices = 1 if sharding is None else sharding.mesh.size
    insts = real + real[-1:] * (-len(real) % devices)
    lengths = np.array([len(i.actions) for i in insts], np.int32)
    # One length for every pool but the longest-yet's: the rollout and the window gather compile once per
    # length, and the length only grows.
    self.length = length = max(self.length, _padded_length(lengths, self.config.length_multiple))
    rgb, seg = self._rollout(insts, length, sharding)            # [B, T + 1, ...] split over the devices
    b, slots = len(insts), length + 1
    actions = np.zeros((b, slots), np.int32)
    for e, inst in enumerate(insts):                               # past the end: the last action repeated
      actions[e, :lengths[e]] = inst.actions
      actions[e, lengths[e]:] = inst.actions[-1]
    table = W.window_index(lengths[:len(real)], context=self.context, min_context=self.min_context)
    if not len(table):
      raise ValueError(f"stream pool {k}: no window (every episode has at most {self.min_context} actions)")
    padded = np.zeros((b * length, 2), np.int32)
    padded[:len(table)] = table
    packed = W.PackedEpisodes(
        actions=jnp.asarray(actions.reshape(-1)), rgb=rgb.reshape((b * slots,) + rgb.shape[2:]),
        seg=seg.reshape((b * slots,) + seg.shape[2:]), start=jnp.arange(b, dtype=jnp.int32) * slots,
        length=jnp.asarray(lengths), episode_id=jnp.arange(b, dtype=jnp.int32))
    arrays = (packed, jnp.asarray(padded), jnp.int32(len(table)))
    if sharding is not None:   # every device holds the whole pool: a step's windows are read where it runs
      arrays = jax.device_put(arrays, jax.sharding.NamedSharding(sharding.mesh, jax.sharding.PartitionSpec()))
    return Pool(arrays, k, self.seed(k), len(real), len(table))

  def _rollout(self, insts, length: int, sharding):
    place = jnp.asarray if sharding is None else functools.partial(jax.device_put, device=sharding)
    if self.config.backend == "mjx":   # the rollout's program is partitioned as its inputs are placed
      ep = AP.pad_batch(insts, length, AP.scene_positions(self.world.sm))
      rgb, seg, _ = AP.make_rollout(self.world, self.cam)(jax.tree.map(place, ep))
      return rgb, seg
    frames = [AP.rollout_cpu(self.world, self.cam, inst) for inst in insts]   # the C backend: tests

    def pad(x):   # [T_e + 1, ...] -> [T + 1, ...], the last frame repeated (never read)
      return np.concatenate([x, np.repeat(x[-1:], length + 1 - len(x), axis=0)])

    return (place(np.stack([pad(ep["rgb"]) for ep in frames])), place(np.stack([pad(ep["seg"]) for ep in frames])))


def batch(arrays, key, *, batch_size: int, context: int, future: int) -> dict:
  """``batch_size`` windows drawn uniformly, with replacement, from a pool's ``arrays`` (traceable).

  Returns the batch dict (``windows.BATCH_FIELDS``).
  """
  packed, table, size = arrays
  rows = table[jax.random.randint(key, (batch_size,), 0, size)]
  windows = W.batch_windows(packed, rows[:, 0], rows[:, 1], context=context, future=future)
  return {k: getattr(windows, k) for k in BATCH_FIELDS}


BATCH_FIELDS = W.BATCH_FIELDS   # a stream's batches hold what a stored dataset's do
