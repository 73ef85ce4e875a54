"""The paper's evaluation metrics, as small NumPy functions (section IV-E).

* ``car``: the command automation rate, autonomous commands / all commands
  (IV-E-1); ``car_per_action`` the same per action letter (Table 1's columns).
* ``future_action_accuracy``: the share of predicted future steps whose action
  is the ground truth's, over valid steps (IV-E-2, the HMM comparison), and per
  step.
* ``dice``, ``segment_scores``: predicted FG likelihood images binarised at
  0.05 (IV-E-4) against ground-truth FG masks: Dice (= F-score), recall,
  precision and pixel accuracy, pooled over all frames.
* ``waypoints_from_masks`` and ``waypoint_errors``: a waypoint is the centroid
  of a frame's FG segment; a frame without FG keeps the previous frame's
  waypoint (IV-E-6); the error is the Euclidean distance in pixels.

The visual side (Tables 3 and 4, and calibration), all per frame or per event:

* ``postprocess_fg``: the paper's post-processing of a predicted P(FG) image:
  binarise at 0.05, then connected components (``cv2.connectedComponentsWithStats``,
  8-connectivity).  The paper keeps "the foreground segment" of each frame,
  one blob: ``keep="mass"`` keeps the component of the largest P(FG) mass
  (on a probability image, the blob the prediction believes in most) and
  ``"area"`` the largest one (the same on a binary mask).  Our ground truth
  labels every object on the table FG, the resting ones too, so one blob is
  scored against several; ``"peak"`` (what the runners default to) keeps
  every component with a confident core, some pixel above 0.5 (the
  decoder's segment threshold): a hysteresis threshold that drops the
  low-probability haze the 0.05 threshold lets in.  ``"all"`` keeps every
  component (the threshold alone).
* ``frame_scores``: accuracy, recall, precision and Dice of each frame's
  binary mask; ``mean_scores`` averages them over frames (NaN-aware).
* ``mog_masks``: the paper's advantaged baseline, a Mixture-of-Gaussians
  background subtractor fed the ground-truth frames.  OpenCV's
  ``createBackgroundSubtractorMOG2`` (Zivkovic's MOG2); the original MOG of
  ``cv2.bgsegm`` (KaewTraKulPong and Bowden, the paper's [46]) is in
  opencv-contrib only, which this package does not depend on (``impl="mog"``
  uses it where it is installed).
* ``suggestion_outcomes``: whether each suggested action sequence came true;
  ``reliability_bins`` and ``expected_calibration_error``: equal-width
  probability bins, the share of events that came true per bin, and the
  count-weighted mean gap between that share and the mean probability.
* ``silhouette`` and ``nearest_centroid_agreement``: how well labelled
  vectors (LSTM states, Fig. 8) cluster by label; a number beside a t-SNE
  picture that says whether the picture is more than noise.

Every function takes plain arrays and returns Python floats (or arrays),
so it can be checked by hand (``tests/test_metrics.py``,
``tests/test_metrics_visual.py``).
"""

from __future__ import annotations

import numpy as np

from sats_jax.actions import ACTIONS, NUM_ACTIONS

SEGMENT_THRESHOLD = 0.05  # the paper binarises predicted segmentations at 0.05


def car(manual: int | np.ndarray, autonomous: int | np.ndarray) -> float:
  """Autonomous / (manual + autonomous) commands; NaN when there are none.

  Args:
    manual: manual command count (or per-action counts, summed).
    autonomous: autonomous command count (or per-action counts, summed).
  """
  m, a = float(np.sum(manual)), float(np.sum(autonomous))
  return a / (m + a) if m + a > 0 else float("nan")


def car_per_action(manual: np.ndarray, autonomous: np.ndarray) -> dict[str, float | None]:
  """Letter -> CAR of that action's commands; None for a letter never commanded.

  Args:
    manual: [8] int manual commands per action (G F B L R D P N order).
    autonomous: [8] int autonomous commands per action.
  """
  manual, autonomous = np.asarray(manual).reshape(NUM_ACTIONS), np.asarray(autonomous).reshape(NUM_ACTIONS)
  return {letter: (None if manual[a] + autonomous[a] == 0 else float(autonomous[a] / (manual[a] + autonomous[a])))
          for a, letter in enumerate(ACTIONS)}


