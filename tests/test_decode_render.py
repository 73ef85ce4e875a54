"""Tests of the suggestion images and their JSON form (NumPy only, no jit)."""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest

from sats_jax.actions import ACTIONS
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


def _rows_top(scale, height=8):
  """The y of each row's top in an image of ``two_suggestions`` (no ground truth)."""
  row_h = height * scale + render.LETTER_HEIGHT
  return [render.HEADER_HEIGHT + n * (row_h + render.GAP) for n in range(2)], row_h


def test_layout_one_row_per_valid_suggestion_at_128_px_per_frame():
  assert render.frame_scale(8, 10) == 16 and render.frame_scale(16, 16) == 8 and render.frame_scale(64, 64) == 2
  image = render.render_suggestions(frame(), two_suggestions(), legend=False)
  s = 16
  assert image.dtype == np.uint8
  assert image.shape == (render.HEADER_HEIGHT + 2 * (8 * s + render.LETTER_HEIGHT) + render.GAP,
                         render.LABEL_WIDTH + 3 * (10 * s + render.GAP), 3)
  with_legend = render.render_suggestions(frame(), two_suggestions())
  assert with_legend.shape[1] == image.shape[1] and with_legend.shape[0] > image.shape[0] + 40


def test_columns_are_the_longest_run_plus_a_little_capped():
  length = 20
  actions = np.full((2, length), 4, np.int32)            # R R R ...
  actions[0, 3] = 5                                       # row 0: R R R D (runs 4)
  actions[1, 1] = 5                                       # row 1: R D (runs 2)
  s = Suggestions(actions=actions, probs=np.array([0.6, 0.3], np.float32),
                  images=np.zeros((2, length, 8, 10), np.float32), waypoints=np.zeros((2, length, 2), np.float32),
                  valid=np.array([True, True]))
  views, columns = render.row_views(s)
  assert columns == 4 + render.EXTRA_STEPS
  assert [v.runs for v in views] == [4, 2] and [v.letters() for v in views] == ["RRRD", "RD"]
  assert [v.rank for v in views] == ["#1", "#2"]
  assert render.row_views(s.replace(actions=np.full((2, length), 4, np.int32)))[1] == render.MAX_STEPS
  assert render.row_views(s, steps=3)[1] == 3
  assert render.row_views(s, executable=[1, 1])[1] == 1 + render.EXTRA_STEPS


def _plan_oracle(letters: str, times: str = "x") -> str:
  """Runs of one letter by regular expression: the oracle of ``render.plan_text``."""
  import re  # pylint: disable=g-import-not-at-top
  return " ".join(m.group(1) + (f"{times}{len(m.group(0))}" if len(m.group(0)) > 1 else "")
                  for m in re.finditer(r"(.)\1*", letters))


@pytest.mark.parametrize("letters", ["G", "GFFFFFFFFFRRRRRRRRRRRD", "RRRR", "GRDRRR", "GPPFFNBBBBLD"])
def test_plan_text_is_the_runs_of_one_letter(letters):
  actions = [ACTIONS.index(a) for a in letters]
  assert render.plan_text(actions) == _plan_oracle(letters)
  assert render.plan_text(actions, times="\u00d7") == _plan_oracle(letters, "\u00d7")
  assert render.plan_text(actions + [-1, -1, 4]) == _plan_oracle(letters)   # padding ends the plan
  assert render.plan_text(letters, "\u00d7") == _plan_oracle(letters, "\u00d7")   # letters, as the demo logs them


def test_plan_text_refuses_what_is_no_plan():
  assert render.plan_text([]) == render.plan_text("") == ""
  with pytest.raises(ValueError, match="'X' is no action"):
    render.plan_text("GFFX")
  with pytest.raises(ValueError, match="past the last action"):
    render.plan_text([1, len(ACTIONS)])
  with pytest.raises(ValueError, match="one row"):
    render.plan_text([[1, 1], [1, 2]])


