"""Training N: the train state, the one jitted data-parallel step, and ``train_and_evaluate``.

The step.  ``train_step(state, batch, key) -> (state, metrics)`` is one
``jax.jit`` with the state donated: forward (``jax.vmap`` of the one-example
network over the batch), the loss of ``losses``, Adam (optax), and the metrics.
The Python loop only feeds, logs, evaluates and checkpoints.

Data parallel.  ``make_mesh`` puts every device (of every host) on one ``data``
axis; params and Adam state are replicated, the batch is sharded on its leading
axis; XLA inserts the gradient all-reduce.  The same code runs on 1, 2 or 8
devices and across hosts (``jax.distributed.initialize`` only when asked); the
global batch size must be a multiple of the device count.  The loss is a mean
over the global batch, so a step on n devices equals the step on one (up to
float summation order).

Data order.  The batch of step s is a pure function of (seed, s): the windows
of epoch e are ``permutation(fold_in(data_key, e), N)`` and step s takes
positions ``s*B .. s*B + B - 1`` of their concatenation.  Batches are gathered
on device from the replicated source arrays (one jit, its output sharded like
the step's input).  So a run restarted from its checkpoint at step s sees the
same batches as one that never stopped, and ends with the same parameters.

The held-out split does not depend on ``seed`` (it is the data's 80/20 split
with seed 0), so runs of different seeds are evaluated on the same windows.

Fine-tuning.  ``init`` (``sats train --init``) starts a fresh workdir from the
params of a model bundle or an earlier run instead of random ones (Adam starts
afresh); its architecture must be the run's (image size, context, widths), or
the run is refused before anything is written.  Several ``data`` folders are
mixed with ``data_weights`` (``input_pipeline.mixture_sources``): a shipped
model fine-tuned on the user's recordings plus some of its synthetic data.

Multi-host: every process loads the whole dataset (the source arrays are
replicated), computes the same batch ids and runs the same jitted functions;
only process 0 writes ``metrics.jsonl``, the curve and ``config.json``; orbax
saves from all.  This path has not been run on more than one host yet.

Numerics.  Params and Adam are float32; ``ModelConfig.dtype = "bfloat16"``
runs the convs, dense layers and LSTM gates in bfloat16 (the loss's softmax in
float32).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import json
import math
import time
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from sats_jax import fileio
from sats_jax.model import checkpoints as ckpt
from sats_jax.model import evaluate as E
from sats_jax.model import input_pipeline as I
from sats_jax.model import losses
from sats_jax.model import report
from sats_jax.model.configs import Config, ModelConfig, TrainConfig, get_config, incompatible_fields
from sats_jax.model.network import SatsNetwork, init_params

DATA_AXIS = "data"
# Traces of the step functions (a Python side effect that runs once per trace, not per call):
# the retrace detector of the tests.
TRACE_COUNTS: collections.Counter = collections.Counter()


class TrainingError(RuntimeError):
  """Training cannot go on (a non-finite loss); names the step.  Nothing bad is saved."""


@flax.struct.dataclass
class TrainState:
  """Everything a step changes (a pytree of arrays)."""
  step: jax.Array   # [] int32 steps taken
  params: Any       # float32 pytree of SatsNetwork params
  opt_state: Any    # optax Adam state (float32 mu, nu; int32 count)


def make_optimizer(config: TrainConfig) -> optax.GradientTransformation:
  """Adam of the paper (b1 0.9, b2 0.999, lr 1e-4 by default)."""
  return optax.adam(config.learning_rate, b1=config.b1, b2=config.b2)


def create_train_state(config: Config, key) -> TrainState:
  """A fresh state: params from ``key``, Adam's zero moments, step 0 (traceable: jit or eval_shape it)."""
  params = init_params(config.model, key)
  return TrainState(step=jnp.zeros((), jnp.int32), params=params,
                    opt_state=make_optimizer(config.train).init(params))