def future_action_accuracy(predicted, truth, valid=None) -> tuple[float, np.ndarray]:
  """Accuracy of predicted future actions.

  Args:
    predicted: [N, L] int predicted actions.
    truth: [N, L] int ground-truth actions.
    valid: [N, L] bool, which steps count (default: all).

  Returns:
    ``(accuracy, per_step [L])``: hits / valid steps overall and per future
    step (NaN for a step with no valid entry; overall NaN when nothing is valid).
  """
  predicted, truth = np.asarray(predicted), np.asarray(truth)
  if predicted.shape != truth.shape or predicted.ndim != 2:
    raise ValueError(f"predicted and truth must both be [N, L], got {predicted.shape} and {truth.shape}")
  valid = np.ones(truth.shape, bool) if valid is None else np.asarray(valid, bool)
  hits = (predicted == truth) & valid
  steps = valid.sum(0)
  per_step = np.where(steps > 0, hits.sum(0) / np.maximum(steps, 1), np.nan)
  total = valid.sum()
  return (float(hits.sum() / total) if total else float("nan")), per_step


def dice(predicted_mask, true_mask) -> float:
  """2 |A & B| / (|A| + |B|) of two boolean masks (any shape); 1.0 when both are empty."""
  a, b = np.asarray(predicted_mask, bool), np.asarray(true_mask, bool)
  if a.shape != b.shape:
    raise ValueError(f"masks differ in shape: {a.shape} vs {b.shape}")
  den = a.sum() + b.sum()
  return 1.0 if den == 0 else float(2.0 * (a & b).sum() / den)


def segment_scores(fg_likelihood, true_mask, threshold: float = SEGMENT_THRESHOLD) -> dict[str, float]:
  """Binarises predicted P(FG) images at ``threshold`` and scores them against the truth, pooled.

  Args:
    fg_likelihood: [..., H, W] float predicted P(FG) (``Suggestions.images`` rows).
    true_mask: [..., H, W] bool ground-truth FG masks.
    threshold: a pixel is predicted FG when P(FG) > threshold (paper: 0.05).

  Returns:
    ``{"dice", "recall", "precision", "accuracy"}``; recall (precision) is
    1.0 when there is no true (predicted) FG pixel.
  """
  pred = np.asarray(fg_likelihood, np.float64) > threshold
  true = np.asarray(true_mask, bool)
  if pred.shape != true.shape:
    raise ValueError(f"predicted images {pred.shape} and true masks {true.shape} differ in shape")
  inter = float((pred & true).sum())
  return {
      "dice": dice(pred, true),
      "recall": inter / true.sum() if true.sum() else 1.0,
      "precision": inter / pred.sum() if pred.sum() else 1.0,
      "accuracy": float((pred == true).mean()) if pred.size else float("nan"),
  }


def waypoints_from_masks(masks, start=None) -> np.ndarray:
  """Centroid (row, col) of each frame's FG mask; a frame without FG keeps the previous one.

  Args:
    masks: [L, H, W] bool.
    start: (row, col) before the first frame (default: the image centre
      ``((H - 1) / 2, (W - 1) / 2)``, the decoder's default).

  Returns:
    [L, 2] float64.
  """
  masks = np.asarray(masks, bool)
  _, height, width = masks.shape
  previous = np.array([(height - 1) / 2, (width - 1) / 2] if start is None else start, np.float64)
  out = []
  for mask in masks:
    rows, cols = np.nonzero(mask)
    if rows.size:
      previous = np.array([rows.mean(), cols.mean()])
    out.append(previous)
  return np.stack(out) if out else np.zeros((0, 2))


