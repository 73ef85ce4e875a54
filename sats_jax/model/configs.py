"""Configs of the network N and its training: ``paper`` and ``small``, frozen dataclasses.

``paper`` is section III-C of the paper: 3 conv layers of 128 5x5 filters, each
followed by 2x2/2 max-pooling, an MLP of 2048 then 96 units, a 4-layer LSTM of
512 units over c = 10 observed steps, L = 20 future rows, each decoded by an MLP
of 2048 then 96 units and 3 transposed convolutions of 128 5x5 filters; Adam
(b1 0.9, b2 0.999, lr 1e-4), lambda = 1, 64x64 frames::

  sats train --data data/gm --config paper --workdir runs/gm_paper      # GPU
  # The paper trains 30-35 h on a GTX 1080 Ti; our time and accuracy: see
  # benchmarks/results/train_throughput_<device>.json (not yet measured here).

``small`` keeps the structure (3 conv + pool, 2-layer MLPs, a 4-layer LSTM, 3
transposed convs, c = 10, L = 20) with fewer filters and units, 3x3 kernels
(the 5x5 transposed convs cost 4.5x as much on a CPU) and 32x32 frames, and
Adam at lr 1e-3, so it trains on a CPU in minutes: about 0.9 s per step of
batch 8 on 2 busy cores, so its 600 steps take 9-15 minutes.  Measured so far:
on the toy world (``model.toy``) the 4-layer LSTM leaves its initial plateau
(future-action accuracy ~0.4) after 200-300 steps; 30 steps on a 32x32 gm
dataset of 88 episodes gave held-out action accuracy 0.52 (a smoke run, not a
result)::

  sats train --data data/gm32 --config small --workdir runs/gm_small

``operator`` is the shipped models' network: ``small``'s 16 3x3 filters at
64x64 (they set a prediction's CPU cost) and a wider LSTM (4 x 256) and MLPs
(512, 64), which cost little and hold the task's structure.

``get_config(name, **overrides)`` returns a ``Config`` (``model`` and ``train``);
overrides name fields of either (``image_size=(64, 64)``, ``batch_size=8``).
``Config.to_dict`` / ``config_from_dict`` are the JSON saved beside checkpoints;
``incompatible_fields`` says which architecture fields two model configs differ in
(the compute options ``dtype`` and ``vector_matmul_rows`` are not: params are float32 either way).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from sats_jax import platform
from sats_jax.actions import NUM_ACSS, NUM_ACTIONS

DTYPES = ("float32", "bfloat16")
COMPUTE_OPTIONS = ("dtype", "vector_matmul_rows", "impl")   # ModelConfig fields that change how, not what, it computes
POOLINGS = 3  # conv + 2x2/2 max-pool layers: H and W must be multiples of 2**3


@dataclasses.dataclass(frozen=True)
class ModelConfig:
  """The network's sizes (static; closed over by the jitted functions).

  Attributes:
    image_size: (H, W) of the frames; both multiples of 8 (three 2x2 poolings).
    c: observed steps fed to the LSTM.
    L: future steps (rows) predicted.
    conv_features: filters of each of the 3 conv layers and of the first two
      transposed convs (the last one has S * S = 100 outputs).
    kernel_size: conv and transposed-conv kernels are kernel_size x kernel_size.
    mlp_features: hidden units of the encoder's and the decoder's 2-layer MLPs.
    visual_features: the MLPs' second layer (the paper's 96 units).
    lstm_layers: stacked LSTM cells.
    lstm_features: units of each cell.
    dtype: compute dtype, ``float32`` or ``bfloat16``; params are float32.
    vector_matmul_rows: how an LSTM cell multiplies a single vector by its
      kernel (``network.vector_matmul``): None, 2 rows in a 16-bit dtype and
      the vector alone otherwise; n >= 1, as n equal rows.  Like ``dtype``, a
      compute option, not part of the architecture.
    impl: which formulation the network compiles (``sats_jax.platform``):
      ``"cpu"``, ``"gpu"``, or None, the default backend's, resolved when it
      is traced.  A compute option too: the same numbers up to float rounding.
  """
  image_size: tuple[int, int] = (64, 64)
  c: int = 10
  L: int = 20
  conv_features: int = 128
  kernel_size: int = 5
  mlp_features: int = 2048
  visual_features: int = 96
  lstm_layers: int = 4
  lstm_features: int = 512
  dtype: str = "float32"
  vector_matmul_rows: int | None = None
  impl: str | None = None

  @property
  def num_actions(self) -> int:
    return NUM_ACTIONS

  @property
  def num_states(self) -> int:
    return NUM_ACSS

  def validate(self) -> "ModelConfig":
    """Returns self, or raises ValueError naming the bad field."""
    h, w = self.image_size
    step = 2 ** POOLINGS
    if h < step or w < step or h % step or w % step:
      raise ValueError(f"image_size must be positive multiples of {step} (three 2x2 poolings), got {h}x{w}")
    for name in ("c", "L", "conv_features", "kernel_size", "mlp_features", "visual_features",
                 "lstm_layers", "lstm_features"):
      value = getattr(self, name)
      if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"model config {name} must be a positive int, got {value!r}")
    if self.dtype not in DTYPES:
      raise ValueError(f"model config dtype must be one of {', '.join(DTYPES)}, got {self.dtype!r}")
    rows = self.vector_matmul_rows
    if rows is not None and (not isinstance(rows, int) or isinstance(rows, bool) or rows < 1):
      raise ValueError(f"model config vector_matmul_rows must be None or a positive int, got {rows!r}")
    platform.check_impl(self.impl, "model config impl")
    return self


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """Optimisation and loop settings.

  Attributes:
    learning_rate, b1, b2: Adam's (paper: 1e-4, 0.9, 0.999).
    action_weight: lambda of eq. 4, the weight of the action loss.
    fg_weight: weight of a pixel whose GT previous state is FG (it trains an
      FG row) in the transition loss's pixel mean (``sats_jax.model.losses``);
      1 is the paper's eq. 3.  Default 20: with 1 the FG rows learn "stay"
      and the decoder forks a step late at every junction and drop.
      A config saved before this field existed reads as 1.
    batch_size: global batch (split over all devices; a multiple of their count).
    steps: optimisation steps in all (a resumed run counts from its checkpoint).
    log_every: steps between progress lines and ``metrics.jsonl`` train records.
    eval_every: steps between evaluations on the held-out split (and at the end).
    checkpoint_every: steps between checkpoints (and at the end).
    eval_examples: held-out windows evaluated (evenly spaced; all if fewer).
    max_checkpoints: step folders kept.
    test_fraction: held-out share of the sequence instances (paper: 20%; 0: none, e.g. to
      fine-tune on every recorded task).
    min_context: training windows start at ``t >= min_context`` (0 <= m <= c):
      the ones with ``t < c`` are warm-start windows, padded before the
      episode's start (``sats_jax.data.windows``), so the trained model can
      suggest after the first command of a task rather than after c of them;
      with m = 0 (the default) also before it, from the task's first frame
      (a cold-start window: the grip is suggested too).
      m = c trains on full windows only (the paper's).  The held-out
      evaluation always uses full windows (t >= c), the paper's metric.
      A config saved before this field existed reads as m = c.
  """
  learning_rate: float = 1e-4
  b1: float = 0.9
  b2: float = 0.999
  action_weight: float = 1.0
  fg_weight: float = 20.0
  batch_size: int = 32
  steps: int = 100_000
  log_every: int = 50
  eval_every: int = 2000
  checkpoint_every: int = 2000
  eval_examples: int = 1024
  max_checkpoints: int = 3
  test_fraction: float = 0.2
  min_context: int = 0

  def validate(self) -> "TrainConfig":
    """Returns self, or raises ValueError naming the bad field."""
    for name in ("batch_size", "log_every", "eval_every", "checkpoint_every", "eval_examples", "max_checkpoints"):
      value = getattr(self, name)
      if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"train config {name} must be a positive int, got {value!r}")
    if not isinstance(self.steps, int) or self.steps < 0:
      raise ValueError(f"train config steps must be an int >= 0, got {self.steps!r}")
    if not self.learning_rate > 0:
      raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
    if not (0 <= self.b1 < 1 and 0 <= self.b2 < 1):
      raise ValueError(f"Adam b1 and b2 must be in [0, 1), got {self.b1}, {self.b2}")
    if not self.action_weight >= 0:
      raise ValueError(f"action_weight (lambda) must be >= 0, got {self.action_weight}")
    if not self.fg_weight > 0:
      raise ValueError(f"fg_weight must be > 0, got {self.fg_weight}")
    if not 0 <= self.test_fraction < 1:
      raise ValueError(f"test_fraction must be in [0, 1) (0: nothing held out), got {self.test_fraction}")
    if not isinstance(self.min_context, int) or isinstance(self.min_context, bool) or self.min_context < 0:
      raise ValueError(f"train config min_context must be an int >= 0, got {self.min_context!r}")
    return self


@dataclasses.dataclass(frozen=True)
class Config:
  """A named pair of model and train configs."""
  name: str
  model: ModelConfig
  train: TrainConfig

  def to_dict(self) -> dict[str, Any]:
    out = dataclasses.asdict(self)
    out["model"]["image_size"] = list(self.model.image_size)
    return out

  def validate(self) -> "Config":
    self.model.validate()
    self.train.validate()
    if self.train.min_context > self.model.c:
      raise ValueError(f"min_context ({self.train.min_context}) must be at most c ({self.model.c})")
    return self


PAPER = Config("paper", ModelConfig(), TrainConfig())

SMALL = Config(
    "small",
    ModelConfig(image_size=(32, 32), conv_features=16, kernel_size=3, mlp_features=256, visual_features=32,
                lstm_layers=4, lstm_features=64),
    TrainConfig(learning_rate=1e-3, batch_size=8, steps=600, log_every=10, eval_every=100,
                checkpoint_every=100, eval_examples=256),
)

# The shipped models' network: ``small``'s convolutions at 64x64 with a wider sequence model.
# The conv widths set the CPU cost of a prediction: the last transposed conv writes L x H x W x
# S * S = 20 x 64 x 64 x 100 logits, 59 M multiply-adds a row at 16 filters (3x3), so they stay
# at 16.  The LSTM and the MLPs cost ~2 M multiply-adds a step and carry what the model knows of
# the task (a 10-step run, its junctions), so they grow: 4 x 256 LSTM units, MLPs of 512 then 64.
# 2.73 M float32 params (10.9 MB), under the 20 MB a bundle may weigh in the package.
OPERATOR = Config(
    "operator",
    dataclasses.replace(SMALL.model, image_size=(64, 64), mlp_features=512, visual_features=64, lstm_features=256),
    dataclasses.replace(SMALL.train, batch_size=64, steps=20_000, log_every=100, eval_every=2000,
                        checkpoint_every=2000, eval_examples=2048),
)

CONFIGS = {"paper": PAPER, "small": SMALL, "operator": OPERATOR}
_MODEL_FIELDS = {f.name for f in dataclasses.fields(ModelConfig)}
_TRAIN_FIELDS = {f.name for f in dataclasses.fields(TrainConfig)}


def get_config(name: "str | Config", **overrides) -> Config:
  """The named config (or a given one: a run's, to fine-tune it) with fields of its model or train part replaced.

  Args:
    name: ``paper``, ``small`` or ``operator``, or a ``Config``.
    **overrides: field names of ``ModelConfig`` or ``TrainConfig``.

  Returns:
    A validated ``Config``.

  Raises:
    ValueError: an unknown name or field, or a bad value.
  """
  if not isinstance(name, Config) and name not in CONFIGS:
    raise ValueError(f"unknown config {name!r}; choose one of {', '.join(CONFIGS)}")
  base = name if isinstance(name, Config) else CONFIGS[name]
  unknown = sorted(set(overrides) - _MODEL_FIELDS - _TRAIN_FIELDS)
  if unknown:
    raise ValueError(f"unknown config fields {', '.join(unknown)}")
  model_over = {k: v for k, v in overrides.items() if k in _MODEL_FIELDS}
  if "image_size" in model_over:
    size = model_over["image_size"]
    model_over["image_size"] = (int(size), int(size)) if isinstance(size, int) else tuple(int(v) for v in size)
  train_over = {k: v for k, v in overrides.items() if k in _TRAIN_FIELDS}
  return Config(base.name, dataclasses.replace(base.model, **model_over),
                dataclasses.replace(base.train, **train_over)).validate()


def config_from_dict(d: dict[str, Any]) -> Config:
  """Inverse of ``Config.to_dict`` (unknown keys are an error: a config of another version)."""
  try:
    model = dict(d["model"])
    model["image_size"] = tuple(model["image_size"])
    train = dict(d["train"])
    train.setdefault("min_context", int(model.get("c", ModelConfig.c)))  # saved before warm start: full windows
    train.setdefault("fg_weight", 1.0)  # saved before FG weighting: eq. 3's plain mean
    return Config(str(d["name"]), ModelConfig(**model), TrainConfig(**train))
  except (KeyError, TypeError) as e:
    raise ValueError(f"not a sats_jax model config: {e}") from e


def incompatible_fields(a: ModelConfig, b: ModelConfig) -> list[str]:
  """Architecture fields in which ``a`` and ``b`` differ, as ``name: a vs b`` (compute options excluded)."""
  out = []
  for f in dataclasses.fields(ModelConfig):
    if f.name in COMPUTE_OPTIONS:
      continue
    va, vb = _plain(getattr(a, f.name)), _plain(getattr(b, f.name))
    if va != vb:
      out.append(f"{f.name}: {va} vs {vb}")
  return out


def _plain(value):
  return tuple(value) if isinstance(value, (list, tuple)) else value