def train_step_fn(config: Config) -> Callable:
  """The pure ``train_step(state, batch, key) -> (state, metrics)`` (jit it with ``jit_train_step``).

  ``key`` is the run's step key; the step folds in ``state.step``.  N has no
  stochastic layer, so the key is unused today (it is the slot for one).
  ``metrics`` are float32 scalars: the loss terms and accuracies of
  ``losses.loss_and_metrics`` and ``grad_norm``.
  """
  model = SatsNetwork(config.model)
  tx = make_optimizer(config.train)
  action_weight, fg_weight = config.train.action_weight, config.train.fg_weight

  def train_step(state: TrainState, batch: dict, key):
    TRACE_COUNTS["train_step"] += 1
    del key  # jax.random.fold_in(key, state.step) here once a layer needs randomness

    def loss_fn(params):
      action_logits, transition_logits = jax.vmap(model.apply, in_axes=(None, 0, 0))(
          {"params": params}, batch["obs_frames"], batch["obs_actions"])
      return losses.loss_and_metrics(action_logits, transition_logits, batch, action_weight, fg_weight)

    (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    grad_norm = jnp.sqrt(sum(jnp.sum(jnp.square(g)) for g in jax.tree.leaves(grads)))
    metrics = {**metrics, "grad_norm": grad_norm}
    return state.replace(step=state.step + 1, params=params, opt_state=opt_state), metrics

  return train_step


# --- devices --------------------------------------------------------------------------------

class Shardings(NamedTuple):
  mesh: Mesh
  replicated: NamedSharding  # params, optimizer state, keys, metrics
  batch: NamedSharding       # leading axis split over 'data'


def make_mesh(devices=None) -> Shardings:
  """All devices (of all processes) on one ``data`` axis."""
  devices = np.asarray(jax.devices() if devices is None else devices)
  mesh = Mesh(devices.reshape(-1), (DATA_AXIS,))
  return Shardings(mesh, NamedSharding(mesh, P()), NamedSharding(mesh, P(DATA_AXIS)))


def jit_train_step(step_fn: Callable, shardings: Shardings) -> Callable:
  """``step_fn`` jitted: state replicated and donated, batch sharded on ``data``."""
  rep = shardings.replicated
  return jax.jit(step_fn, in_shardings=(rep, shardings.batch, rep), out_shardings=(rep, rep),
                 donate_argnums=(0,))


class Steps(NamedTuple):
  init: Callable        # (key) -> TrainState, replicated
  train_step: Callable  # (state, batch, key) -> (state, metrics), state donated
  eval_step: Callable   # (params, batch) -> sums (evaluate.eval_step_fn)


@functools.lru_cache(maxsize=8)
def _jitted_init(model_config: ModelConfig, shardings: Shardings) -> Callable:
  # Adam's initial state (zero moments, count 0) does not depend on its hyperparameters.
  config = Config("", model_config, TrainConfig())
  rep = shardings.replicated
  return jax.jit(functools.partial(create_train_state, config), in_shardings=rep, out_shardings=rep)


@functools.lru_cache(maxsize=8)
def _jitted_steps(step_config: Config, shardings: Shardings) -> Steps:
  rep = shardings.replicated
  return Steps(
      init=_jitted_init(step_config.model, shardings),
      train_step=jit_train_step(train_step_fn(step_config), shardings),
      eval_step=jax.jit(E.eval_step_fn(step_config.model, step_config.train.action_weight,
                                       step_config.train.fg_weight),
                        in_shardings=(rep, shardings.batch), out_shardings=rep))


def jitted_steps(config: Config, shardings: Shardings) -> Steps:
  """The jitted init, train and eval steps for ``shardings``; one set per architecture and optimiser.

  Cached, so calling ``train_and_evaluate`` again in one process (a resumed run,
  a test, a notebook) reuses the compiled steps: the key holds only the fields
  they depend on.
  """
  tc = config.train
  key = Config("", config.model, TrainConfig(learning_rate=tc.learning_rate, b1=tc.b1, b2=tc.b2,
                                              action_weight=tc.action_weight, fg_weight=tc.fg_weight))
  return _jitted_steps(key, shardings)


def replicate(tree, shardings: Shardings):
  """Host arrays -> the same values on every device (works across processes)."""
  def put(x):
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, shardings.replicated, lambda index: x[index])
  return jax.tree.map(put, tree)