def waypoint_errors(predicted, truth) -> np.ndarray:
  """Euclidean distances [...] in pixels between waypoints [..., 2]."""
  predicted, truth = np.asarray(predicted, np.float64), np.asarray(truth, np.float64)
  if predicted.shape != truth.shape or predicted.shape[-1:] != (2,):
    raise ValueError(f"waypoints must both be [..., 2], got {predicted.shape} and {truth.shape}")
  return np.linalg.norm(predicted - truth, axis=-1)


def mean_std(values) -> dict[str, float]:
  """``{"mean", "std", "n"}`` of a flat list of values (NaN when empty)."""
  values = np.asarray(values, np.float64).reshape(-1)
  if not values.size:
    return {"mean": float("nan"), "std": float("nan"), "n": 0}
  return {"mean": float(values.mean()), "std": float(values.std()), "n": int(values.size)}


# --- the visual side: segments, MOG, calibration, clusters -------------------------------

KEEP_MODES = ("peak", "mass", "area", "all")
CORE_THRESHOLD = 0.5  # "peak": a kept component has a pixel above this (sats_jax.decode's FG_THRESHOLD)


def postprocess_fg(fg_likelihood, threshold: float = SEGMENT_THRESHOLD, keep: str = "mass",
                   core: float = CORE_THRESHOLD) -> np.ndarray:
  """The paper's FG segment of each predicted P(FG) image: threshold, then connected components.

  Args:
    fg_likelihood: [..., H, W] float P(FG) images (or a binary mask as 0/1).
    threshold: a pixel is FG when P(FG) > threshold (paper: 0.05).
    keep: which 8-connected components of the binarised image survive:
      ``"mass"`` the one with the largest summed P(FG), ``"area"`` the one
      with the most pixels (ties: the one OpenCV labels first, in raster
      order), ``"peak"`` every one with a pixel above ``core``, ``"all"``
      every one (no component analysis).
    core: the ``"peak"`` rule's level.

  Returns:
    [..., H, W] bool masks (all False where no pixel passes the threshold).
  """
  import cv2  # pylint: disable=g-import-not-at-top
  if keep not in KEEP_MODES:
    raise ValueError(f"keep must be one of {', '.join(KEEP_MODES)}, got {keep!r}")
  prob = np.asarray(fg_likelihood, np.float64)
  if prob.ndim < 2:
    raise ValueError(f"fg_likelihood must be [..., H, W], got shape {prob.shape}")
  binary = prob > threshold
  if keep == "all":
    return binary
  flat_prob = prob.reshape((-1,) + prob.shape[-2:])
  flat_bin = binary.reshape(flat_prob.shape)
  out = np.zeros_like(flat_bin)
  for i, (p, b) in enumerate(zip(flat_prob, flat_bin)):
    n, labels, stats, _ = cv2.connectedComponentsWithStats(b.astype(np.uint8), connectivity=8)
    if n <= 1:   # label 0 is the background: no FG component at all
      continue
    if keep == "peak":
      peaks = np.zeros(n)
      np.maximum.at(peaks, labels.ravel(), p.ravel())
      out[i] = (peaks > core)[labels] & (labels > 0)
      continue
    if keep == "area":
      score = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    else:
      score = np.bincount(labels.ravel(), weights=p.ravel(), minlength=n)[1:]
    out[i] = labels == 1 + int(np.argmax(score))
  return out.reshape(binary.shape)


