"""What a training run shows and leaves behind: the progress bar, ``metrics.jsonl``, the curve PNG.

``metrics.jsonl`` has one JSON record per line: ``{"split": "train", "step",
"loss", "action_accuracy", ..., "samples_per_s"}`` every ``log_every`` steps and
``{"split": "eval", "step", ...evaluate.summarize...}`` after each evaluation.
A resumed run first drops the records past its checkpoint (they belong to the
steps it will redo), so the file always reads as one run.  ``training_curve.png``
is drawn with OpenCV (matplotlib is not a dependency): the train and held-out
loss on the left, the accuracies and FG Dice on the right.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from sats_jax import fileio

METRICS_FILE = "metrics.jsonl"
CURVE_FILE = "training_curve.png"


class Progress:
  """A one-line progress bar on stderr (a line per update when stderr is not a terminal)."""

  def __init__(self, total: int, enabled: bool = True, stream=None, width: int = 24):
    self.total = max(total, 1)
    self.enabled = enabled
    self.stream = stream or sys.stderr
    self.width = width
    self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
    self.start = time.perf_counter()

  def update(self, step: int, metrics: dict, samples_per_s: float | None) -> None:
    if not self.enabled:
      return
    filled = int(self.width * min(step, self.total) / self.total)
    bar = "#" * filled + "." * (self.width - filled)
    rate = f"{samples_per_s:8.1f} samples/s" if samples_per_s else ""
    line = (f"[{bar}] {step}/{self.total} loss {metrics.get('loss', float('nan')):.4f} "
            f"action acc {metrics.get('action_accuracy', float('nan')):.3f} {rate}")
    if self.tty:
      self.stream.write("\r" + line)
    else:
      self.stream.write(line + "\n")
    self.stream.flush()

  def message(self, text: str) -> None:
    if self.enabled:
      self.stream.write(("\n" if self.tty else "") + text + "\n")
      self.stream.flush()

  def close(self) -> None:
    if self.enabled and self.tty:
      self.stream.write("\n")
      self.stream.flush()


def read_metrics(workdir: str | os.PathLike) -> list[dict]:
  """The records of ``metrics.jsonl`` (a torn last line, from a kill, is skipped)."""
  path = Path(workdir) / METRICS_FILE
  if not path.exists():
    return []
  records = []
  for line in path.read_text().splitlines():
    try:
      records.append(json.loads(line))
    except ValueError:
      continue
  return records


def truncate_metrics(workdir: str | os.PathLike, last_step: int) -> None:
  """Keeps only the records of steps <= ``last_step`` (atomically)."""
  path = Path(workdir) / METRICS_FILE
  if not path.exists():
    return
  kept = [r for r in read_metrics(workdir) if int(r.get("step", 0)) <= last_step]
  fileio.write_bytes(path, "".join(json.dumps(r) + "\n" for r in kept).encode())


def append_metrics(workdir: str | os.PathLike, record: dict) -> None:
  with open(Path(workdir) / METRICS_FILE, "a", encoding="utf-8") as f:
    f.write(json.dumps(record, allow_nan=True) + "\n")


# --- the curve ----------------------------------------------------------------------------

_COLORS = {  # BGR
    "train loss": (200, 120, 30), "eval loss": (40, 40, 220),
    "train action acc": (200, 120, 30), "eval action acc": (40, 40, 220),
    "eval ACSS pixel acc": (40, 160, 40), "eval FG dice": (160, 40, 160),
}


def _panel(series: dict[str, tuple[np.ndarray, np.ndarray]], title: str, size=(400, 520), log_y=False,
           y_range=None) -> np.ndarray:
  import cv2  # pylint: disable=g-import-not-at-top
  h, w = size
  img = np.full((h, w, 3), 255, np.uint8)
  left, right, top, bottom = 60, 12, 28, 40
  cv2.putText(img, title, (left, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
  cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
  pts = {k: (x, y) for k, (x, y) in series.items() if len(x)}
  ys = [y[np.isfinite(y)] for _, y in pts.values()]
  ys = [y for y in ys if len(y)]
  if not pts or not ys:
    return img
  xs = np.concatenate([x for x, _ in pts.values()])
  x0, x1 = float(xs.min()), float(max(xs.max(), xs.min() + 1))
  yall = np.concatenate(ys)
  if log_y:
    yall = np.log10(np.maximum(yall, 1e-6))
  y0, y1 = (float(yall.min()), float(yall.max())) if y_range is None else y_range
  if y1 - y0 < 1e-9:
    y0, y1 = y0 - 0.5, y1 + 0.5
  to_px = lambda x, y: (int(left + (x - x0) / (x1 - x0) * (w - left - right)),
                        int(h - bottom - (y - y0) / (y1 - y0) * (h - top - bottom)))
  for frac in (0.0, 0.5, 1.0):
    yv = y0 + frac * (y1 - y0)
    _, py = to_px(x0, yv)
    label = f"{10 ** yv:.3g}" if log_y else f"{yv:.2f}"
    cv2.putText(img, label, (4, py + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
  for xv in (x0, x1):
    px, _ = to_px(xv, y0)
    cv2.putText(img, f"{int(xv)}", (max(px - 12, 0), h - bottom + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                (0, 0, 0), 1, cv2.LINE_AA)
  cv2.putText(img, "step", (w // 2 - 12, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
  for i, (name, (x, y)) in enumerate(pts.items()):
    keep = np.isfinite(y)
    x, y = x[keep], y[keep]
    if log_y:
      y = np.log10(np.maximum(y, 1e-6))
    color = _COLORS.get(name, (0, 0, 0))
    poly = np.array([to_px(a, b) for a, b in zip(x, y)], np.int32)
    if len(poly) > 1:
      cv2.polylines(img, [poly], False, color, 1, cv2.LINE_AA)
    for p in poly[-1:] if len(poly) > 30 else poly:
      cv2.circle(img, tuple(int(v) for v in p), 2, color, -1)
    cv2.putText(img, name, (w - right - 170, top + 16 + 14 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.4, color, 1,
                cv2.LINE_AA)
  return img


def plot_curves(records: list[dict], path: str | os.PathLike) -> None:
  """Writes the training curve PNG from ``metrics.jsonl`` records."""
  def series(split, key):
    rows = [(r["step"], r.get(key, math.nan)) for r in records if r.get("split") == split]
    return (np.array([a for a, _ in rows], np.float64), np.array([b for _, b in rows], np.float64))

  loss = _panel({"train loss": series("train", "loss"), "eval loss": series("eval", "loss")},
                "loss (eq. 5)", log_y=True)
  acc = _panel({"train action acc": series("train", "action_accuracy"),
                "eval action acc": series("eval", "action_accuracy"),
                "eval ACSS pixel acc": series("eval", "acss_pixel_accuracy"),
                "eval FG dice": series("eval", "fg_dice")},
               "accuracy", y_range=(0.0, 1.0))
  fileio.write_png(path, np.concatenate([loss, acc], axis=1)[..., ::-1])
