"""The decoder's output type and the rules both decoders share.

``Suggestions`` is what the decoder hands to the assistant and the console: the
``k`` most probable future action sequences with their predicted FG likelihood
images (the VSSI shown to the operator) and waypoints.  Both the jitted decoder
(``beam.py``) and the NumPy/OpenCV reference (``reference.py``) return it, so the
constants here (the FG threshold, the fill values of invalid rows) are the one
place where the two agree on them.
"""

from __future__ import annotations

import dataclasses
import math

from flax import struct
import numpy as np

from sats_jax import platform
from sats_jax.actions import ACSS_STATES, FG_OFFSET, NUM_ACSS, NUM_ACTIONS

ACSS_BG = ACSS_STATES.index("BG")
ACSS_RA = ACSS_STATES.index("RA")
FG_THRESHOLD = 0.5  # a pixel belongs to the FG segment when P(FG) > this
INVALID_ACTION = -1  # action index of the rows of an invalid suggestion
PREFIX_STEPS = 3  # m of ``Suggestions.prefix_probs``: the operator's "next three actions" (operators.match_steps)
CONFIDENCE = 0.9  # the default theta of a row's accept length n* (``accept_steps``)
# Image direction (d_row, d_col) in which each action moves the object, as the
# suggestion images draw it and the synthetic inputs move it: F up, B down,
# L left, R right; G D P N stay in place.
IMAGE_DIRECTION = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1], [0, 0], [0, 0], [0, 0]], np.float64)

__all__ = [
    "ACSS_BG", "ACSS_RA", "FG_OFFSET", "FG_THRESHOLD", "IMAGE_DIRECTION", "INVALID_ACTION", "NUM_ACSS",
    "NUM_ACTIONS", "PREFIX_STEPS", "CONFIDENCE", "DecodeConfig", "Suggestions", "accept_steps", "check_inputs",
]

FORK_AT = ("centroid", "segment")
PLANE_GATHERS = ("take", "pallas")   # beam.propagate and fused.py say what each does


def check_unroll(unroll) -> int | bool:
  """``unroll`` as ``lax.scan`` takes it: an int >= 1, or a bool (True: the whole horizon)."""
  if not isinstance(unroll, (int, bool)) or (not isinstance(unroll, bool) and unroll < 1):
    raise ValueError(f"unroll must be an int >= 1 or a bool, got {unroll!r}")
  return unroll


def _is_int(x) -> bool:
  return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