def test_a_plan_too_long_for_the_panel_loses_whole_runs_not_digits(monkeypatch):
  plan = " ".join(f"{a}x1{n}" for n, a in enumerate("FRBLFRBLFRBL"))       # 12 runs of 10-19 steps
  written, put = [], render._put
  monkeypatch.setattr(render, "_put", lambda image, text, *a, **k: (written.append(text), put(image, text, *a, **k)))
  narrow = np.full((30, 120, 3), 255, np.uint8)
  render._fit(narrow, plan, 2, 20, 0.55, 110)
  assert (narrow < 128).any() and not (narrow[:, 113:] < 128).any()       # drawn, within its width
  assert written[-1].endswith(" ..") and plan.startswith(written[-1][:-3] + " ")   # whole runs kept, the rest cut


def test_rows_that_look_alike_in_the_shown_columns_differ_in_their_plan():
  length = 20
  actions = np.full((2, length), 4, np.int32)             # R x20
  actions[:, :9] = 1                                       # F x9 then R
  actions[1, 9] = 1                                        # row 1: F x10 R x10
  s = Suggestions(actions=actions, probs=np.array([0.03, 0.03], np.float32),
                  images=np.zeros((2, length, 8, 10), np.float32), waypoints=np.zeros((2, length, 2), np.float32),
                  valid=np.array([True, True]))
  views, columns = render.row_views(s, steps=8)
  assert [v.letters() for v in views] == ["FFFFFFFF"] * 2                  # the same in the 8 columns shown
  assert [v.plan for v in views] == ["Fx9 Rx11", "Fx10 Rx10"]
  image = render.render_suggestions(frame(), s, legend=False, steps=8)
  (top0, top1), row_h = _rows_top(16)
  # the panels' plan line (under the bar, above the note): ranks aside, only the plans tell the rows apart
  lines = [image[t + 104:t + 126, :render.LABEL_WIDTH].astype(int) for t in (top0, top1)]
  assert all((line < 200).any() for line in lines)                          # text on both
  assert not np.array_equal(lines[0], lines[1])


def test_probability_colour_is_visible_from_zero_and_distinct():
  colours = [np.array(render.probability_rgb(p)) for p in (0.0, 0.05, 0.15, 0.5, 1.0)]
  for c in colours:
    assert c.max() - c.min() > 100                        # saturated: never black, white or grey
  for a, b in zip(colours, colours[1:]):
    assert np.abs(a - b).sum() > 20                       # the old black-to-red scale was black up to 0.15
  assert render.probability_rgb(1.0) == render.PROBABILITY_STOPS[-1][1]
  assert render.probability_rgb(0.0) == render.PROBABILITY_STOPS[0][1]


def _bar_fill(image, top):
  """Pixels of the probability bar's fill in the label panel of the row at ``top``."""
  bar = image[top + 84:top + 96, 11:render.LABEL_WIDTH - 15].astype(int)
  return ((np.abs(bar - np.array(render.BAR_TRACK_RGB)).sum(-1) > 30)).sum(axis=1).max()


def test_probability_bar_length_follows_the_probability_shown():
  tops, _ = _rows_top(16)
  width = render.LABEL_WIDTH - 24
  image = render.render_suggestions(frame(), two_suggestions(), legend=False)
  assert abs(_bar_fill(image, tops[0]) - width) <= 2       # p = 1: full
  assert _bar_fill(image, tops[1]) <= 3                     # p = 0: a sliver (the colour shows)
  calibrated = render.render_suggestions(frame(), two_suggestions(), probs=np.array([0.5, 0.25, 0.0]), legend=False)
  assert abs(_bar_fill(calibrated, tops[0]) - width / 2) <= 2
  assert abs(_bar_fill(calibrated, tops[1]) - width / 4) <= 2
  with pytest.raises(ValueError, match="probs must be one per row"):
    render.render_suggestions(frame(), two_suggestions(), probs=np.array([0.5, 0.5]))


def test_accepted_row_is_framed_and_steps_not_run_are_faded():
  tops, row_h = _rows_top(16)
  image = render.render_suggestions(frame(), two_suggestions(), accepted=1, legend=False)
  green = np.all(image == render.ACCEPTED_RGB, axis=-1)
  assert green[tops[1] + 1, :].mean() > 0.95 and green[tops[1]:tops[1] + row_h, 1].mean() > 0.95
  assert green[tops[0] + 1, :].mean() < 0.05
  # row 1 is R D P: accepting runs R D, so its third frame is faded (lighter than its first).
  cell = 10 * 16 + render.GAP
  first = image[tops[1] + 100:tops[1] + 120, render.LABEL_WIDTH:render.LABEL_WIDTH + 20]
  third = image[tops[1] + 100:tops[1] + 120, render.LABEL_WIDTH + 2 * cell:render.LABEL_WIDTH + 2 * cell + 20]
  assert (first == 90).all() and third.mean() > 90 + 80


