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

Every function takes plain arrays and returns Python floats (or arrays),
so it can be checked by hand (``tests/test_metrics.py``).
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