def replicate_key(key, shardings: Shardings):
  """A PRNG key on every device, built from its raw data (so it also works across processes)."""
  return jax.random.wrap_key_data(replicate(np.asarray(jax.random.key_data(key)), shardings),
                                  impl=jax.random.key_impl(key))


def abstract_state(config: Config, shardings: Shardings):
  """ShapeDtypeStructs of the train state, carrying the replicated sharding (restore target)."""
  shapes = jax.eval_shape(functools.partial(create_train_state, config), jax.random.key(0))
  return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=shardings.replicated), shapes)


def init_state(config: Config, key, shardings: Shardings) -> TrainState:
  """A fresh train state, replicated over the mesh (the key is replicated first: one compile for all callers)."""
  return jitted_steps(config, shardings).init(replicate_key(key, shardings))


# --- the data order --------------------------------------------------------------------------

def batch_ids(data_key, epoch0, offset0, *, batch_size: int, size: int):
  """Window ids of one batch: positions offset0 .. offset0 + B - 1 of epochs epoch0, epoch0 + 1, ...

  Args:
    data_key: the run's data key.
    epoch0, offset0: [] int32, ``divmod(step * batch_size, size)``.
    batch_size, size: static.

  Returns:
    [batch_size] int32 ids in [0, size).
  """
  spans = batch_size // size + 2  # epochs one batch can touch
  keys = jax.vmap(lambda e: jax.random.fold_in(data_key, e))(epoch0 + jnp.arange(spans, dtype=jnp.int32))
  perms = jax.vmap(lambda k: jax.random.permutation(k, size))(keys)        # [spans, size]
  position = offset0 + jnp.arange(batch_size, dtype=jnp.int32)
  return perms[position // size, position % size].astype(jnp.int32)


def epoch_offset(step: int, batch_size: int, size: int) -> tuple[np.int32, np.int32]:
  """Host-side ``divmod(step * batch_size, size)`` in Python ints (no int32 overflow)."""
  epoch, offset = divmod(int(step) * batch_size, size)
  return np.int32(epoch), np.int32(offset)


def make_fetchers(source: I.Source, batch_size: int, shardings: Shardings):
  """(fetch_train(arrays, data_key, epoch0, offset0), fetch_ids(arrays, ids, weight)), both jitted.

  Their outputs are sharded like the train step's batch input.  Cached by
  (gather function, size, batch size, shardings).
  """
  return _fetchers(source.gather, source.size, batch_size, shardings)


@functools.lru_cache(maxsize=16)
def _fetchers(gather: Callable, size: int, batch_size: int, shardings: Shardings):
  def fetch_train(arrays, data_key, epoch0, offset0):
    return gather(arrays, batch_ids(data_key, epoch0, offset0, batch_size=batch_size, size=size))

  def fetch_ids(arrays, ids, weight):
    return {**gather(arrays, ids), "weight": weight}

  return (jax.jit(fetch_train, out_shardings=shardings.batch),
          jax.jit(fetch_ids, out_shardings=shardings.batch))


def _stream_split(stream, batch_size: int, n_dev: int) -> tuple[int, int]:
  """``(stream windows, data windows)`` of each batch for ``stream.share``; a ValueError if either is not a
  positive multiple of the devices (checked before a run writes anything)."""
  n_stream = batch_size if stream.share == 1 else int(round(batch_size * stream.share / n_dev)) * n_dev
  n_data = batch_size - n_stream
  if n_stream < n_dev or (n_data and n_data < n_dev):
    raise ValueError(f"a stream share of {stream.share} splits the batch of {batch_size} into {n_stream} stream "
                     f"and {n_data} data windows: each must be a multiple of the {n_dev} devices (at least one "
                     "each); use another share or batch size")
  return n_stream, n_data


_STREAM_FIXED = ("dataset", "instances", "refresh_steps", "yaws", "pools")   # what a resumed run must keep


def _previous_stream(stream, workdir: Path) -> dict | None:
  """The ``stream.json`` of the run ``workdir`` holds, or None; a ValueError if it streamed other pools."""
  from sats_jax.data import stream as S  # pylint: disable=g-import-not-at-top
  path = workdir / S.STREAM_FILE
  if not path.is_file():
    return None
  previous = json.loads(path.read_text())
  now = stream.to_dict()
  changed = [k for k in _STREAM_FIXED if previous["stream"].get(k) != now[k]]
  if changed:
    before = ", ".join(f"{k}={previous['stream'].get(k)!r}" for k in changed)
    raise ValueError(f"{workdir} was trained on a stream with other {', '.join(changed)} ({before}): resuming "
                     "would mix its pools up; give those settings again or start another --workdir")
  return previous


class _StreamFeed:
  """The train batches of a run on a stream (``sats_jax.data.stream``): pool ``k`` feeds steps
  ``k R .. (k + 1) R - 1`` (R = ``refresh_steps``) while pool ``k + 1`` is dispatched behind them; with a
  ``share`` below 1 each batch also takes ``B - round(B share)`` windows of the data's training split.

  The first two pools are generated before the first step and timed apart (the first with its compile):
  ``generate_s_per_pool``.  The loop's wall time between pool switches (``refresh_period_s``, the median
  over the run) holds R steps and one pool's generation on the same device, so
  ``generate_share_of_step_time`` = ``generate_s_per_pool / refresh_period_s`` is the share of the run's
  device time the stream costs.  On several devices each rolls out its share of every pool
  (``EpisodeStream.pool``'s sharding), as each computes its share of every batch, and then holds the
  whole pool, so that a step's windows are read without crossing devices.
  """

  def __init__(self, stream, config: Config, shardings: Shardings, data_src, data_key, start: int, workdir: Path):
    from sats_jax.data import stream as S  # pylint: disable=g-import-not-at-top
    self.S, self.config = S, stream.validate()
    tc = config.train
    self.n_stream, self.n_data = _stream_split(stream, tc.batch_size, shardings.mesh.size)
    previous = _previous_stream(stream, workdir)   # a resumed run: its pools began earlier
    self.data_src, self.data_key, self.refresh = data_src, data_key, stream.refresh_steps
    self.stream = S.EpisodeStream(stream, config.model.image_size, config.model.c, tc.min_context)
    sample = functools.partial(S.batch, batch_size=self.n_stream, context=config.model.c, future=config.model.L)
    self._sample = jax.jit(lambda arrays, key, step: sample(arrays, jax.random.fold_in(key, step)),
                           out_shardings=shardings.batch)
    if self.n_data:
      self._data_arrays = replicate(data_src.arrays, shardings)
      self._fetch_data, _ = make_fetchers(data_src, self.n_data, shardings)
      self._join = jax.jit(lambda a, b: {k: jnp.concatenate([a[k], b[k]]) for k in a},
                           out_shardings=shardings.batch)
    k = start // self.refresh
    self.pool_sharding = shardings.batch     # each device rolls out its share of a pool's episodes
    self.started = t0 = time.perf_counter()   # the run's clock starts here: the pools' generation counts
    self.current = jax.block_until_ready(self.stream.pool(k, self.pool_sharding))
    self.first_pool_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    self.next = jax.block_until_ready(self.stream.pool(k + 1, self.pool_sharding))
    self.pool_s = time.perf_counter() - t0
    self.first_index = k if previous is None else min(k, previous["pools"][0])
    self.stream_key = jax.random.fold_in(data_key, 0x5EED)
    self._switched, self.periods = None, []

  def description(self) -> str:
    c = self.config
    return (f"stream {c.dataset} ({c.backend}): {self.current.episodes} fresh episodes, {self.current.windows} "
            f"windows a pool, a new pool every {self.refresh} steps ({self.pool_s:.2f} s to generate one; the "
            f"first {self.first_pool_s:.1f} s with its compile), {self.n_stream} of each batch"
            + (f"; {self.n_data} from {self.data_src.description}" if self.n_data else ""))

  def batch(self, step: int):
    k = step // self.refresh
    if self._switched is None:                # the first period starts at the first step
      self._switched = time.perf_counter()
    if k != self.current.index:
      now = time.perf_counter()
      self.periods.append(now - self._switched)
      self._switched = now
      if k == self.next.index:                # the next pool, and the one after it dispatched
        self.current, self.next = self.next, self.stream.pool(k + 1, self.pool_sharding)
      else:                                   # not the step after the last one: that step's pools
        self.current, self.next = self.stream.pool(k, self.pool_sharding), self.stream.pool(k + 1, self.pool_sharding)
    out = self._sample(self.current.arrays, self.stream_key, jnp.int32(step))
    if not self.n_data:
      return out
    data = self._fetch_data(self._data_arrays, self.data_key, *epoch_offset(step, self.n_data, self.data_src.size))
    return self._join(out, data)

  def record(self, step_s: float | None) -> dict:
    """What ``stream.json`` holds: the config, the pools (and their plan seeds) used so far, the timings."""
    last = self.current.index
    cycled = self.config.pools is not None      # pools k mod P: the seeds of pools 0 .. P - 1
    lo, hi = (0, min(self.config.pools, last + 1) - 1) if cycled else (self.first_index, last)
    period = float(np.median(self.periods)) if self.periods else None
    return {"stream": self.config.to_dict(), "pools": [self.first_index, last],
            "plan_seeds": [self.S.pool_seed(lo), self.S.pool_seed(hi)],   # the range of every pool's plan seed
            "episodes_per_pool": self.current.episodes, "devices": self.pool_sharding.mesh.size,
            "generate_s_first_pool": self.first_pool_s, "generate_s_per_pool": self.pool_s, "step_s": step_s,
            "refresh_period_s": period, "refresh_periods_timed": len(self.periods),
            "generate_share_of_step_time": None if period is None else min(1.0, self.pool_s / period)}


# --- the loop -----------------------------------------------------------------------------------

class TrainResult(NamedTuple):
  state: TrainState        # the final state (on the devices)
  config: Config
  start_step: int          # where this call began (0, or the restored checkpoint's step)
  train_metrics: dict      # the last logged train record ({} if no step ran)
  eval_metrics: dict       # the last evaluation ({} if none ran or nothing is held out)


def _resolve_config(config, steps, batch_size, overrides) -> Config:
  if isinstance(config, str):
    config = get_config(config)
  if not isinstance(config, Config):
    raise ValueError(f"config must be a Config or one of 'paper', 'small'; got {type(config).__name__}")
  train_over = {k: v for k, v in dict(steps=steps, batch_size=batch_size, **overrides).items() if v is not None}
  return dataclasses.replace(config, train=dataclasses.replace(config.train, **train_over)).validate()


def load_init(init, config: Config, shardings: Shardings):
  """The params a fine-tuning run starts from (host arrays), checked against the run's architecture.

  Raises:
    ValueError: the bundle or run has another architecture (image size, context, widths) than ``config``.
    FileNotFoundError: ``init`` is neither a bundle nor a workdir with a checkpoint.
  """
  init_config, params, _ = ckpt.load_params(init, lambda c: abstract_state(c, shardings))
  diff = incompatible_fields(init_config.model, config.model)
  if diff:
    raise ValueError(f"--init {init} holds a model of another architecture than this run's config "
                     f"{config.name!r}: {'; '.join(diff)} (--init vs the config); fine-tune with the same "
                     "image size and context (leave --config out to take the --init model's own)")
  return jax.device_get(params)


def _finite_or_raise(metrics: dict, step: int) -> None:
  loss = float(metrics["loss"])
  if not math.isfinite(loss):
    raise TrainingError(f"the loss is {loss} at step {step} (diverged: lower the learning rate, or check the "
                        "data); no checkpoint was written for it, the last good one is kept")


def train_and_evaluate(config: Config | str, data, workdir: str, steps: int | None = None,
                       batch_size: int | None = None, seed: int = 0, *, eval_data: Mapping | None = None,
                       distributed: bool = False, progress: bool = True, time_limit_s: float | None = None,
                       init=None, data_weights=None, stream=None, **train_overrides) -> TrainResult:
  """Trains N, evaluating and checkpointing on the way; resumes from ``workdir`` by itself.

  Args:
    config: a ``Config``, or ``"paper"`` / ``"small"``.
    data: a dataset folder (``sats_jax.data.store``), a list of them (mixed
      by ``data_weights``) or a dict of stacked examples
      (``input_pipeline.BATCH_FIELDS`` with a leading [N]).
    workdir: where checkpoints, ``config.json``, ``metrics.jsonl`` and
      ``training_curve.png`` go; a run found there is resumed.
    steps, batch_size: override the config's (None keeps them).
    seed: the run's seed: params, data order.
    eval_data: held-out examples for in-memory ``data`` (default: split off).
    distributed: call ``jax.distributed.initialize()`` first (multi-host).
    progress: draw the progress bar on stderr.
    time_limit_s: stop early, once this many seconds of this process's loop
      (compile included) have passed: the step reached is evaluated and
      checkpointed as a last step is, and a rerun resumes from it.  Every
      record in ``metrics.jsonl`` carries ``elapsed_s`` on the same clock.
    init: a model bundle or a workdir whose params a fresh run starts from
      (fine-tuning); ignored when ``workdir`` already holds a checkpoint (it resumes).
    data_weights: one weight per folder of ``data`` (default all 1).
    stream: a ``sats_jax.data.stream.StreamConfig``: train on fresh episodes generated as the run goes
      (``_StreamFeed``), ``data``'s held-out split still the evaluation; its ``share`` of each batch,
      the rest from ``data``'s training split.  The pools used go to ``<workdir>/stream.json``.
    **train_overrides: other ``TrainConfig`` fields (``eval_every=10``, ...).

  Returns:
    ``TrainResult``.

  Raises:
    ValueError: bad config, data (missing, corrupt, wrong image size),
      workdir (a run of another architecture) or ``init`` (another
      architecture); raised before anything is written.
    FileNotFoundError: ``init`` is neither a bundle nor a workdir with a checkpoint.
    TrainingError: the loss became NaN or infinite.
  """
  if distributed:
    jax.distributed.initialize()
  config = _resolve_config(config, steps, batch_size, train_overrides)
  tc = config.train
  workdir = Path(workdir)
  if workdir.exists() and not workdir.is_dir():
    raise ckpt.CheckpointError(f"--workdir {workdir} exists and is not a folder")
  shardings = make_mesh()
  n_dev = shardings.mesh.size
  if tc.batch_size % n_dev:
    raise ValueError(f"batch size {tc.batch_size} is not a multiple of the {n_dev} devices")
  ckpt.check_workdir(workdir, config)  # before any write: refuse another architecture's run
  init_params = None if init is None else load_init(init, config, shardings)
  train_src, test_src = I.load_sources(data, config.model, eval_data, tc.test_fraction, seed=0,
                                       min_context=tc.min_context, weights=data_weights)

  is_main = jax.process_index() == 0
  mngr = ckpt.manager(workdir, tc.max_checkpoints)
  params_key, data_key, step_key = (replicate_key(k, shardings) for k in jax.random.split(jax.random.key(seed), 3))
  start = ckpt.latest_step(mngr)
  if start is None:
    start = 0
    state = init_state(config, params_key, shardings)
    if init_params is not None:
      state = state.replace(params=replicate(init_params, shardings))
  else:
    state = ckpt.restore(mngr, start, abstract_state(config, shardings))
  feed = None
  if stream is not None and start < tc.steps:   # a bad share or stream is refused before anything is written
    try:
      feed = _StreamFeed(stream, config, shardings, train_src, data_key, start, workdir)
    except BaseException:
      mngr.close()
      raise
  if is_main:
    ckpt.write_config(workdir, config)
    report.truncate_metrics(workdir, start)
  bar = report.Progress(tc.steps, enabled=progress and is_main)
  bar.message(f"sats train: config {config.name}, {n_dev} {jax.devices()[0].platform} device(s), batch "
              f"{tc.batch_size}; {train_src.description if feed is None else feed.description()}; "
              f"{test_src.description if test_src else 'nothing held out'}; "
              + (f"resuming at step {start}" if start else
                 f"starting at step 0 from {init}" if init_params is not None else "starting at step 0"))
  if stream is not None:
    next_batch = None if feed is None else feed.batch
  else:
    train_arrays = replicate(train_src.arrays, shardings)
    fetch_train, _ = make_fetchers(train_src, tc.batch_size, shardings)
    next_batch = lambda step: fetch_train(train_arrays, data_key, *epoch_offset(step, tc.batch_size,  # noqa: E731
                                                                                   train_src.size))
  compiled = jitted_steps(config, shardings)
  step_fn, eval_step = compiled.train_step, compiled.eval_step
  evaluator = None
  if test_src is not None:
    _, fetch_eval = make_fetchers(test_src, tc.batch_size, shardings)
    test_arrays = replicate(test_src.arrays, shardings)
    evaluator = lambda params: E.evaluate(eval_step, fetch_eval, params, test_arrays, test_src.size,
                                          tc.batch_size, tc.eval_examples, tc.action_weight)

  train_record, eval_record = {}, {}
  # samples/s counts step time only: evaluations and checkpoints in a window are subtracted.
  pending, window_start, window_steps, paused = [], time.perf_counter(), 0, 0.0
  run_start = window_start if feed is None else feed.started
  last_metrics = None
  try:
    for step in range(start, tc.steps):
      batch = next_batch(step)
      state, last_metrics = step_fn(state, batch, step_key)
      pending.append(last_metrics)
      window_steps += 1
      done = step + 1
      if step == start:  # the first step includes the compile: time it apart
        jax.block_until_ready(last_metrics)
        bar.message(f"first step (compile + run) took {time.perf_counter() - window_start:.1f} s")
        window_start, window_steps = time.perf_counter(), 0
        pending = [last_metrics]
      last = done == tc.steps
      if time_limit_s is not None and not last and time.perf_counter() - run_start >= time_limit_s:
        last = True
        jax.block_until_ready(last_metrics)
        bar.message(f"time limit of {time_limit_s:.0f} s reached at step {done}: evaluating and checkpointing")
      if done % tc.log_every == 0 or last:
        host = jax.device_get(pending)
        elapsed = time.perf_counter() - window_start - paused
        rate = window_steps * tc.batch_size / elapsed if window_steps and elapsed > 0 else None
        train_record = {"split": "train", "step": done,
                        **{k: float(np.mean([m[k] for m in host])) for k in host[-1]},
                        "samples_per_s": rate, "elapsed_s": time.perf_counter() - run_start}
        if is_main:
          report.append_metrics(workdir, train_record)
        bar.update(done, train_record, rate)
        _finite_or_raise(host[-1], done)
        pending, window_start, window_steps, paused = [], time.perf_counter(), 0, 0.0
      if evaluator is not None and (done % tc.eval_every == 0 or last):
        t0 = time.perf_counter()
        eval_record = {"split": "eval", "step": done, **evaluator(state.params)}
        eval_record["elapsed_s"] = time.perf_counter() - run_start
        if is_main:
          report.append_metrics(workdir, eval_record)
          report.plot_curves(report.read_metrics(workdir), workdir / report.CURVE_FILE)
        bar.message(f"eval at step {done}: action acc {eval_record['action_accuracy']:.3f}, ACSS pixel acc "
                    f"{eval_record['acss_pixel_accuracy']:.3f}, FG dice {eval_record['fg_dice']:.3f}")
        paused += time.perf_counter() - t0
      if done % tc.checkpoint_every == 0 or last:
        t0 = time.perf_counter()
        _finite_or_raise(jax.device_get(last_metrics), done)
        ckpt.save(mngr, done, state, config)
        if feed is not None and is_main:
          rate = train_record.get("samples_per_s")
          fileio.write_json(workdir / feed.S.STREAM_FILE, feed.record(tc.batch_size / rate if rate else None))
        paused += time.perf_counter() - t0
      if last:
        break
  finally:
    bar.close()
    mngr.close()
  if is_main and start >= tc.steps:
    bar.message(f"nothing to do: the checkpoint in {workdir} is at step {start} >= --steps {tc.steps}")
  if is_main and last_metrics is not None and evaluator is None:
    report.plot_curves(report.read_metrics(workdir), workdir / report.CURVE_FILE)
  return TrainResult(state, config, start, train_record, eval_record)