@dataclasses.dataclass(frozen=True)
class DecodeConfig:
  """The decoder's options, one frozen (hashable) value: a jitted decoder takes it as one static argument.

  Attributes:
    k: number of suggestions.
    eps: a branch forks to a next FG state whose fork probability exceeds eps.
      Traced, not compiled in: a new value does not retrace.
    beam_per_state: branches kept per FG state (None: ``k``).  With
      ``beam_per_state >= k`` and FG rows shared by all pixels the result is
      the exact top-k (``brute_force_topk``).
    fg_threshold: a pixel is in the FG segment when P(FG) > fg_threshold (traced, like eps).
    fork_at: where a branch reads its fork row: ``"centroid"`` (the paper: the
      row at the segment centroid's pixel) or ``"segment"`` (the
      P(FG)-weighted mean row over the segment; rule 2b of the package doc).
    stop_at: an action that ends a branch (None: the paper, every branch
      forks at every step).  The assistant passes D: a suggestion is run up
      to its first drop, so a branch that took D stays in FG-D with
      probability 1 from then on (its later actions read D) and its
      probability is that of its actions up to the drop.
    unroll: the step scan's unroll factor (an int >= 1; True: all L - 1 steps
      inlined: fewer launches per step on a GPU, a longer compile; None: the
      impl's fastest, ``platform.FASTEST``).  The result does not depend on it.
    prefix_steps: m of ``Suggestions.prefix_probs`` (clipped to L): the
      probability that a suggestion's first m actions come true.
    distinct_steps: None (default: the k most probable sequences) or m: the
      k rows are the k most probable distinct m-step prefixes (the next m
      moves), each completed by its most probable continuation, ranked by
      whole probability.  Rows that would only repeat another row's first m
      actions with another run length give way to other next moves.  Exact
      against ``brute_force_topk(..., distinct_steps=m)`` where the plain
      top-k is exact against ``brute_force_topk``.  The beam keeps the
      same number of entries: after step m - 1 it holds one entry per
      (prefix, FG state) instead of ``beam_per_state`` per FG state.
    plane_gather: how a kept branch reads its parent's planes and transition
      rows: ``"auto"`` (the impl's fastest, ``platform.FASTEST``: "take" on
      a CPU, "pallas" on a GPU),
      ``"take"`` (XLA gathers, ``beam.propagate``) or ``"pallas"``
      (``fused.step_planes``: a step's plane work in one Pallas kernel;
      Triton on a GPU, Pallas' interpreter elsewhere, which is slow).  A compile option, like
      ``unroll``: the same suggestions up to float rounding.
    impl: which formulation the decoder compiles (``platform``): ``"cpu"``,
      ``"gpu"``, or None, the default backend's, resolved when a decode is
      traced.  It picks the defaults of ``unroll`` and ``plane_gather`` and how
      the beam's gathers are computed; the suggestions are the same.
  """
  k: int = 5
  eps: float = 0.1
  beam_per_state: int | None = None
  fg_threshold: float = FG_THRESHOLD
  fork_at: str = "centroid"
  stop_at: int | None = None
  unroll: int | bool | None = None
  prefix_steps: int = PREFIX_STEPS
  distinct_steps: int | None = None
  plane_gather: str = "auto"
  impl: str | None = None

  def __post_init__(self):
    def bad(name, want):
      raise ValueError(f"DecodeConfig.{name} must be {want}, got {getattr(self, name)!r}")
    if not _is_int(self.k) or self.k < 1:
      bad("k", "an int >= 1")
    if self.beam_per_state is not None and (not _is_int(self.beam_per_state) or self.beam_per_state < 1):
      bad("beam_per_state", "None or an int >= 1")
    for name in ("eps", "fg_threshold"):
      value = getattr(self, name)
      try:   # a number or a concrete 0-d array; not a tracer (a jitted caller passes eps apart)
        finite = not isinstance(value, bool) and math.isfinite(float(value))
      except Exception:  # noqa: BLE001 (a tracer raises JAX's own error type)
        finite = False
      if not finite:
        bad(name, "a finite number")
    if self.fork_at not in FORK_AT:
      bad("fork_at", "one of " + ", ".join(FORK_AT))
    if self.stop_at is not None and (not _is_int(self.stop_at) or not 0 <= self.stop_at < NUM_ACTIONS):
      bad("stop_at", f"None or an action index 0..{NUM_ACTIONS - 1}")
    if self.unroll is not None:
      check_unroll(self.unroll)
    if self.impl is not None and self.impl not in platform.IMPLS:
      bad("impl", "None or one of " + ", ".join(platform.IMPLS))
    if not _is_int(self.prefix_steps) or self.prefix_steps < 1:
      bad("prefix_steps", "an int >= 1")
    if self.distinct_steps is not None and (not _is_int(self.distinct_steps) or self.distinct_steps < 1):
      bad("distinct_steps", "None or an int >= 1")
    if self.plane_gather not in ("auto",) + PLANE_GATHERS:
      bad("plane_gather", "one of auto, " + ", ".join(PLANE_GATHERS))
    # Python ints and floats: equal configs hash equal whatever types the caller passed.
    for name in ("k", "beam_per_state", "stop_at", "prefix_steps", "distinct_steps"):
      if getattr(self, name) is not None:
        object.__setattr__(self, name, int(getattr(self, name)))
    for name in ("eps", "fg_threshold"):
      object.__setattr__(self, name, float(getattr(self, name)))

  def resolved(self) -> "DecodeConfig":
    """This config with ``impl`` set (the default backend's where None) and ``unroll`` and ``plane_gather``
    set from it where they are left to it: what a decode compiles."""
    impl = platform.resolve(self.impl)
    fast = platform.FASTEST[impl]
    return dataclasses.replace(self, impl=impl, unroll=fast.decode_unroll if self.unroll is None else self.unroll,
                               plane_gather=fast.plane_gather if self.plane_gather == "auto" else self.plane_gather)

  @classmethod
  def of(cls, config: "DecodeConfig | None" = None, **options) -> "DecodeConfig":
    """``config`` (default: the defaults) with ``options`` replaced; an unknown option is a TypeError."""
    config = cls() if config is None else config
    if not isinstance(config, cls):
      raise TypeError(f"config must be a DecodeConfig, got {type(config).__name__}")
    unknown = sorted(set(options) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
      raise TypeError(f"unknown decoder option(s) {', '.join(unknown)}; DecodeConfig has "
                      + ", ".join(f.name for f in dataclasses.fields(cls)))
    return dataclasses.replace(config, **options) if options else config


@struct.dataclass
class Suggestions:
  """The ``k`` most probable futures, best first (a pytree; a leading batch axis under vmap).

  Row ``i`` is valid when ``valid[i]``; an invalid row (fewer than ``k`` branches
  survived ``eps``) has ``probs`` 0, ``actions`` -1 (``INVALID_ACTION``, so a
  one-hot of it is all zeros), and zero images and waypoints.

  ``prefix_probs[i]`` is the product of row i's first ``prefix_steps`` fork
  probabilities (the decoders' argument, default ``PREFIX_STEPS``): the
  probability of its first m actions, beside ``probs``, that of all of them.
  None where a caller built the rows without it.

  ``step_probs[i, m - 1]`` is the product of row i's first m fork
  probabilities, for every m = 1..L: the model's probability that the row's
  first m actions are the intended ones.  It is nonincreasing in m; 0 in an
  invalid row and past a row's end (with ``stop_at``: the steps after its
  first ``stop_at`` action, which only repeat it).
  """
  actions: np.ndarray    # [k, L] int32 indices into G F B L R D P N; actions[:, j] is reached by transitions[j]
  probs: np.ndarray      # [k] float32 sequence probabilities, sorted descending
  images: np.ndarray     # [k, L, H, W] float32 P(FG) of each predicted frame (the VSSI likelihood)
  waypoints: np.ndarray  # [k, L, 2] float32 (row, col) centroid of each predicted FG segment
  valid: np.ndarray      # [k] bool
  prefix_probs: np.ndarray | None = None  # [k] float32 probability of the first m actions (0 where invalid)
  step_probs: np.ndarray | None = None    # [k, L] float32 probability of the first 1..L actions (0 past the end)

  @property
  def num(self) -> int:
    """Number of rows ``k`` (the last batch axis of ``probs``)."""
    return self.probs.shape[-1]

  @property
  def length(self) -> int:
    """Number of predicted steps ``L``."""
    return self.actions.shape[-1]


def check_inputs(transitions_shape, init_states_shape, k: int, beam_per_state: int | None) -> int:
  """Validates the contract shapes and sizes; returns the beam size per state.

  Args:
    transitions_shape: shape of ``transitions``, ``[L, H, W, S, S]``.
    init_states_shape: shape of ``init_states``, ``[H, W, S]``.
    k: number of suggestions.
    beam_per_state: branches kept per ACSS FG state, or None for ``k``.

  Returns:
    The beam size per state.

  Raises:
    ValueError: naming the first shape or size that breaks the contract.
  """
  transitions_shape = tuple(transitions_shape)
  init_states_shape = tuple(init_states_shape)
  if len(transitions_shape) != 5 or transitions_shape[-2:] != (NUM_ACSS, NUM_ACSS):
    raise ValueError(f"transitions must be [L, H, W, {NUM_ACSS}, {NUM_ACSS}], got {transitions_shape}")
  if transitions_shape[0] < 1:
    raise ValueError("transitions must hold at least one step (L >= 1)")
  if init_states_shape != transitions_shape[1:3] + (NUM_ACSS,):
    raise ValueError(
        f"init_states must be [H, W, {NUM_ACSS}] = {transitions_shape[1:3] + (NUM_ACSS,)}, "
        f"got {init_states_shape}")
  if k < 1:
    raise ValueError(f"k must be >= 1, got {k}")
  beam = k if beam_per_state is None else int(beam_per_state)
  if beam < 1 or NUM_ACTIONS * beam < k:
    raise ValueError(
        f"beam_per_state={beam} keeps {NUM_ACTIONS * beam} branches, fewer than k={k}")
  return beam


def accept_steps(step_probs, theta: float = CONFIDENCE) -> np.ndarray:
  """[..., k] int n*(theta): per row the largest m whose P(first m right) >= theta (0: none).

  ``step_probs`` [..., k, L] are P(the first m actions are right), m = 1..L, nonincreasing along a row
  (the shown ones are, ``assist.calibration.StepMap``) and 0 past its end, which never counts.
  """
  step_probs = np.asarray(step_probs, np.float64)
  ok = (step_probs >= theta) & (step_probs > 0)
  m = np.arange(1, step_probs.shape[-1] + 1)
  return np.where(ok, m, 0).max(-1).astype(np.int64)
