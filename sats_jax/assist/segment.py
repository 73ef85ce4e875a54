"""Segmentation from RGB for robots whose observations carry no labels (the robot link).

The network sees RGB only, but the assistant's current ACSS state needs the
current frame's BG / RA / FG labels.  The simulated robot gives them; over the
wire only RGB arrives.  ``palette_segmenter`` labels pixels by chromaticity
(colour with the shading divided out) against the scene's known arm and object
colours: enough for the synthetic look, and a stand-in for the real crane,
where a learned segmenter belongs.
"""

from __future__ import annotations

import numpy as np

from sats_jax import actions as A
from sats_jax.world import scene as S


def _chroma(rgb) -> np.ndarray:
  rgb = np.asarray(rgb, np.float32)
  return rgb / np.maximum(rgb.sum(axis=-1, keepdims=True), 1e-6)


def palette_segmenter(scene: str = "gm", tolerance: float = 0.05, min_brightness: float = 0.12):
  """A ``frame [H, W, 3] uint8 -> labels [H, W] uint8`` function for ``scene``'s colours.

  Args:
    scene: the scene whose arm and object colours to look for.
    tolerance: largest chromaticity distance (L2) that still matches a colour.
    min_brightness: darker pixels (mean of RGB in [0, 1]) are background:
      their chromaticity is noise.
  """
  objects = np.stack([_chroma(o.rgb) for o in S.make_scene(scene).objects])
  arm = _chroma(S.RA_RGB)

  def segment(frame) -> np.ndarray:
    frame = np.asarray(frame)
    c = _chroma(frame)
    bright = frame.astype(np.float32).mean(axis=-1) / 255.0 >= min_brightness
    d_fg = np.min(np.linalg.norm(c[..., None, :] - objects, axis=-1), axis=-1)
    d_ra = np.linalg.norm(c - arm, axis=-1)
    labels = np.full(frame.shape[:2], A.BG, np.uint8)
    labels[bright & (d_ra < tolerance) & (d_ra <= d_fg)] = A.RA
    labels[bright & (d_fg < tolerance) & (d_fg < d_ra)] = A.FG
    return labels

  return segment