def test_step_numbers_on_top_and_letters_under_each_frame():
  tops, row_h = _rows_top(16)
  image = render.render_suggestions(frame(), two_suggestions(), legend=False)
  cell = 10 * 16 + render.GAP
  for j in range(3):
    x = render.LABEL_WIDTH + j * cell
    assert (image[:render.HEADER_HEIGHT, x:x + cell].min(axis=-1) < 80).sum() > 20       # a step number
    letters = image[tops[0] + 8 * 16:tops[0] + row_h, x:x + cell]
    assert (letters.min(axis=-1) < 80).sum() > 30                                        # an action letter
  # the ground truth row is shorter than the columns: nothing under its missing frame
  s = two_suggestions()
  gt = render.render_suggestions(frame(), s, ground_truth=("GF", s.images[0]), legend=False)
  x = render.LABEL_WIDTH + 2 * cell
  assert (gt[tops[0] + 8 * 16:tops[0] + row_h, x:x + cell] == 255).all()


def test_segment_and_icon_are_drawn():
  image = render.draw_frame(frame(), two_suggestions().images[0, 0], 1, (3.0, 4.5), scale=4)
  assert image.shape == (32, 40, 3)
  assert (image != 90).any(axis=-1)[8:20, 12:28].mean() > 0.5   # the segment is coloured
  assert (image == 90).all(axis=-1)[26:, :6].all()              # the background is not


def test_ground_truth_row_and_empty_list():
  s = two_suggestions()
  plain = render.render_suggestions(frame(), s, legend=False)
  with_gt = render.render_suggestions(frame(), s, ground_truth=("GFL", s.images[0]), legend=False)
  assert with_gt.shape[0] == plain.shape[0] + 8 * 16 + render.LETTER_HEIGHT + render.GAP
  none = s.replace(valid=np.zeros(3, bool))
  assert render.render_suggestions(frame(), none, legend=False).shape[0] == (
      render.HEADER_HEIGHT + 8 * 16 + render.LETTER_HEIGHT)


def test_legend_wraps_to_the_width():
  narrow, wide = render.draw_legend(400), render.draw_legend(3000)
  assert narrow.shape[1] == 400 and wide.shape[1] == 3000 and narrow.shape[0] > wide.shape[0]
  assert (wide.min(axis=-1) < 80).mean() > 0.005


def test_png_is_written_atomically(tmp_path):
  path = tmp_path / "suggestions.png"
  image = save_suggestions_png(path, frame(), two_suggestions())
  back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
  np.testing.assert_array_equal(back, image)
  assert os.listdir(tmp_path) == ["suggestions.png"]


def test_json_round_trip():
  s = two_suggestions()
  data = json.loads(json.dumps(suggestions_to_json(s)))
  assert set(data) == {"actions", "probs", "images", "waypoints", "valid", "step_probs", "step_probs_raw",
                       "accept_steps"}
  assert data["step_probs"] is data["step_probs_raw"] is data["accept_steps"] is None   # built without them
  np.testing.assert_array_equal(data["actions"], s.actions)
  np.testing.assert_allclose(data["probs"], s.probs)
  np.testing.assert_allclose(data["images"], s.images)
  np.testing.assert_allclose(data["waypoints"], s.waypoints)
  assert data["valid"] == [True, True, False]
  assert "images" not in suggestions_to_json(s, include_images=False)


# --- the accept length n* and the confidence strip ---------------------------------------------------

