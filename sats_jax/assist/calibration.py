"""What a suggestion's probability means, the map that makes it true, and the shortest list that holds the truth.

The events.  An operator looking at a list asks of each row one of two things:

* ``whole``: will its executable actions (``assistant.executable_actions``:
  up to and including its first D) be exactly what I intend next?  The
  decoder's ``probs`` (with ``stop_at=D``) is the model's answer.
* ``prefix``: will its first ``min(m, len)`` actions be (m = ``PREFIX_STEPS``,
  3, the simulated operator's ``match_steps``)?  The decoder's
  ``prefix_probs`` is the model's answer.

The raw answers carry little information (a top-5 list often sums to 0.14
while it holds the truth 8 times in 10), so each event gets a monotone map
``EventMap``: a score ``a * log p + b * log(list mass)`` (``a > 0``: higher p,
higher score; the list mass, the sum of the list's raw whole probabilities,
is the same for every row of a list, so within a list the score follows p)
fitted by logistic regression, then isotonic regression of the outcome on
the score (scikit-learn's ``IsotonicRegression``), kept as knots and read
back by linear interpolation.  The map is nondecreasing in p, so it keeps
the decoder's ranking.

The data are looks of simulated missions (``evaluate.collect_looks``: the ``visual``
operator's missions, ``evaluate_car`` with a hook): every row of
every list it looked at, with the plan it had then.  The map is fitted on
missions of training seeds only (``TRAINING_SEED_BASE`` and up, never
those of ``sats evaluate car`` or of a held-out evaluation, which refuses a
seed the fit used) and stored with the model (``calibration.json`` in the
bundle or workdir, keyed by dataset; ``save_calibration``, atomic;
``load_calibration`` checks it was fitted on these params).

The list (split conformal prediction, as KnowNo, Ren et al., CoRL 2023).
A fitting look's score is the calibrated p of the row that came true (-1 if
none did).  For a level ``1 - alpha``, the threshold ``t`` is the
``floor((n + 1) alpha)``-th smallest of the n scores; the rows with
calibrated p >= t (at least the top one) then hold the truth with
probability >= ``1 - alpha`` on a fresh look.  Where the capped list (k rows)
misses the truth more often than ``alpha``, no threshold reaches the level:
``threshold`` is -inf and the whole capped list is shown.

``evaluate.evaluate_calibration`` scores a stored calibration on held-out missions:
ECE (10 bins), Brier score, sharpness, reliability bins, and the coverage and
list lengths of the conformal lists.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from sats_jax import fileio
from sats_jax.decode.suggestions import CONFIDENCE, PREFIX_STEPS, accept_steps  # noqa: F401 (re-exported)

EVENTS = ("whole", "prefix")   # one probability per row
STEP_EVENT = "steps"            # one per row and step: P(first m right), m = 1..L
ALL_EVENTS = EVENTS + (STEP_EVENT,)
STEP_BUCKETS = ((1, 3), (4, 8), (9, 20))   # the steps event's report, per bucket of m (the last also past 20)
STEP_MAPS = 13                  # the steps map: one isotonic map per m = 1..12, one for every m >= 13
COVERAGE_EVENT = "prefix"       # the event a conformal list (``--coverage``) holds: the next move
CALIBRATION_FILE = "calibration.json"
FORMAT = 2   # 2: with the steps map
TRAINING_SEED_BASE = 10_000   # fitting missions: seeds >= this; held-out ones (and sats evaluate car's) below
LEVELS = (0.8, 0.9, 0.95)
BINS = 10
FLOOR = 1e-12                 # log of a probability: p below this counts as this


class CalibrationError(ValueError):
  """A calibration file that is missing, unreadable, or fitted on another model."""


# --- the events -----------------------------------------------------------------------------

def outcomes(executable, valid, plan, m: int = PREFIX_STEPS) -> tuple[np.ndarray, np.ndarray]:
  """Whether each row's events came true against the operator's intended plan.

  Args:
    executable: per row, the actions accepting it would run (``ShownSuggestions.executable``).
    valid: [k] bool rows that are suggestions.
    plan: the operator's remaining intended actions.
    m: the prefix event's length.

  Returns:
    ``(whole [k] bool, prefix [k] bool)``: the row's executable actions are
    the plan's next ones; its first ``min(m, len)`` are.
  """
  plan = np.asarray(plan).reshape(-1)
  whole = np.zeros(len(valid), bool)
  prefix = np.zeros(len(valid), bool)
  for i, (ex, ok) in enumerate(zip(executable, np.asarray(valid, bool))):
    ex = np.asarray(ex).reshape(-1)
    if not ok or not len(ex):
      continue
    whole[i] = len(plan) >= len(ex) and np.array_equal(plan[:len(ex)], ex)
    n = min(m, len(ex))
    prefix[i] = len(plan) >= n and np.array_equal(plan[:n], ex[:n])
  return whole, prefix


@dataclasses.dataclass(frozen=True)
class Looks:
  """Every list a simulated operator looked at, with what came true (host arrays, N looks of k rows)."""
  whole_raw: np.ndarray    # [N, k] float64 the decoder's probs
  prefix_raw: np.ndarray   # [N, k] float64 the decoder's prefix_probs
  valid: np.ndarray        # [N, k] bool rows with something to execute
  whole: np.ndarray        # [N, k] bool the whole event came true
  prefix: np.ndarray       # [N, k] bool the prefix event came true
  steps_raw: np.ndarray | None = None   # [N, k, L] float64 the decoder's step_probs (0 past the executable actions)
  steps: np.ndarray | None = None       # [N, k, L] bool the row's first m actions came true
  steps_valid: np.ndarray | None = None  # [N, k, L] bool m within the row's executable actions
  situations: tuple | None = None      # per look (sequence type, the task's actions done), where known

  @property
  def num(self) -> int:
    return len(self.valid)

  def raw(self, event: str) -> np.ndarray:
    return {"whole": self.whole_raw, "prefix": self.prefix_raw}[check_event(event)]

  def truth(self, event: str) -> np.ndarray:
    return {"whole": self.whole, "prefix": self.prefix}[check_event(event)]

  @property
  def mass(self) -> np.ndarray:
    """[N] the list's raw whole probability mass (the map's second feature)."""
    return np.where(self.valid, self.whole_raw, 0.0).sum(-1)


def check_event(event: str) -> str:
  if event not in EVENTS:
    raise ValueError(f"event must be one of {', '.join(EVENTS)}, got {event!r}")
  return event


def step_outcomes(executable, length: int, plan) -> tuple[np.ndarray, np.ndarray]:
  """``(came_true [k, L], counted [k, L])``: row i's first m actions are the plan's next m (for m = 1..L),
  and m is within its executable actions."""
  plan = np.asarray(plan).reshape(-1)
  came_true = np.zeros((len(executable), length), bool)
  counted = np.zeros((len(executable), length), bool)
  for i, ex in enumerate(executable):
    ex = np.asarray(ex).reshape(-1)[:length]
    n = len(ex)
    counted[i, :n] = True
    agree = np.cumprod(ex[:min(n, len(plan))] == plan[:min(n, len(plan))]).astype(bool)
    came_true[i, :len(agree)] = agree
  return came_true, counted


def looks_from(records: list[tuple]) -> Looks:
  """``Looks`` from ``(shown, plan)`` pairs (``ShownSuggestions`` and the plan's remaining actions)."""
  if not records:
    raise ValueError("no suggestion list was looked at: nothing to calibrate on (more --episodes?)")
  names = ("whole_raw", "prefix_raw", "valid", "whole", "prefix", "steps_raw", "steps", "steps_valid")
  rows = {name: [] for name in names}
  for shown, plan in records:
    valid = np.asarray(shown.valid, bool) & np.array([len(e) > 0 for e in shown.executable])
    whole, prefix = outcomes(shown.executable, valid, plan)
    rows["whole_raw"].append(np.where(valid, shown.probs_raw, 0.0))
    rows["prefix_raw"].append(np.where(valid, shown.prefix_probs_raw, 0.0))
    rows["valid"].append(valid)
    rows["whole"].append(whole)
    rows["prefix"].append(prefix)
    came_true, counted = step_outcomes(shown.executable, shown.actions.shape[-1], plan)
    counted &= valid[:, None]
    rows["steps_raw"].append(np.where(counted, shown.step_probs_raw, 0.0))
    rows["steps"].append(came_true & counted)
    rows["steps_valid"].append(counted)
  return Looks(**{k: np.asarray(v, np.float64 if k.endswith("raw") else bool) for k, v in rows.items()})


# --- the map ------------------------------------------------------------------------------------


def _features(p, mass) -> np.ndarray:
  return np.stack([np.log(np.maximum(np.asarray(p, np.float64), FLOOR)),
                   np.log(np.maximum(np.asarray(mass, np.float64), FLOOR))], -1)


def _logistic(x: np.ndarray, y: np.ndarray, ridge: float = 1e-3, iters: int = 50) -> np.ndarray:
  """Weights ``[w..., bias]`` of a ridge-regularised logistic regression by Newton's method."""
  design = np.concatenate([x, np.ones((len(x), 1))], 1)
  w = np.zeros(design.shape[1])
  for _ in range(iters):
    p = 1.0 / (1.0 + np.exp(-np.clip(design @ w, -30, 30)))
    grad = design.T @ (p - y) + ridge * np.r_[w[:-1], 0.0]
    hess = (design * (p * (1 - p))[:, None]).T @ design + ridge * np.eye(len(w))
    step = np.linalg.solve(hess, grad)
    w -= step
    if np.abs(step).max() < 1e-9:
      break
  return w


@dataclasses.dataclass(frozen=True)
class EventMap:
  """Raw probability (and list mass) -> calibrated probability, nondecreasing in the raw one.

  ``score = weights[0] * log p + weights[1] * log mass``; the calibrated p is
  the isotonic fit read at the score, linear between ``knots_x`` (ascending)
  and constant beyond them.
  """
  weights: tuple[float, float]
  knots_x: tuple[float, ...]
  knots_y: tuple[float, ...]

  def score(self, p, mass) -> np.ndarray:
    return _features(p, mass) @ np.asarray(self.weights, np.float64)

  def __call__(self, p, mass) -> np.ndarray:
    """Calibrated probabilities of raw ``p`` [...] in lists of raw mass ``mass`` (broadcast to p)."""
    p = np.asarray(p, np.float64)
    out = np.interp(self.score(p, np.broadcast_to(mass, p.shape)), self.knots_x, self.knots_y)
    return np.clip(out, 0.0, 1.0)

  def to_dict(self) -> dict:
    return {"kind": "logistic score, isotonic", "weights": list(self.weights), "knots_x": list(self.knots_x),
            "knots_y": list(self.knots_y)}

  @classmethod
  def from_dict(cls, d: dict) -> "EventMap":
    weights, x, y = tuple(float(v) for v in d["weights"]), [float(v) for v in d["knots_x"]], [float(v) for v in
                                                                                               d["knots_y"]]
    if len(weights) != 2 or weights[0] <= 0 or not x or len(x) != len(y) or np.any(np.diff(x) < 0) or \
        np.any(np.diff(y) < 0):
      raise CalibrationError("an event map needs 2 weights (the first > 0) and ascending knots of equal length")
    return cls(weights, tuple(x), tuple(y))


def fit_event_map(p, mass, came_true) -> EventMap:
  """The ``EventMap`` of events with raw probabilities ``p`` [E], list masses [E] and outcomes [E].

  Raises:
    ValueError: no events.
  """
  from sklearn.isotonic import IsotonicRegression  # pylint: disable=g-import-not-at-top
  p, mass, y = (np.asarray(v, np.float64).reshape(-1) for v in (p, mass, came_true))
  if not len(p):
    raise ValueError("no events to fit a calibration map on")
  x = _features(p, mass)
  scale = x.std(0) + 1e-9
  w = _logistic(x / scale, y)[:2] / scale
  if not w[0] > 0:   # the raw probability must count upward (the map keeps the ranking): fall back to it alone
    w = np.array([1.0, 0.0])
  score = x @ w
  iso = IsotonicRegression(y_min=0.0, y_max=1.0, increasing=True, out_of_bounds="clip").fit(score, y)
  return EventMap((float(w[0]), float(w[1])), tuple(float(v) for v in iso.X_thresholds_),
                  tuple(float(v) for v in iso.y_thresholds_))


def step_bucket(m) -> np.ndarray:
  """The index in ``STEP_BUCKETS`` (the report's buckets of m) of each step count m (>= 1; past the last: the last)."""
  m = np.asarray(m)
  return np.clip(np.searchsorted([hi for _, hi in STEP_BUCKETS], m, side="left"), 0, len(STEP_BUCKETS) - 1)


def step_map_index(m) -> np.ndarray:
  """Which of the ``STEP_MAPS`` maps reads step count m: its own up to ``STEP_MAPS - 1``, the last after."""
  return np.clip(np.asarray(m), 1, STEP_MAPS) - 1


@dataclasses.dataclass(frozen=True)
class StepMap:
  """P(first m right) raw -> calibrated: an isotonic map of log p for each m (``STEP_MAPS``; one for all larger m).

  Each m has its own map because m sets how a raw product of forks reads: the network's per-step forks are
  not independent, so the same raw p means another thing at m = 1 than at m = 8.  Pooling neighbouring m
  (or all of a bucket) blurs the high-p end, which is where an accept length is decided: fewer rows then
  reach theta for three steps or more.  Nondecreasing in p for every m.  Applied to a row (``__call__`` on ``[..., L]``), it is then made
  nonincreasing in m (a running minimum): "the first m + 1 are right" implies "the first m are", so a
  calibrated probability must not grow along the row, and the accept length n* is then a clean prefix.
  """
  knots_x: tuple[tuple[float, ...], ...]   # per map, ascending log p
  knots_y: tuple[tuple[float, ...], ...]

  def pointwise(self, p, m) -> np.ndarray:
    """Calibrated p of raw ``p`` at step counts ``m`` (broadcast), without the running minimum."""
    logp = np.log(np.maximum(np.asarray(p, np.float64), FLOOR))
    index = np.broadcast_to(step_map_index(m), logp.shape)
    out = np.zeros(logp.shape)
    for i, (x, y) in enumerate(zip(self.knots_x, self.knots_y)):
      here = index == i
      out[here] = np.interp(logp[here], x, y)
    return np.clip(out, 0.0, 1.0)

  def __call__(self, step_probs) -> np.ndarray:
    """``[..., L]`` rows of raw step_probs -> calibrated, nonincreasing along the row (0 where raw is 0)."""
    step_probs = np.asarray(step_probs, np.float64)
    m = np.arange(1, step_probs.shape[-1] + 1)
    out = np.minimum.accumulate(self.pointwise(step_probs, m), axis=-1)
    return np.where(step_probs > 0, out, 0.0)

  def to_dict(self) -> dict:
    return {"kind": "isotonic in log p per m, then a running minimum along the row",
            "maps": STEP_MAPS, "knots_x": [list(x) for x in self.knots_x],
            "knots_y": [list(y) for y in self.knots_y]}

  @classmethod
  def from_dict(cls, d: dict) -> "StepMap":
    x = tuple(tuple(float(v) for v in k) for k in d["knots_x"])
    y = tuple(tuple(float(v) for v in k) for k in d["knots_y"])
    if d.get("maps") != STEP_MAPS or len(x) != STEP_MAPS or len(y) != len(x) or any(
        not a or len(a) != len(b) or np.any(np.diff(a) < 0) or np.any(np.diff(b) < 0) for a, b in zip(x, y)):
      raise CalibrationError(f"a steps map needs {STEP_MAPS} maps of ascending knots")
    return cls(x, y)


def fit_step_map(step_probs, came_true, counted) -> StepMap:
  """The ``StepMap`` of rows' raw step_probs ``[N, k, L]`` against what came true, over the ``counted`` steps.

  A map without events maps p to itself.
  """
  from sklearn.isotonic import IsotonicRegression  # pylint: disable=g-import-not-at-top
  step_probs, came_true, counted = (np.asarray(v) for v in (step_probs, came_true, counted))
  m = np.broadcast_to(np.arange(1, step_probs.shape[-1] + 1), step_probs.shape)
  xs, ys = [], []
  for i in range(1, STEP_MAPS + 1):
    here = counted & (step_map_index(m) == i - 1)
    if not here.any():
      xs.append((math.log(FLOOR), 0.0))
      ys.append((FLOOR, 1.0))
      continue
    logp = np.log(np.maximum(step_probs[here].astype(np.float64), FLOOR))
    iso = IsotonicRegression(y_min=0.0, y_max=1.0, increasing=True, out_of_bounds="clip").fit(
        logp, came_true[here].astype(np.float64))
    xs.append(tuple(float(v) for v in iso.X_thresholds_))
    ys.append(tuple(float(v) for v in iso.y_thresholds_))
  return StepMap(tuple(xs), tuple(ys))


def check_confidence(theta) -> float:
  """``theta`` as a float in [0, 1] (the confidence of an accept length), else a ValueError."""
  theta = float(theta)
  if not 0.0 <= theta <= 1.0:
    raise ValueError(f"confidence must be in [0, 1], got {theta}")
  return theta


def executable_steps(step_probs, executable) -> np.ndarray:
  """[k, L] float64 ``step_probs`` with 0 past each row's executable actions (the steps accept() would run)."""
  step_probs = np.asarray(step_probs, np.float64)
  length = np.array([len(e) for e in executable])
  return np.where(np.arange(step_probs.shape[-1]) < length[:, None], step_probs, 0.0)


def shown_step_probs(calibration, step_probs, valid) -> np.ndarray:
  """[k, L] P(first m right) as the operator is shown it: the calibration's steps map (without one: the raw
  numbers, made nonincreasing along the row as the map's are)."""
  step_probs = np.where(np.asarray(valid, bool)[:, None], np.asarray(step_probs, np.float64), 0.0)
  if calibration is None:
    return np.minimum.accumulate(step_probs, axis=-1)
  return calibration.step_map(step_probs)


# --- the calibration of one model on one dataset -------------------------------------------------

def true_scores(calibrated: np.ndarray, valid: np.ndarray, truth: np.ndarray) -> np.ndarray:
  """[N] each look's conformal score: the highest calibrated p among its rows that came true, -1 if none."""
  return np.where(valid & truth, calibrated, -1.0).max(-1)


def conformal_threshold(scores, level: float) -> float:
  """The split-conformal threshold of sorted-or-not ``scores`` [n] for coverage ``level`` (-inf: unreachable)."""
  if not 0.0 < level < 1.0:
    raise ValueError(f"coverage must be in (0, 1), got {level}")
  scores = np.sort(np.asarray(scores, np.float64))
  rank = int(math.floor((len(scores) + 1) * (1.0 - level) + 1e-9))
  if rank < 1 or scores[rank - 1] < 0:   # too few looks, or the list misses the truth too often
    return -math.inf
  return float(scores[rank - 1])


def listed(calibrated: np.ndarray, valid: np.ndarray, threshold: float) -> np.ndarray:
  """[..., k] bool the rows a conformal list shows: valid with calibrated p >= threshold, at least the top one."""
  valid = np.asarray(valid, bool)
  keep = valid & (np.asarray(calibrated) >= threshold)
  first = valid & (np.cumsum(valid, -1) == 1)
  return keep | first


def shown_probabilities(calibration, probs, prefix_probs, valid, coverage: float | None = None):
  """``(probs, prefix_probs, valid)`` of a list as an operator is shown it.

  Calibrated by ``calibration`` (None: the raw numbers), and with ``coverage``
  cut to the conformal list of the next move, the prefix event (rows outside
  it invalid, their probabilities 0): the rows are distinct in their first
  three actions, so the fewest rows that hold the next three with
  probability ``coverage``.
  """
  if calibration is None:
    if coverage is not None:
      raise ValueError("coverage needs a calibration (fit one with `sats evaluate calibration --fit`)")
    return probs, prefix_probs, valid
  valid = np.asarray(valid, bool)
  calibration.check_k(valid.shape[-1])
  whole, prefix = calibration.apply(probs, prefix_probs, valid)
  if coverage is not None:
    valid = listed(prefix, valid, calibration.threshold(coverage, COVERAGE_EVENT))
  return np.where(valid, whole, 0.0), np.where(valid, prefix, 0.0), valid


@dataclasses.dataclass(frozen=True)
class Calibration:
  """A model's calibration on one dataset: a map per event and the conformal scores it was fitted with."""
  dataset: str
  maps: dict            # event -> EventMap
  scores: dict          # event -> [n] float64 sorted conformal scores of the fitting looks
  info: dict            # provenance: seeds, episodes, looks, k, params_sha256, command, ...
  step_map: StepMap | None = None   # the steps event's map (P(first m right) per row and m)

  @property
  def seeds(self) -> tuple[int, ...]:
    return tuple(int(s) for s in self.info.get("seeds", ()))

  def check_k(self, k: int) -> None:
    """Refuses lists of another length than the fit's (the map reads the list's mass)."""
    fitted = self.info.get("k")
    if fitted is not None and int(fitted) != int(k):
      raise ValueError(f"the {self.dataset} calibration was fitted on top-{fitted} lists, not top-{k}: pass "
                       f"--k {fitted}, or refit with `sats evaluate calibration --fit --k {k}`")

  def apply(self, probs, prefix_probs, valid) -> tuple[np.ndarray, np.ndarray]:
    """Calibrated ``(whole [..., k], prefix [..., k])`` of a list's raw probabilities (0 where invalid)."""
    probs, prefix_probs, valid = np.asarray(probs, np.float64), np.asarray(prefix_probs, np.float64), \
        np.asarray(valid, bool)
    mass = np.where(valid, probs, 0.0).sum(-1, keepdims=True)
    return (np.where(valid, self.maps["whole"](probs, mass), 0.0),
            np.where(valid, self.maps["prefix"](prefix_probs, mass), 0.0))

  def threshold(self, level: float, event: str = "whole") -> float:
    """The conformal threshold on the calibrated ``event`` p for coverage ``level`` (-inf: show the capped list)."""
    return conformal_threshold(self.scores[check_event(event)], level)

  def coverage_cap(self, event: str = "whole") -> float:
    """The share of fitting looks whose capped list held the truth (the largest reachable coverage)."""
    scores = self.scores[check_event(event)]
    return float(np.mean(scores >= 0)) if len(scores) else float("nan")

  def to_dict(self) -> dict:
    events = {e: {"map": self.maps[e].to_dict(), "conformal_scores": [round(float(s), 6) for s in self.scores[e]]}
              for e in EVENTS}
    return {**self.info, "events": {**events, STEP_EVENT: {"map": self.step_map.to_dict()}}}

  @classmethod
  def from_dict(cls, dataset: str, d: dict) -> "Calibration":
    try:
      maps = {e: EventMap.from_dict(d["events"][e]["map"]) for e in EVENTS}
      scores = {e: np.sort(np.asarray(d["events"][e]["conformal_scores"], np.float64)) for e in EVENTS}
      step_map = StepMap.from_dict(d["events"][STEP_EVENT]["map"])
    except (KeyError, TypeError, ValueError) as e:
      raise CalibrationError(f"calibration of {dataset!r}: unreadable entry ({e}); refit it with "
                             "`sats evaluate calibration --fit`") from e
    return cls(dataset, maps, scores, {k: v for k, v in d.items() if k != "events"}, step_map)


def fit(looks: Looks, dataset: str, info: dict | None = None) -> Calibration:
  """Fits the events' maps (whole, prefix, steps) and conformal scores on ``looks`` (of training-seed missions)."""
  mass = np.broadcast_to(looks.mass[:, None], looks.valid.shape)
  maps, scores = {}, {}
  for event in EVENTS:
    v = looks.valid
    maps[event] = fit_event_map(looks.raw(event)[v], mass[v], looks.truth(event)[v])
    calibrated = np.where(v, maps[event](looks.raw(event), mass), 0.0)
    scores[event] = np.sort(true_scores(calibrated, v, looks.truth(event)))
  step_map = fit_step_map(looks.steps_raw, looks.steps, looks.steps_valid)
  return Calibration(dataset, maps, scores, {"looks": looks.num, "rows": int(looks.valid.sum()),
                                             "steps": int(looks.steps_valid.sum()), **(info or {})}, step_map)


def check_training_seed(seed: int) -> int:
  """``seed`` if it is a training seed of the calibration (>= ``TRAINING_SEED_BASE``), else a ValueError."""
  if seed < TRAINING_SEED_BASE:
    raise ValueError(f"a calibration is fitted on training seeds only (>= {TRAINING_SEED_BASE}); "
                     f"seed {seed} is a held-out one")
  return int(seed)


# --- stored with the model -----------------------------------------------------------------------

def calibration_path(checkpoint) -> Path:
  return Path(checkpoint) / CALIBRATION_FILE


def params_sha256(checkpoint) -> str | None:
  """The bundle's params checksum (``bundle.json``), None for a training workdir."""
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  info = bundle.bundled_info(checkpoint) if bundle.is_bundle(checkpoint) else None
  return None if info is None else info.get("params_sha256")


def _read(path: Path) -> dict:
  try:
    record = json.loads(path.read_text())
  except (OSError, json.JSONDecodeError) as e:
    raise CalibrationError(f"{path}: unreadable ({e}); refit it with `sats evaluate calibration --fit`") from e
  if record.get("format") != FORMAT or not isinstance(record.get("datasets"), dict):
    raise CalibrationError(f"{path}: not a calibration file of format {FORMAT} (format {record.get('format')}: refit "
                           "it with `sats evaluate calibration --fit`)")
  return record


def _older_format(path: Path) -> bool:
  """Whether ``path`` is a readable calibration file of an earlier format (refitting replaces it whole)."""
  try:
    version = json.loads(path.read_text()).get("format")
  except (OSError, json.JSONDecodeError, AttributeError):
    return False
  return isinstance(version, int) and version < FORMAT


def save_calibration(checkpoint, calibration: Calibration, header: dict | None = None) -> Path:
  """Writes (or replaces) ``calibration``'s dataset entry in the model's ``calibration.json``, atomically.

  A file of an earlier format (without the steps map) is replaced whole: its other entries could not be read.
  """
  path = calibration_path(checkpoint)
  record = _read(path) if path.is_file() and not _older_format(path) else {"format": FORMAT, "datasets": {}}
  record["datasets"][calibration.dataset] = {**(header or {}), **calibration.to_dict()}
  fileio.write_json(path, json.loads(json.dumps(record, default=float)))
  return path


def load_calibration(checkpoint, dataset: str) -> Calibration | None:
  """The model's calibration on ``dataset``, or None when it has none (no file, or no entry for it).

  Raises:
    CalibrationError: an unreadable file, or one fitted on other params than the bundle's.
  """
  path = calibration_path(checkpoint)
  if not path.is_file():
    return None
  entry = _read(path)["datasets"].get(dataset)
  if entry is None:
    return None
  want, got = params_sha256(checkpoint), entry.get("params_sha256")
  if want is not None and got != want:
    raise CalibrationError(f"{path}: the {dataset} calibration was fitted on other params (sha256 {got}); "
                           "refit it with `sats evaluate calibration --fit`")
  return Calibration.from_dict(dataset, entry)


# --- held-out evaluation ---------------------------------------------------------------------------

def brier(p, y) -> float:
  p, y = np.asarray(p, np.float64), np.asarray(y, np.float64)
  return float(np.mean((p - y) ** 2)) if p.size else float("nan")


def coverage_report(calibrated, valid, truth, threshold: float) -> dict:
  """Empirical coverage and list lengths of the conformal lists of held-out looks."""
  shown = listed(calibrated, valid, threshold)
  lengths = shown.sum(-1)
  held = (shown & truth).any(-1)
  return {"threshold": None if not math.isfinite(threshold) else threshold, "reachable": math.isfinite(threshold),
          "empirical": float(held.mean()), "mean_length": float(lengths.mean()),
          "p95_length": float(np.percentile(lengths, 95))}


def event_report(calibration: Calibration, looks: Looks, event: str, levels=LEVELS, bins: int = BINS) -> dict:
  """One event's held-out scores: ``ece_raw``, ``ece``, ``brier_raw``, ``brier``, ``sharpness``, ``n`` and more."""
  from sats_jax.assist import metrics as M  # pylint: disable=g-import-not-at-top
  valid, truth, raw = looks.valid, looks.truth(event), looks.raw(event)
  whole, prefix = calibration.apply(looks.whole_raw, looks.prefix_raw, valid)
  calibrated = whole if event == "whole" else prefix
  p_raw, p, y = raw[valid], calibrated[valid], truth[valid]
  top = valid & (np.cumsum(valid, -1) == 1)
  return {
      "ece_raw": M.expected_calibration_error(p_raw, y, bins), "ece": M.expected_calibration_error(p, y, bins),
      "brier_raw": brier(p_raw, y), "brier": brier(p, y), "sharpness": float(np.std(p)) if p.size else float("nan"),
      "n": int(valid.sum()), "looks": looks.num, "base_rate": float(y.mean()) if y.size else float("nan"),
      "ece_top1": M.expected_calibration_error(calibrated[top], truth[top], bins),
      "sharpness_top1": float(np.std(calibrated[top])) if top.any() else float("nan"),
      "top1_histogram": np.histogram(calibrated[top], bins=bins, range=(0.0, 1.0))[0].tolist(),
      "bins_raw": M.reliability_bins(p_raw, y, bins), "bins": M.reliability_bins(p, y, bins),
      "coverage_cap": float((valid & truth).any(-1).mean()),
      "coverage": {f"{level:g}": coverage_report(calibrated, valid, truth, calibration.threshold(level, event))
                   for level in levels},
  }


def handover_report(calibration: Calibration, looks: Looks, confidence: float = CONFIDENCE) -> dict:
  """What an operator who trusts the number meets: each row's accept length n*(confidence) on held-out looks.

  Returns:
    ``confidence``; ``rows`` (valid rows); ``handed_over`` (the share of them with n* >= 1);
    ``mean_accept_steps`` (mean n* over those); ``right`` (the share of those whose first n* actions all
    came true: a number that does not mislead keeps it >= ``confidence``); ``looks_with_handover`` (the
    share of looks with at least one such row).
  """
  counted = looks.steps_valid
  calibrated = np.where(counted, calibration.step_map(looks.steps_raw), 0.0)
  n_star = accept_steps(calibrated, confidence)                                    # [N, k]
  rows = counted[..., 0]
  handed = rows & (n_star > 0)
  at = np.clip(n_star - 1, 0, counted.shape[-1] - 1)
  right = np.take_along_axis(looks.steps, at[..., None], -1)[..., 0] & handed
  n_handed = int(handed.sum())
  return {"confidence": float(confidence), "rows": int(rows.sum()),
          "handed_over": n_handed / max(int(rows.sum()), 1),
          "mean_accept_steps": float(n_star[handed].mean()) if n_handed else 0.0,
          "right": float(right.sum() / n_handed) if n_handed else float("nan"),
          "looks_with_handover": float(handed.any(-1).mean()) if looks.num else float("nan")}


def steps_report(calibration: Calibration, looks: Looks, bins: int = BINS, confidence: float = CONFIDENCE) -> dict:
  """The steps event's held-out scores: the fields of ``event_report``, ECE per bucket of m and the hand-over
  at ``confidence`` (``handover_report``)."""
  from sats_jax.assist import metrics as M  # pylint: disable=g-import-not-at-top
  counted, truth = looks.steps_valid, looks.steps
  calibrated = calibration.step_map(looks.steps_raw)
  p_raw, p, y = looks.steps_raw[counted], calibrated[counted], truth[counted]
  bucket = step_bucket(np.broadcast_to(np.arange(1, counted.shape[-1] + 1), counted.shape))[counted]
  per_bucket = {}
  for b, (lo, hi) in enumerate(STEP_BUCKETS):
    here = bucket == b
    per_bucket[f"{lo}-{hi}"] = {"n": int(here.sum()), "ece_raw": M.expected_calibration_error(p_raw[here], y[here], bins),
                                "ece": M.expected_calibration_error(p[here], y[here], bins),
                                "base_rate": float(y[here].mean()) if here.any() else float("nan")}
  return {
      "ece_raw": M.expected_calibration_error(p_raw, y, bins), "ece": M.expected_calibration_error(p, y, bins),
      "brier_raw": brier(p_raw, y), "brier": brier(p, y), "sharpness": float(np.std(p)) if p.size else float("nan"),
      "n": int(counted.sum()), "looks": looks.num, "base_rate": float(y.mean()) if y.size else float("nan"),
      "buckets": per_bucket, "bins_raw": M.reliability_bins(p_raw, y, bins), "bins": M.reliability_bins(p, y, bins),
      "handover": handover_report(calibration, looks, confidence),
  }
