"""What the page shows, as JSON: camera frames and suggestion strips as PNG data URLs.

The page has no build step and fetches nothing but its own three files and
one WebSocket, so every image travels inside the state message as a
``data:image/png;base64,...`` URL.  Camera frames go at the robot's own
resolution (the page scales them up with ``image-rendering: pixelated``: the
operator sees what the model sees).  A suggestion row is the suggestion
images' row (``sats_jax.decode.render.row_views``, the paper's Fig. 9 made
readable): its predicted frames are drawn by ``render.draw_strip`` (each the
current frame with the predicted FG segment over it and the action's icon at
the predicted waypoint; the steps past its drop faded), and the page lays its
rank, probability (text and a bar in ``render.probability_rgb``), step numbers
and action letters around the strip from the row's data.
"""

from __future__ import annotations

import base64

import cv2
import numpy as np

from sats_jax.actions import ACTIONS
from sats_jax.decode import render


def png_data_url(rgb: np.ndarray) -> str:
  """An RGB uint8 image [H, W, 3] as a PNG data URL.

  Raises:
    ValueError: not an [H, W, 3] image, or OpenCV could not encode it.
  """
  rgb = np.asarray(rgb, np.uint8)
  if rgb.ndim != 3 or rgb.shape[-1] != 3:
    raise ValueError(f"expected an [H, W, 3] RGB image, got {rgb.shape}")
  ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
  if not ok:
    raise ValueError("OpenCV could not encode the PNG")
  return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode("ascii")


def css_rgb(prob: float) -> str:
  """The probability's colour (``render.probability_rgb``, visible from p = 0) as CSS ``rgb(r, g, b)``."""
  r, g, b = render.probability_rgb(prob)
  return f"rgb({r}, {g}, {b})"


def suggestion_rows(shown, probs=None, prob_label: str = "p", frame_px: int = render.FRAME_PX) -> list[dict]:
  """The rows of one robot's ``ShownSuggestions`` as the page lists them, best first.

  The rows are ``render.row_views`` of the list (the images' rows), so the
  page and the PNGs show the same ranks, probabilities, steps and letters.
  Each row: ``row`` (index to accept), ``rank`` (1 = best), ``prob`` (the
  probability shown: ``probs`` if given, e.g. a calibrated one, else
  ``shown.probs``, calibrated where the model has a calibration: ``calibrated``),
  ``prob_raw`` (the decoder's), ``prob_label``, ``colour`` (its CSS colour), ``letters``
  (the executable actions, what accepting runs), ``plan`` (the same as runs of one letter,
  ``render.plan_text``: "G F×9 R×11 D"; rows often differ only there), ``steps`` (how many),
  ``columns`` (per shown step: ``step`` number, ``letter``, ``runs``: whether
  accepting runs it) and ``strip`` (a PNG data URL of ``render.draw_strip``
  over those columns: one equal-width cell per column, so the page's step
  numbers and letters line up with the frames).  Rows with nothing to execute
  are left out.

  Raises:
    ValueError: ``probs`` not one per row.
  """
  executable = [len(e) for e in shown.executable]
  views, columns = render.row_views(shown.as_decoder_output(), probs, executable)
  frame = np.asarray(shown.frame, np.uint8)
  scale = render.frame_scale(*frame.shape[:2], frame_px)
  rows = []
  for position, view in enumerate(v for v in views if v.runs > 0):
    strip = render.draw_strip(frame, shown.images[view.row], view.actions, shown.waypoints[view.row], view.runs,
                              scale, columns)
    cells = [{"step": j + 1, "letter": ACTIONS[a] if j < len(view.actions) else "", "runs": j < view.runs}
             for j, a in enumerate(list(view.actions) + [-1] * (columns - len(view.actions)))]
    raw = shown.probs_raw
    rows.append({"row": view.row, "rank": position + 1, "prob": view.prob, "prob_label": prob_label,
                 "prob_raw": float(shown.probs[view.row] if raw is None else raw[view.row]),
                 "calibrated": bool(shown.calibrated),
                 "colour": css_rgb(view.prob), "letters": shown.letters(view.row),
                 "plan": render.plan_text(shown.executable[view.row], render.TIMES_SIGN), "steps": view.runs,
                 "columns": cells, "strip": png_data_url(strip)})
  return rows