def steps_suggestions(height=8, width=10):
  """Row 0: G R R R D (then D), P(first m) 0.99 0.95 0.93 0.6 0.5: n* = 3 of 5 to the drop.
  Row 1: F x6 (no drop), 0.8 0.5 ...: n* = 0.  Row 2: invalid."""
  letters = ["GRRRDD", "FFFFFF"]
  actions = np.array([[ACTIONS.index(a) for a in row] for row in letters] + [[-1] * 6], np.int32)
  step_probs = np.array([[0.99, 0.95, 0.93, 0.6, 0.5, 0.0], [0.8, 0.5, 0.4, 0.3, 0.2, 0.1], [0.0] * 6])
  return Suggestions(actions=actions, probs=np.array([0.5, 0.1, 0.0], np.float32),
                     images=np.zeros((3, 6, height, width), np.float32), waypoints=np.zeros((3, 6, 2), np.float32),
                     valid=np.array([True, True, False]), step_probs=step_probs.astype(np.float32))


def test_accept_steps_is_the_longest_prefix_at_the_confidence():
  from sats_jax.assist import calibration as CAL  # pylint: disable=g-import-not-at-top
  from sats_jax.decode import suggestions as SU  # pylint: disable=g-import-not-at-top
  s = steps_suggestions()
  assert SU.accept_steps(s.step_probs).tolist() == [3, 0, 0]
  assert SU.accept_steps(s.step_probs, 0.5).tolist() == [5, 2, 0]
  assert SU.accept_steps(s.step_probs, 0.0).tolist() == [5, 6, 0]      # P 0 past a row's end never counts
  assert render.CONFIDENCE == CAL.CONFIDENCE and CAL.accept_steps is SU.accept_steps   # one n*, one default


def test_rows_carry_their_step_probabilities_and_n_star():
  views, columns = render.row_views(steps_suggestions())
  assert [(v.runs, v.accept, v.plain_steps) for v in views] == [(5, 3, 3), (6, 0, 0)]
  assert views[0].accept_prob == pytest.approx(0.93) and views[1].accept_prob is None
  np.testing.assert_allclose(views[0].step_probs, [0.99, 0.95, 0.93, 0.6, 0.5, 0.0], atol=1e-6)
  given, _ = render.row_views(steps_suggestions(), accept_steps=[1, 9, 0])
  assert [v.accept for v in given] == [1, 6]                                   # n* never past the run
  assert [v.accept for v in render.row_views(steps_suggestions(), confidence=0.5)[0]] == [5, 2]
  three_dof, _ = render.row_views(steps_suggestions(), executable=[2, 6, 0])
  assert three_dof[0].accept == 2 and three_dof[0].step_probs[2:].max() == 0   # nothing past what runs
  with pytest.raises(ValueError, match="accept_steps must be one count per row"):
    render.row_views(steps_suggestions(), accept_steps=[1, 2])
  old, _ = render.row_views(two_suggestions())
  assert old[0].accept is None and old[0].plain_steps == old[0].runs and old[0].accept_prob is None


def _strip_top(scale=16, height=8):
  return height * scale + render.LETTER_HEIGHT


def test_each_row_has_a_confidence_strip_filled_to_each_steps_probability():
  s, scale, cell_width = steps_suggestions(), 16, 10 * 16
  image = render.render_suggestions(frame(), s, legend=False)
  row_h = 8 * scale + render.LETTER_HEIGHT + render.STRIP_HEIGHT
  assert image.shape == (render.HEADER_HEIGHT + 2 * row_h + render.GAP,
                         render.LABEL_WIDTH + 6 * (cell_width + render.GAP), 3)   # 6 columns: all of L
  cell = cell_width + render.GAP
  span = render.STRIP_HEIGHT - 5
  strip = image[render.HEADER_HEIGHT + _strip_top():render.HEADER_HEIGHT + row_h, render.LABEL_WIDTH:]
  for j, p in enumerate([0.99, 0.95, 0.93, 0.6, 0.5]):
    column = strip[:, j * cell + cell_width - 12].astype(int)               # right of the number's label
    colour = np.array(render.probability_rgb(p), float)
    if j >= 3:                                                                # past n*: the fill is lighter
      colour = colour * (1 - render.FADE) + 255 * render.FADE
    filled = (np.abs(column - colour.astype(int)).sum(-1) <= 3).sum()
    assert abs(filled - round(span * p)) <= 2, (j, filled)
  assert (strip[:, 5 * cell:] == 255).all()                                  # past the drop: no cell
  # where a plain accept stops: a dark bar in the gap after step n* = 3
  assert (strip[:, 3 * cell - render.GAP:3 * cell] == render.TEXT_RGB).all()
  assert (strip[:, 2 * cell - render.GAP:2 * cell] == 255).all()
  # without step probabilities there is no strip (a list built by hand keeps its layout)
  assert render.render_suggestions(frame(), two_suggestions(), legend=False).shape[0] == (
      render.HEADER_HEIGHT + 2 * (8 * scale + render.LETTER_HEIGHT) + render.GAP)


