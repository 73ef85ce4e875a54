"""What the page shows, as JSON: camera frames and suggestion strips as PNG data URLs.

The page has no build step and fetches nothing but its own three files and
one WebSocket, so every image travels inside the state message as a
``data:image/png;base64,...`` URL.  Camera frames go at the robot's own
resolution (the page scales them up with ``image-rendering: pixelated``: the
operator sees what the model sees).  A suggestion row is the suggestion
images' row (``sats_jax.decode.render.row_views``, the paper's Fig. 9 made
readable): its predicted frames are drawn by ``render.draw_strip`` (each the
current frame with the predicted FG segment over it and the action's icon at
the predicted waypoint; the steps past its accept length n* faded, those past
its drop paler), and the page lays its rank, headline (n* and P(first n*
right), text and a bar in ``render.probability_rgb``), whole p, step numbers,
action letters and confidence strip (P(first m right) per step) around the
frames from the row's data.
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


def handover(shown, row: int, steps: int) -> str:
  """What handing ``steps`` actions of ``row`` over means, in the words of ``ShownSuggestions.handover_text``.

  ``steps`` (>= 1) = the row's n* is ``handover_text`` itself; any other count
  (the run to the drop) says its own P(first ``steps`` right); a list without
  step probabilities says only the count.
  """
  word = "step" if steps == 1 else "steps"
  to = "to its drop, " if steps == len(shown.executable[row]) else "for "
  if shown.step_probs is None or shown.accept_steps is None:
    return f"accept #{row + 1} {to}{steps} {word}"
  if steps == int(shown.accept_steps[row]):
    return shown.handover_text(row)
  what = "it is" if steps == 1 else f"all {steps} are"
  return f"accept #{row + 1} {to}{steps} {word}: P {float(shown.step_probs[row, steps - 1]):.2f} that {what} yours"


def suggestion_rows(shown, probs=None, prob_label: str = "p", frame_px: int = render.FRAME_PX) -> list[dict]:
  """The rows of one robot's ``ShownSuggestions`` as the page lists them, best first.

  The rows are ``render.row_views`` of the list (the images' rows), so the
  page and the PNGs show the same ranks, probabilities, steps and letters.
  Each row: ``row`` (index to accept), ``rank`` (1 = best), ``prob`` (the
  whole row's probability shown: ``probs`` if given, e.g. a calibrated one, else
  ``shown.probs``, calibrated where the model has a calibration: ``calibrated``),
  ``prob_raw`` (the decoder's), ``prob_label``, ``colour`` (its CSS colour), ``letters``
  (the executable actions, what accepting to the drop runs), ``plan`` (the same as runs of one
  letter, ``render.plan_text``: "G F×9 R×11 D"; rows often differ only there), ``steps`` (how
  many), ``accept_steps`` (n*: what a plain accept runs; ``steps`` for a list without step
  probabilities), ``accept_prob`` (P(first n* right), None when n* is 0 or unknown) and its
  ``accept_colour``, ``confidence`` (theta of n*), ``step_probs`` and ``step_probs_raw`` (per
  executable step m, the shown and the decoder's P(first m right); None when unknown),
  ``handover`` (``ShownSuggestions.handover_text``), ``columns`` (per shown step: ``step``
  number, ``letter``, ``runs``: whether accepting to the drop runs it, ``accept``: whether a
  plain accept does, ``p``: its P(first m right) or None, ``colour``) and ``strip`` (a PNG data
  URL of ``render.draw_strip`` over those columns, faded past n*: one equal-width cell per
  column, so the page's step numbers, letters and confidence cells line up with the frames).
  Rows with nothing to execute are left out.

  Raises:
    ValueError: ``probs`` not one per row.
  """
  executable = [len(e) for e in shown.executable]
  confidence = render.CONFIDENCE if shown.confidence is None else float(shown.confidence)
  views, columns = render.row_views(shown.as_decoder_output(), probs, executable,
                                    accept_steps=shown.accept_steps, confidence=confidence)
  frame = np.asarray(shown.frame, np.uint8)
  scale = render.frame_scale(*frame.shape[:2], frame_px)
  rows = []
  for position, view in enumerate(v for v in views if v.runs > 0):
    strip = render.draw_strip(frame, shown.images[view.row], view.actions, shown.waypoints[view.row], view.runs,
                              scale, columns, accept=view.plain_steps)
    known = view.step_probs is not None
    cells = []
    for j, a in enumerate(list(view.actions) + [-1] * (columns - len(view.actions))):
      p = float(view.step_probs[j]) if known and j < view.runs else None
      cells.append({"step": j + 1, "letter": ACTIONS[a] if j < len(view.actions) else "", "runs": j < view.runs,
                    "accept": j < view.plain_steps, "p": p, "colour": None if p is None else css_rgb(p)})
    raw = shown.probs_raw
    steps_raw = shown.step_probs_raw
    rows.append({"row": view.row, "rank": position + 1, "prob": view.prob, "prob_label": prob_label,
                 "prob_raw": float(shown.probs[view.row] if raw is None else raw[view.row]),
                 "calibrated": bool(shown.calibrated),
                 "colour": css_rgb(view.prob), "letters": shown.letters(view.row),
                 "plan": render.plan_text(shown.executable[view.row], render.TIMES_SIGN), "steps": view.runs,
                 "accept_steps": view.plain_steps, "accept_prob": view.accept_prob,
                 "accept_colour": css_rgb(view.accept_prob or 0.0), "confidence": confidence,
                 "step_probs": view.step_probs[:view.runs].tolist() if known else None,
                 "step_probs_raw": (np.asarray(steps_raw[view.row], np.float64)[:view.runs].tolist()
                                    if known and steps_raw is not None else None),
                 "handover": handover(shown, view.row, view.plain_steps) if known else None,
                 "columns": cells, "strip": png_data_url(strip)})
  return rows
