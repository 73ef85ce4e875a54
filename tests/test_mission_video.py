"""The mission video's frame: the camera beside a readable suggestion list, one size for every frame."""

from __future__ import annotations

import numpy as np
import pytest

from sats_jax.assist.video import MARGIN, MissionVideo
from sats_jax.decode import render
from sats_jax.decode.suggestions import Suggestions


def suggestions(k=5, length=20, size=16, steps=False):
  """k rows R R R D ...: each runs 4 steps; with ``steps``, P(first m right) 0.95 0.92 0.6 0.5 (n* = 2)."""
  actions = np.full((k, length), 4, np.int32)
  actions[:, 3] = 5
  images = np.zeros((k, length, size, size), np.float32)
  images[..., 6:9, 6:9] = 0.9
  waypoints = np.full((k, length, 2), 7.0, np.float32)
  step_probs = np.zeros((k, length), np.float32)
  step_probs[:, :4] = [0.95, 0.92, 0.6, 0.5]
  return Suggestions(actions=actions, probs=np.linspace(0.4, 0.05, k).astype(np.float32), images=images,
                     waypoints=waypoints, valid=np.ones(k, bool), step_probs=step_probs if steps else None)


def camera(size=16):
  rng = np.random.default_rng(0)
  return rng.integers(30, 200, (size, size, 3), dtype=np.uint8)


def test_frames_have_one_even_size_and_the_list_at_full_resolution():
  video = MissionVideo((16, 16), rows=5, steps=10)
  full = video.list_image(camera(), suggestions(), accepted=2)
  short = video.list_image(camera(), suggestions(k=2))
  assert full.shape[1] == short.shape[1] == video.list_width          # the fixed column count: one width
  assert video.list_width == render.LABEL_WIDTH + 10 * (128 + render.GAP)   # frames at 128 px, not scaled down
  frames = [video.frame(camera(), [("task 1/1", (0, 0, 0))], panel) for panel in (full, short, None)]
  assert {f.shape for f in frames} == {(video.height, video.width, 3)}
  assert video.height % 2 == 0 and video.width % 2 == 0
  # the camera, nearest-neighbour upscaled, at the top left; the list beside it, pixel for pixel
  big = np.repeat(np.repeat(camera(), video.camera_scale, 0), video.camera_scale, 1)
  np.testing.assert_array_equal(frames[0][MARGIN:MARGIN + big.shape[0], MARGIN:MARGIN + big.shape[1]], big)
  x = MARGIN + video.camera_width + 2 * MARGIN
  np.testing.assert_array_equal(frames[0][MARGIN:MARGIN + full.shape[0], x:x + full.shape[1]], full)


def test_no_empty_half():
  video = MissionVideo((16, 16), rows=5, steps=10)
  frame = video.frame(camera(), [("step 3: MANUAL R", (0, 0, 0))], video.list_image(camera(), suggestions()))
  inked = (frame < 250).any(axis=-1)
  half = frame.shape[1] // 2
  assert inked[:, :half].mean() > 0.4 and inked[:, half:].mean() > 0.4
  assert inked.any(axis=0).mean() > 0.95               # hardly a pixel column left white


def test_bad_sizes_are_refused():
  video = MissionVideo((16, 16), rows=2, steps=4)
  with pytest.raises(ValueError, match="does not fit"):
    video.frame(camera(), [], video.list_image(camera(), suggestions(k=5)))
  with pytest.raises(ValueError, match="sized for"):
    video.frame(camera(8), [], None)


def test_lists_with_confidence_strips_fill_the_space_for_lists():
  video = MissionVideo((16, 16), rows=5, steps=10, confidence=0.9)
  panel = video.list_image(camera(), suggestions(steps=True), accepted=1, accepted_steps=3)
  room = video.height - 2 * MARGIN - video.legend.shape[0]
  assert room - render.GAP <= panel.shape[0] <= room                  # five rows with their strips: the list's space
  assert panel.shape[0] == video.list_image(camera(), suggestions()).shape[0] + 5 * render.STRIP_HEIGHT
  frame = video.frame(camera(), [("step 3: AUTONOMOUS R", (0, 140, 50))], panel)
  assert frame.shape == (video.height, video.width, 3)
  # the strips' cells are coloured: P 0.95 red, not the panel's grey or white
  x = MARGIN + video.camera_width + 2 * MARGIN + render.LABEL_WIDTH
  y = MARGIN + render.HEADER_HEIGHT + 16 * 8 + render.LETTER_HEIGHT + render.STRIP_HEIGHT // 2
  cell = frame[y - 5:y + 5, x + 100:x + 120].reshape(-1, 3).astype(int)
  assert (np.abs(cell - np.array(render.probability_rgb(0.95))).sum(-1) <= 3).mean() > 0.9