def test_frames_past_n_star_are_faded_and_past_the_drop_paler():
  cell = 10 * 16 + render.GAP
  image = render.render_suggestions(frame(), steps_suggestions(), legend=False)
  top = render.HEADER_HEIGHT
  def patch(j):   # the plain background of frame j of row 0, away from the icon at the top left
    return image[top + 100:top + 120, render.LABEL_WIDTH + j * cell + 130:render.LABEL_WIDTH + j * cell + 150]
  for j in range(3):
    assert (patch(j) == 90).all(), j                                          # the n* = 3 steps: as they are
  faded = 90 * (1 - render.FADE) + 255 * render.FADE
  paler = 90 * (1 - render.FADE_PAST_DROP) + 255 * render.FADE_PAST_DROP
  for j in (3, 4):
    assert abs(patch(j).mean() - faded) < 2, j                                # to the drop: faded
  assert abs(patch(5).mean() - paler) < 2                                     # past the drop: paler
  assert paler - faded > 30
  # row 1 has n* = 0: every frame is faded
  top1 = top + 8 * 16 + render.LETTER_HEIGHT + render.STRIP_HEIGHT + render.GAP
  first = image[top1 + 100:top1 + 120, render.LABEL_WIDTH + 130:render.LABEL_WIDTH + 150]
  assert abs(first.mean() - faded) < 2


def test_the_headline_is_n_star_and_its_probability_the_whole_p_small(monkeypatch):
  written, put = [], render._put
  monkeypatch.setattr(render, "_put", lambda image, text, x, y, size, *a, **k: (
      written.append((text, size)), put(image, text, x, y, size, *a, **k)))
  render.render_suggestions(frame(), steps_suggestions(), accepted=0, accepted_steps=2)
  sizes = dict(written)
  assert "3 steps  P 0.93" in sizes and "0 steps  P < 0.9" in sizes         # row 0 and row 1
  assert "p 0.50 whole row" in sizes and sizes["p 0.50 whole row"] < sizes["3 steps  P 0.93"]
  assert "5 to drop" in sizes and "6 in all" in sizes                         # row 1 has no drop
  assert "accepted, runs 2" in sizes
  assert {"0.99", "0.95", "0.93", "0.60", "0.50"} <= set(sizes)               # the strip's numbers
  written.clear()
  render.render_suggestions(frame(), steps_suggestions(), accept_steps=[1, 0, 0], confidence=0.95, legend=False)
  assert "1 step  P 0.99" in dict(written) and "0 steps  P < 0.95" in dict(written)


def test_json_carries_the_step_probabilities_and_n_star():
  s = steps_suggestions()
  data = json.loads(json.dumps(suggestions_to_json(s, include_images=False)))
  np.testing.assert_allclose(data["step_probs"], s.step_probs, atol=1e-6)
  assert data["step_probs_raw"] == data["step_probs"]                         # the decoder's own rows
  assert data["accept_steps"] == [3, 0, 0] and data["probs"][0] == pytest.approx(0.5)
  raw = np.full((3, 6), 0.25)
  given = suggestions_to_json(s, include_images=False, step_probs_raw=raw, accept_steps=np.array([2, 1, 0]))
  assert given["step_probs_raw"] == raw.tolist() and given["accept_steps"] == [2, 1, 0]
  assert suggestions_to_json(s, include_images=False, confidence=0.5)["accept_steps"] == [5, 2, 0]
  batch = s.replace(**{f: np.stack([getattr(s, f)] * 2) for f in ("actions", "probs", "images", "waypoints",
                                                                  "valid", "step_probs")})
  assert suggestions_to_json(batch, include_images=False)["accept_steps"] == [[3, 0, 0]] * 2
