"""``sats generate``: plan a dataset's instances, roll them out in batches, store them.

Resumable: the store knows which (sequence_type, instance) episodes are
committed, and only the rest are generated.  A seed fixes every instance (its
own SeedSequence), so a resumed run writes the same episodes as an
uninterrupted one on the same backend.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
import time

from sats_jax.data import autopilot as AP
from sats_jax.data import store
from sats_jax.world import camera as K
from sats_jax.world import make_world

DATASETS = ("real", "gm", "wb", "pb")


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
  dataset: str = "gm"
  instances: int | None = None        # per sequence type; None: the paper's (real 50, gm 100)
  seed: int = 0
  backend: str = "mjx"
  image_size: int = 64
  unseen: bool = False
  yaws: tuple[float, ...] = (0.0,)
  fixed_yaw: float | None = None      # every episode at this yaw (plan_instances' fixed_yaw)
  batch_size: int = 1024              # MJX episodes per device call (one padded shape, compiled once)
  shard_size: int = 64


# real 50 and gm 100 per type as in the paper; wb/pb: 15 per type x 20 types = 300 sequences.
PAPER_INSTANCES = {"real": 50, "gm": 100, "wb": 15, "pb": 15}


class Progress:
  """The generation's progress bar on stderr (tqdm): episodes, frames/s, ETA."""

  def __init__(self, total: int, stream=sys.stderr):
    from tqdm import tqdm  # pylint: disable=g-import-not-at-top
    self.frames, self.t0 = 0, time.perf_counter()
    self.bar = tqdm(total=total, file=stream, unit="episode", dynamic_ncols=True)

  def update(self, episodes: int, frames: int):
    self.frames += frames
    self.bar.set_postfix(frames_per_s=f"{self.frames / max(time.perf_counter() - self.t0, 1e-9):.0f}", refresh=False)
    self.bar.update(episodes)

  def close(self):
    self.bar.close()


def generate(config: GenerateConfig, out, progress: bool = True, timings: dict | None = None) -> dict:
  """Generates (or finishes) the dataset ``config`` describes into ``out``.

  Args:
    config: what to generate.
    out: the dataset folder (a partial one is resumed).
    progress: a progress bar on stderr.
    timings: if given, filled with wall seconds: ``rollout_s`` (dispatching the
      device rollouts, the first one's compile included, and waiting for each
      and its copy to the host: the device time the storing of the batch
      before it did not hide), ``store_s`` (the host: checking, queueing, and
      the shard writes the rollouts did not hide) and ``total_s``.

  Returns:
    The dataset's summary statistics.

  Raises:
    ValueError / store.DatasetError: bad config or an out dir holding another dataset.
  """
  if config.dataset not in DATASETS:
    raise ValueError(f"unknown dataset {config.dataset!r}; choose one of {', '.join(DATASETS)}")
  n = PAPER_INSTANCES[config.dataset] if config.instances is None else config.instances
  instances = AP.plan_instances(config.dataset, n, config.seed, config.unseen, config.yaws,
                               fixed_yaw=config.fixed_yaw)
  name = config.dataset + ("-unseen" if config.unseen else "")
  # Shards are compressed on a thread pool while the next batch rolls out (if any;
  # one thread's deflate was half of the full gm dataset's time).
  writer = store.DatasetWriter(out, name, config.image_size, shard_size=config.shard_size,
                               workers=min(16, os.cpu_count() or 1))
  todo = [i for i in instances if (i.sequence_type, i.instance) not in writer.done_keys()]
  world = _world(AP.SCENE_OF[config.dataset], config.backend)
  cam = K.CameraConfig(height=config.image_size, width=config.image_size)
  bar = Progress(len(todo)) if progress else None
  clock = {"rollout_s": 0.0, "store_s": 0.0}
  t_start = time.perf_counter()

  def timed(key, fn, *args):
    t0 = time.perf_counter()
    result = fn(*args)
    clock[key] += time.perf_counter() - t0
    return result

  def store_batch(batch, outputs):   # waits for a dispatched batch, then queues its episodes
    episodes = timed("rollout_s", AP.collect_batch, batch, outputs)
    for inst, ep in zip(batch, episodes):
      timed("store_s", writer.add, ep, inst.meta())
    if bar:
      bar.update(len(batch), sum(len(e["rgb"]) for e in episodes))

  with writer:
    if config.backend == "mjx":
      length = max(len(i.actions) for i in instances)   # one padded length: one compile
      # Balanced calls of at most batch_size (2,200 in calls of 1024: three of 734, not 1024 + 1024 + 152
      # padded to 1024).
      calls = -(-len(todo) // config.batch_size) if todo else 1
      size = max(1, -(-len(todo) // calls))
      previous = None
      for s in range(0, len(todo), size):   # batch k + 1 rolls out on the device while batch k is stored
        batch = todo[s:s + size]
        batch_padded = batch + [batch[-1]] * (size - len(batch))   # same shapes: no recompile
        outputs = timed("rollout_s", AP.dispatch_batch, world, cam, batch_padded, length)
        if previous is not None:
          store_batch(*previous)
        previous = (batch, outputs)   # collect_batch keeps the first len(batch) episodes of the padded ones
      if previous is not None:
        store_batch(*previous)
    else:
      for inst in todo:
        ep = timed("rollout_s", AP.rollout_cpu, world, cam, inst)
        timed("store_s", writer.add, ep, inst.meta())
        if bar:
          bar.update(1, len(ep["rgb"]))
    t_close = time.perf_counter()
  clock["store_s"] += time.perf_counter() - t_close   # the last shards, written as the writer closes
  if bar:
    bar.close()
  if timings is not None:
    timings.update(clock, total_s=time.perf_counter() - t_start)
  return store.load_dataset(out, verify=False).stats()


@functools.lru_cache(maxsize=None)
def _world(scene: str, backend: str):
  """One world per (scene, backend) per process, so the jitted rollout compiles once."""
  return make_world(scene, backend)
