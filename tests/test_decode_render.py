"""Tests of the suggestion images and their JSON form (NumPy only, no jit)."""

from __future__ import annotations

import json
import os

import cv2
import numpy as np

from sats_jax.decode import render, save_suggestions_png, suggestions_to_json
from sats_jax.decode.suggestions import Suggestions


def two_suggestions(height=8, width=10, length=3):
  """Two valid rows (probabilities 1 and 0) and one invalid row."""
  images = np.zeros((3, length, height, width), np.float32)
  images[:2, :, 2:5, 3:7] = 0.9
  waypoints = np.zeros((3, length, 2), np.float32)
  waypoints[:2] = [3.0, 4.5]
  return Suggestions(
      actions=np.array([[0, 1, 3], [4, 5, 6], [-1, -1, -1]], np.int32),
      probs=np.array([1.0, 0.0, 0.0], np.float32),
      images=images, waypoints=waypoints, valid=np.array([True, True, False]))


def frame(height=8, width=10):
  return np.full((height, width, 3), 90, np.uint8)


def test_layout_one_row_per_valid_suggestion():
  scale = 3
  image = render.render_suggestions(frame(), two_suggestions(), scale=scale)
  label = max(48, 14 * scale + 20)
  assert image.dtype == np.uint8
  assert image.shape == (2 * 8 * scale + render.GAP, label + 3 * (10 * scale + render.GAP), 3)


def test_probability_colour_black_to_red():
  assert render.probability_rgb(0.0) == (0, 0, 0)
  assert render.probability_rgb(1.0) == (255, 0, 0)
  assert render.probability_rgb(0.5) == (128, 0, 0)
  image = render.render_suggestions(frame(), two_suggestions(), scale=4)
  row = 8 * 4
  label = image[:, :60]
  red_top = (label[:row, :, 0] > 150) & (label[:row, :, 1] < 80)
  red_bottom = (label[row:, :, 0] > 150) & (label[row:, :, 1] < 80)
  assert red_top.sum() > 5 and red_bottom.sum() == 0  # p=1 is red, p=0 black


def test_segment_and_icon_are_drawn():
  image = render.draw_frame(frame(), two_suggestions().images[0, 0], 1, (3.0, 4.5), scale=4)
  assert image.shape == (32, 40, 3)
  assert (image != 90).any(axis=-1)[8:20, 12:28].mean() > 0.5   # the segment is coloured
  assert (image == 90).all(axis=-1)[26:, :6].all()              # the background is not


def test_ground_truth_row_and_empty_list():
  s = two_suggestions()
  with_gt = render.render_suggestions(frame(), s, scale=2, ground_truth=("GFL", s.images[0]))
  assert with_gt.shape[0] == 3 * 16 + 2 * render.GAP
  none = s.replace(valid=np.zeros(3, bool))
  assert render.render_suggestions(frame(), none, scale=2).shape[0] == 16


def test_png_is_written_atomically(tmp_path):
  path = tmp_path / "suggestions.png"
  image = save_suggestions_png(path, frame(), two_suggestions(), scale=2)
  back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
  np.testing.assert_array_equal(back, image)
  assert os.listdir(tmp_path) == ["suggestions.png"]


def test_json_round_trip():
  s = two_suggestions()
  data = json.loads(json.dumps(suggestions_to_json(s)))
  assert set(data) == {"actions", "probs", "images", "waypoints", "valid"}
  np.testing.assert_array_equal(data["actions"], s.actions)
  np.testing.assert_allclose(data["probs"], s.probs)
  np.testing.assert_allclose(data["images"], s.images)
  np.testing.assert_allclose(data["waypoints"], s.waypoints)
  assert data["valid"] == [True, True, False]
  assert "images" not in suggestions_to_json(s, include_images=False)
