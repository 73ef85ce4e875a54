"""What ``sats demo`` prints of the lists it looks at and the rows it accepts, on a list built by hand.

Row 0 runs R R R D with P(first m right) 0.97 0.93 0.6 0.5 (n* = 2 at theta 0.9); row 1 runs F F with
0.8 0.7 (n* = 0).  The log must say each accepted row as ``ShownSuggestions.handover_text``, with the whole p
and, where the operator runs another count than n*, that count; its images carry the strip and the accepted row.
"""

from __future__ import annotations

import numpy as np

from sats_jax.actions import ACTION_INDEX, NUM_ACTIONS
from sats_jax.assist import demo
from sats_jax.assist import operators as O
from sats_jax.assist.assistant import ShownSuggestions, executable_actions
from sats_jax.assist.video import MissionVideo
from sats_jax.decode import render

SIZE, L = 8, 6


def shown_list() -> ShownSuggestions:
  actions = np.array([[ACTION_INDEX[a] for a in "RRRDDD"], [ACTION_INDEX[a] for a in "FFDDDD"]], np.int32)
  executable = tuple(executable_actions(a) for a in actions)
  steps = np.zeros((2, L))
  steps[0, :4] = [0.97, 0.93, 0.6, 0.5]
  steps[1, :3] = [0.8, 0.7, 0.6]
  return ShownSuggestions(
      robot=0, step=4, actions=actions, probs=np.array([0.5, 0.3]), valid=np.array([True, True]),
      images=np.zeros((2, L, SIZE, SIZE), np.float32), waypoints=np.full((2, L, 2), 3.0, np.float32),
      action_probs=np.zeros((L, NUM_ACTIONS), np.float32), executable=executable,
      frame=np.full((SIZE, SIZE, 3), 90, np.uint8), probs_raw=np.array([0.4, 0.2]), calibrated=True,
      step_probs=steps, step_probs_raw=steps * 0.9, accept_steps=np.array([2, 0]), confidence=0.9)


def recorder():
  lines: list[str] = []
  return demo._Recorder(1, lines.append, MissionVideo((SIZE, SIZE), rows=2, steps=L)), lines


def test_an_accepted_row_is_logged_as_its_handover():
  shown = shown_list()
  assert shown.handover_text(0) == "accept #1 for 2 steps: P 0.93 that all 2 are yours"
  rec, lines = recorder()
  rec({"kind": "task_start", "time": 0.0, "task": "b1", "plan": "RRRD", "frame": shown.frame})
  rec({"kind": "look", "suggestions": shown, "choice": O.Choice(0, 2, 4), "plan": "RRRD"})
  rec({"kind": "accept", "suggestions": shown, "index": 0, "prob": 0.5, "actions": "RR", "agreement": 4})
  assert lines[-2] == "  step   4  suggestions  #1 0.50 RRRD n*=2 | #2 0.30 FFD n*=0  -> accept #1 for 2 steps"
  assert lines[-1] == ("  step   4  accepted     accept #1 for 2 steps: P 0.93 that all 2 are yours "
                       "(whole p=0.500): R\u00d72 -> autonomous")
  # the operator's planned stop is not n*: the line says how many it runs
  rec({"kind": "accept", "suggestions": shown, "index": 0, "prob": 0.5, "actions": "RRRD", "agreement": 4})
  assert lines[-1] == ("  step   4  accepted     accept #1 for 2 steps: P 0.93 that all 2 are yours "
                       "(whole p=0.500); runs 4: R\u00d73 D -> autonomous")
  # a row with n* = 0 that the operator takes anyway
  rec({"kind": "accept", "suggestions": shown, "index": 1, "prob": 0.3, "actions": "FFD", "agreement": 3})
  assert lines[-1] == ("  step   4  accepted     #2: no step reaches P 0.9 (whole p=0.300); runs 3: "
                       "F\u00d72 D -> autonomous")


def test_the_list_images_show_n_star_and_the_steps_the_operator_runs():
  shown = shown_list()
  view = demo.list_view(shown, O.Choice(0, 3, 4))
  assert view["accept_steps"].tolist() == [2, 0] and view["executable"] == [4, 3]   # faded past n*, not cut
  assert view["accepted"] == 0 and view["accepted_steps"] == 3 and view["confidence"] == 0.9
  rec, _ = recorder()
  rec({"kind": "look", "suggestions": shown, "choice": O.Choice(0, 3, 4), "plan": "RRRD"})
  (name, image), = rec.pngs.items()
  assert name == "task00_step004_accepted1"
  scale = render.frame_scale(SIZE, SIZE)
  row_h = SIZE * scale + render.LETTER_HEIGHT + render.STRIP_HEIGHT
  assert image.shape[0] > render.HEADER_HEIGHT + 2 * row_h + render.GAP             # two rows with strips, a legend
  assert rec.panel.shape == (render.HEADER_HEIGHT + 2 * row_h + render.GAP, rec.video.list_width, 3)