def frame_scores(predicted_masks, true_masks) -> dict[str, np.ndarray]:
  """Per-frame pixel accuracy, recall, precision and Dice of binary masks.

  Args:
    predicted_masks: [..., H, W] bool.
    true_masks: [..., H, W] bool, the same shape.

  Returns:
    ``{"accuracy", "recall", "precision", "dice"}``, each [N] float64 over the
    N frames of the leading axes.  Recall is NaN on a frame without true FG,
    precision NaN on one without predicted FG (undefined, and left out of
    ``mean_scores``); Dice is 1 when both masks are empty.
  """
  pred, true = np.asarray(predicted_masks, bool), np.asarray(true_masks, bool)
  if pred.shape != true.shape or pred.ndim < 2:
    raise ValueError(f"masks must both be [..., H, W] of one shape, got {pred.shape} and {true.shape}")
  pred = pred.reshape((-1,) + pred.shape[-2:])
  true = true.reshape(pred.shape)
  inter = (pred & true).sum((1, 2)).astype(np.float64)
  n_pred, n_true = pred.sum((1, 2)).astype(np.float64), true.sum((1, 2)).astype(np.float64)
  with np.errstate(invalid="ignore", divide="ignore"):
    return {
        "accuracy": (pred == true).mean((1, 2)),
        "recall": np.where(n_true > 0, inter / n_true, np.nan),
        "precision": np.where(n_pred > 0, inter / n_pred, np.nan),
        "dice": np.where(n_pred + n_true > 0, 2.0 * inter / (n_pred + n_true), 1.0),
    }


def mean_scores(scores: dict[str, np.ndarray]) -> dict[str, float]:
  """The mean over frames of each ``frame_scores`` entry, skipping NaN frames; plus ``frames``."""
  out: dict[str, float] = {}
  for name, values in scores.items():
    values = np.asarray(values, np.float64).reshape(-1)
    finite = values[np.isfinite(values)]
    out[name] = float(finite.mean()) if finite.size else float("nan")
  out["frames"] = int(max((np.size(v) for v in scores.values()), default=0))
  return out


MOG_IMPLS = ("mog2", "mog")


def mog_available() -> dict[str, bool]:
  """Which MOG background subtractors this OpenCV build has (``mog`` needs opencv-contrib)."""
  import cv2  # pylint: disable=g-import-not-at-top
  return {"mog2": hasattr(cv2, "createBackgroundSubtractorMOG2"),
          "mog": hasattr(cv2, "bgsegm") and hasattr(cv2.bgsegm, "createBackgroundSubtractorMOG")}


def mog_masks(frames, warmup=(), impl: str = "mog2", history: int = 500, var_threshold: float = 16.0) -> np.ndarray:
  """FG masks of a Mixture-of-Gaussians background subtractor run over ``warmup`` then ``frames``.

  Args:
    frames: [N, H, W, 3] uint8, the frames to segment (the ground-truth future).
    warmup: [M, H, W, 3] uint8 frames shown to the model first, not scored
      (without any, OpenCV calls every pixel of the first frame FG).
    impl: ``"mog2"`` (``cv2.createBackgroundSubtractorMOG2``, shadows off) or
      ``"mog"`` (``cv2.bgsegm.createBackgroundSubtractorMOG``, opencv-contrib).
    history: frames of history (the subtractor's learning rate is
      1 / min(frames seen, history)).
    var_threshold: MOG2's squared Mahalanobis distance for a background match.

  Returns:
    [N, H, W] bool.
  """
  import cv2  # pylint: disable=g-import-not-at-top
  if impl == "mog2":
    sub = cv2.createBackgroundSubtractorMOG2(history=int(history), varThreshold=float(var_threshold),
                                             detectShadows=False)
  elif impl == "mog":
    if not mog_available()["mog"]:
      raise ValueError("impl='mog' needs cv2.bgsegm (opencv-contrib-python); this OpenCV has only MOG2")
    sub = cv2.bgsegm.createBackgroundSubtractorMOG(history=int(history))
  else:
    raise ValueError(f"impl must be one of {', '.join(MOG_IMPLS)}, got {impl!r}")
  for frame in warmup:
    sub.apply(np.ascontiguousarray(frame, np.uint8))
  masks = [sub.apply(np.ascontiguousarray(frame, np.uint8)) == 255 for frame in frames]
  frames = np.asarray(frames)
  return np.stack(masks) if masks else np.zeros(frames.shape[:3], bool)


