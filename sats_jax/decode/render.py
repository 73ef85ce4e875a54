"""Suggestion images (the paper's Fig. 9) and the JSON form of ``Suggestions``.

``render_suggestions`` draws one row per valid suggestion, best first: the
probability at the left in a colour from black (0) to red (1), then a strip of
the ``L`` predicted frames, each the current RGB frame with the predicted FG
segment drawn over it and the action's icon at the predicted waypoint (arrows
for F B L R in the ``IMAGE_DIRECTION`` convention, marks for G D P N).  All
drawing is OpenCV on RGB uint8 arrays; files are written atomically.
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from sats_jax import fileio
from sats_jax.actions import ACTION_INDEX, ACTIONS
from sats_jax.decode.reference import segment_centroid
from sats_jax.decode.suggestions import FG_THRESHOLD, IMAGE_DIRECTION, Suggestions

SEGMENT_RGB = (0, 200, 255)   # fill of the predicted FG segment
OUTLINE_RGB = (255, 230, 0)   # its outline at the threshold
ICON_RGB = (255, 255, 255)    # action icons (drawn on a black halo)
LABEL_BG_RGB = (235, 235, 235)
GAP = 2                        # pixels between frames and rows


def probability_rgb(prob: float) -> tuple[int, int, int]:
  """Black for 0 to red for 1, as the paper colours the probabilities."""
  return (int(round(255 * float(np.clip(prob, 0.0, 1.0)))), 0, 0)


def draw_action_icon(image: np.ndarray, action: int, centre, size: int) -> None:
  """Draws the icon of ``action`` centred at ``centre`` = (x, y), in place.

  Args:
    image: [H, W, 3] uint8 RGB canvas.
    action: index into G F B L R D P N.
    centre: (x, y) pixel.
    size: icon size in pixels.
  """
  x, y = int(round(centre[0])), int(round(centre[1]))
  half = max(3, size // 2)
  thick = max(1, size // 10)
  letter = ACTIONS[action]
  for colour, width in (((0, 0, 0), thick + 2), (ICON_RGB, thick)):
    if letter in "FBLR":
      d_row, d_col = IMAGE_DIRECTION[action]
      tail = (int(x - d_col * half), int(y - d_row * half))
      head = (int(x + d_col * half), int(y + d_row * half))
      cv2.arrowedLine(image, tail, head, colour, width, cv2.LINE_AA, tipLength=0.45)
    elif letter == "G":  # grip: a filled dot in a ring
      cv2.circle(image, (x, y), half, colour, width, cv2.LINE_AA)
      cv2.circle(image, (x, y), max(1, half // 3), colour, -1, cv2.LINE_AA)
    elif letter == "D":  # drop: a ring with a cross
      cv2.circle(image, (x, y), half, colour, width, cv2.LINE_AA)
      r = int(half * 0.6)
      cv2.line(image, (x - r, y - r), (x + r, y + r), colour, width, cv2.LINE_AA)
      cv2.line(image, (x - r, y + r), (x + r, y - r), colour, width, cv2.LINE_AA)
    else:  # P / N: a ring with + / -
      cv2.circle(image, (x, y), half, colour, width, cv2.LINE_AA)
      r = int(half * 0.6)
      cv2.line(image, (x - r, y), (x + r, y), colour, width, cv2.LINE_AA)
      if letter == "P":
        cv2.line(image, (x, y - r), (x, y + r), colour, width, cv2.LINE_AA)


def draw_frame(frame_rgb: np.ndarray, fg: np.ndarray, action: int, waypoint, scale: int,
               threshold: float = FG_THRESHOLD) -> np.ndarray:
  """One predicted frame: the RGB frame, the FG segment over it, the action icon.

  Args:
    frame_rgb: [H, W, 3] uint8 current frame.
    fg: [H, W] predicted FG likelihood.
    action: the action of this frame (index into G F B L R D P N).
    waypoint: (row, col) of the segment's centroid.
    scale: integer upscaling of the frame.
    threshold: segment threshold for the outline.

  Returns:
    [H * scale, W * scale, 3] uint8.
  """
  height, width = fg.shape
  size = (width * scale, height * scale)
  base = cv2.resize(frame_rgb, size, interpolation=cv2.INTER_NEAREST).astype(np.float32)
  alpha = cv2.resize(np.clip(fg, 0, 1).astype(np.float32), size, interpolation=cv2.INTER_LINEAR)
  alpha = 0.8 * alpha[..., None]
  out = (base * (1 - alpha) + np.array(SEGMENT_RGB, np.float32) * alpha).astype(np.uint8)
  mask = cv2.resize((fg > threshold).astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
  contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
  cv2.drawContours(out, contours, -1, OUTLINE_RGB, max(1, scale // 2), cv2.LINE_AA)
  centre = ((waypoint[1] + 0.5) * scale, (waypoint[0] + 0.5) * scale)
  draw_action_icon(out, int(action), centre, max(8, min(height, width) * scale // 8))
  return out


def _label(text: str, colour, height: int, width: int) -> np.ndarray:
  panel = np.full((height, width, 3), LABEL_BG_RGB, np.uint8)
  font_scale = max(0.35, min(height / 70.0, width / 110.0))
  thick = max(1, int(round(font_scale * 1.5)))
  (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, thick)
  origin = (max(0, (width - tw) // 2), (height + th) // 2)
  cv2.putText(panel, text, origin, cv2.FONT_HERSHEY_SIMPLEX, font_scale, colour, thick, cv2.LINE_AA)
  return panel


def _row(frame_rgb, images, actions, waypoints, label, colour, scale, label_width, threshold):
  panels = [_label(label, colour, frame_rgb.shape[0] * scale, label_width)]
  for fg, action, waypoint in zip(images, actions, waypoints):
    panels.append(np.full((frame_rgb.shape[0] * scale, GAP, 3), 255, np.uint8))
    panels.append(draw_frame(frame_rgb, fg, action, waypoint, scale, threshold))
  return np.concatenate(panels, axis=1)


def _ground_truth_waypoints(images, threshold, start):
  waypoints, previous = [], start
  for fg in images:
    previous = segment_centroid(fg, previous, threshold)
    waypoints.append(previous)
  return np.stack(waypoints)


def render_suggestions(frame_rgb, suggestions: Suggestions, scale: int = 3, ground_truth=None,
                       threshold: float = FG_THRESHOLD) -> np.ndarray:
  """The suggestion list as an image: one row per valid suggestion, best first.

  Args:
    frame_rgb: [H, W, 3] uint8 current RGB frame.
    suggestions: one robot's ``Suggestions`` (NumPy or JAX arrays).
    scale: integer upscaling of each frame.
    ground_truth: optional ``(actions [L], images [L, H, W])`` of what really
      happened (actions as indices or letters), drawn as a first row "GT".
    threshold: FG segment threshold of the outlines.

  Returns:
    [rows * (H * scale + GAP) - GAP, label + L * (W * scale + GAP), 3] uint8 RGB.
  """
  frame_rgb = np.asarray(frame_rgb, np.uint8)
  if frame_rgb.ndim != 3 or frame_rgb.shape[-1] != 3:
    raise ValueError(f"frame_rgb must be [H, W, 3] uint8, got {frame_rgb.shape}")
  actions = np.asarray(suggestions.actions)
  probs = np.asarray(suggestions.probs)
  images = np.asarray(suggestions.images)
  waypoints = np.asarray(suggestions.waypoints)
  valid = np.asarray(suggestions.valid)
  if actions.ndim != 2:
    raise ValueError(f"render one robot's suggestions ([k, L] actions), got {actions.shape}")
  height, width = frame_rgb.shape[:2]
  if images.shape[-2:] != (height, width):
    raise ValueError(f"images are {images.shape[-2:]} but the frame is {(height, width)}")
  length = actions.shape[1]
  label_width = max(48, 14 * scale + 20)
  rows = []
  if ground_truth is not None:
    gt_actions, gt_images = ground_truth
    gt_actions = [ACTION_INDEX[a.upper()] if isinstance(a, str) else int(a) for a in gt_actions]
    gt_images = np.asarray(gt_images, np.float32)
    start = np.array([(height - 1) / 2, (width - 1) / 2])
    rows.append(_row(frame_rgb, gt_images, gt_actions, _ground_truth_waypoints(gt_images, threshold, start),
                     "GT", (0, 0, 160), scale, label_width, threshold))
  for i in np.flatnonzero(valid):
    rows.append(_row(frame_rgb, images[i], actions[i], waypoints[i], f"{probs[i]:.2f}",
                     probability_rgb(probs[i]), scale, label_width, threshold))
  strip_width = label_width + length * (width * scale + GAP)
  if not rows:
    rows.append(np.concatenate([
        _label("none", (0, 0, 0), height * scale, label_width),
        np.full((height * scale, strip_width - label_width, 3), 255, np.uint8)], axis=1))
  out = []
  for n, row in enumerate(rows):
    if n:
      out.append(np.full((GAP, strip_width, 3), 255, np.uint8))
    out.append(row)
  return np.concatenate(out, axis=0)


def save_suggestions_png(path: str | os.PathLike, frame_rgb, suggestions: Suggestions, **kwargs) -> np.ndarray:
  """Renders ``suggestions`` and writes the PNG atomically; returns the image."""
  image = render_suggestions(frame_rgb, suggestions, **kwargs)
  fileio.write_png(path, image)
  return image


def suggestions_to_json(suggestions: Suggestions, include_images: bool = True) -> dict:
  """``Suggestions`` as a dict of (nested) lists, ready for ``json.dumps``.

  Args:
    suggestions: NumPy or JAX ``Suggestions`` (any batch shape).
    include_images: whether to include the ``images`` field (k * L * H * W floats).

  Returns:
    ``{"actions", "probs", "waypoints", "valid"[, "images"]}`` of Python
    ints, floats and bools, in the shapes of the fields.
  """
  out = {
      "actions": np.asarray(suggestions.actions).astype(int).tolist(),
      "probs": np.asarray(suggestions.probs, np.float64).tolist(),
      "waypoints": np.asarray(suggestions.waypoints, np.float64).tolist(),
      "valid": np.asarray(suggestions.valid).astype(bool).tolist(),
  }
  if include_images:
    out["images"] = np.asarray(suggestions.images, np.float64).tolist()
  return out