def suggestion_outcomes(actions, truth, valid=None) -> np.ndarray:
  """Whether each suggested action sequence came true: it agrees with the truth on every valid step.

  Args:
    actions: [..., k, L] int suggested sequences.
    truth: [..., L] int what the operator then did.
    valid: [..., L] bool which steps count (default all; a window with no
      valid step makes every suggestion trivially true: pass full windows).

  Returns:
    [..., k] bool.
  """
  actions, truth = np.asarray(actions), np.asarray(truth)
  if actions.shape[:-2] + actions.shape[-1:] != truth.shape:
    raise ValueError(f"actions [..., k, L] {actions.shape} do not fit truth [..., L] {truth.shape}")
  valid = np.ones(truth.shape, bool) if valid is None else np.asarray(valid, bool)
  agree = (actions == truth[..., None, :]) | ~valid[..., None, :]
  return agree.all(-1)


def prefix_events(probs, actions, valid, truth, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Calibration events on the first ``m`` actions: one per distinct m-prefix among a window's suggestions.

  A simulated operator accepts a suggestion when its first m actions are
  what it means to do (``operators.OperatorConfig.match_steps``), so the
  question a user asks of a probability is "will the next m steps be
  these?".  A suggestion's probability is that of its whole sequence; the
  probability of its m-prefix is at least the sum over the window's valid
  suggestions that share it, and that sum is the event's probability (a
  lower bound of the model's marginal: sequences outside the top k are not
  seen).  The event came true when the prefix is ``truth[:m]``.

  Args:
    probs: [N, k] suggestion probabilities.
    actions: [N, k, L] int suggested sequences.
    valid: [N, k] bool which rows are suggestions.
    truth: [N, L] int what the operator then did (full windows).
    m: prefix length, 1 <= m <= L.

  Returns:
    ``(probability [E], came_true [E] bool, window [E] int)``, events in
    window order, prefixes in first-appearance order (rank order).
  """
  probs, actions = np.asarray(probs, np.float64), np.asarray(actions)
  valid, truth = np.asarray(valid, bool), np.asarray(truth)
  if actions.ndim != 3 or probs.shape != actions.shape[:2] or valid.shape != probs.shape \
      or truth.shape != (actions.shape[0], actions.shape[2]):
    raise ValueError(f"want probs/valid [N, k], actions [N, k, L], truth [N, L]; got {probs.shape}, "
                     f"{valid.shape}, {actions.shape}, {truth.shape}")
  if not 1 <= m <= actions.shape[2]:
    raise ValueError(f"prefix length m must be in 1..{actions.shape[2]}, got {m}")
  p_out, y_out, w_out = [], [], []
  for n in range(actions.shape[0]):
    mass: dict[tuple, float] = {}
    for i in np.flatnonzero(valid[n]):
      key = tuple(int(a) for a in actions[n, i, :m])
      mass[key] = mass.get(key, 0.0) + float(probs[n, i])
    want = tuple(int(a) for a in truth[n, :m])
    for key, p in mass.items():
      p_out.append(min(p, 1.0))
      y_out.append(key == want)
      w_out.append(n)
  return np.asarray(p_out, np.float64), np.asarray(y_out, bool), np.asarray(w_out, np.int64)


def reliability_bins(probs, outcomes, n_bins: int = 10) -> dict[str, np.ndarray]:
  """Equal-width probability bins: events, mean probability and share that came true in each.

  Args:
    probs: [N] predicted probabilities in [0, 1].
    outcomes: [N] bool whether each event happened.
    n_bins: bins over [0, 1]; bin i holds [i/n, (i+1)/n), the last one also 1.

  Returns:
    ``{"edges" [n+1], "count" [n] int, "confidence" [n], "frequency" [n]}``;
    confidence and frequency are NaN in an empty bin.
  """
  probs = np.clip(np.asarray(probs, np.float64).reshape(-1), 0.0, 1.0)
  outcomes = np.asarray(outcomes, bool).reshape(-1)
  if probs.shape != outcomes.shape:
    raise ValueError(f"probs {probs.shape} and outcomes {outcomes.shape} differ in size")
  if n_bins < 1:
    raise ValueError(f"n_bins must be >= 1, got {n_bins}")
  index = np.minimum((probs * n_bins).astype(np.int64), n_bins - 1)
  count = np.bincount(index, minlength=n_bins)
  with np.errstate(invalid="ignore", divide="ignore"):
    confidence = np.bincount(index, weights=probs, minlength=n_bins) / count
    frequency = np.bincount(index, weights=outcomes.astype(np.float64), minlength=n_bins) / count
  return {"edges": np.linspace(0.0, 1.0, n_bins + 1), "count": count,
          "confidence": np.where(count > 0, confidence, np.nan), "frequency": np.where(count > 0, frequency, np.nan)}


def expected_calibration_error(probs, outcomes, n_bins: int = 10) -> float:
  """Sum over bins of (events in bin / all events) * |share true - mean probability|; NaN without events."""
  bins = reliability_bins(probs, outcomes, n_bins)
  total = bins["count"].sum()
  if total == 0:
    return float("nan")
  used = bins["count"] > 0
  gaps = np.abs(bins["frequency"][used] - bins["confidence"][used])
  return float((bins["count"][used] * gaps).sum() / total)


def _pairwise_distances(x: np.ndarray) -> np.ndarray:
  sq = (x * x).sum(1)
  return np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2.0 * x @ x.T, 0.0))


def silhouette(x, labels) -> float:
  """Mean silhouette (b - a) / max(a, b) of vectors against their labels, Euclidean.

  ``a`` is a point's mean distance to the other points of its label, ``b``
  the smallest mean distance to another label's points; a point alone in
  its label scores 0.  Near 1: tight, separate clusters; near 0: noise.

  Args:
    x: [N, D] float vectors.
    labels: [N] labels (at least two distinct).
  """
  x = np.asarray(x, np.float64)
  labels = np.asarray(labels)
  names = np.unique(labels)
  if x.ndim != 2 or len(labels) != len(x) or len(names) < 2:
    raise ValueError(f"silhouette needs x [N, D] and N labels of at least 2 kinds, got {x.shape}, {labels.shape}")
  dist = _pairwise_distances(x)
  member = labels[None, :] == names[:, None]            # [K, N]
  sizes = member.sum(1)
  mean_to = (dist @ member.T.astype(np.float64))         # [N, K] summed distances to each label's points
  own = np.searchsorted(names, labels)
  scores = np.zeros(len(x))
  for i in range(len(x)):
    if sizes[own[i]] < 2:
      continue
    a = mean_to[i, own[i]] / (sizes[own[i]] - 1)
    b = np.min(np.delete(mean_to[i] / sizes, own[i]))
    scores[i] = 0.0 if max(a, b) == 0 else (b - a) / max(a, b)
  return float(scores.mean())


def nearest_centroid_agreement(x, labels) -> float:
  """Leave-one-out share of points whose nearest label centroid is their own label's.

  Each point is held out of its own label's centroid.  Points alone in their
  label are skipped (nothing to compare with); NaN when every point is.
  Chance is about 1 / (number of labels).

  Args:
    x: [N, D] float vectors.
    labels: [N] labels.
  """
  x = np.asarray(x, np.float64)
  labels = np.asarray(labels)
  names = np.unique(labels)
  if x.ndim != 2 or len(labels) != len(x):
    raise ValueError(f"x must be [N, D] with N labels, got {x.shape} and {labels.shape}")
  member = labels[None, :] == names[:, None]
  sizes = member.sum(1)
  sums = member.astype(np.float64) @ x                   # [K, D]
  own = np.searchsorted(names, labels)
  hits, counted = 0, 0
  for i in range(len(x)):
    if sizes[own[i]] < 2:
      continue
    centroids = sums / sizes[:, None]
    centroids[own[i]] = (sums[own[i]] - x[i]) / (sizes[own[i]] - 1)
    hits += int(np.argmin(((centroids - x[i]) ** 2).sum(1)) == own[i])
    counted += 1
  return hits / counted if counted else float("nan")
