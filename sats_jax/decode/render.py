"""Suggestion images (the paper's Fig. 9, made readable) and the JSON form of ``Suggestions``.

``render_suggestions`` draws the list best first, one row per valid
suggestion::

    step                  1      2      3      4
    #1      9 to drop  [frame][frame][frame][frame]  <- the accepted row is framed in green
    2 steps  P 0.93       G      R      D      F     <- letters; faded past n*, paler past the drop
    p 0.42 whole row    [0.97] [0.93] [0.61]         <- the confidence strip: P(first m right) per step

* the left panel: the rank; the headline, the accept length n* and the
  probability that those n* actions are all the intended ones (text and a
  bar whose fill colour, ``probability_rgb``: blue -> violet -> red, is
  visible from p = 0); the row's whole plan in short (``plan_text``: "G Fx9
  Rx11 D"; rows that look alike in the columns shown often differ only in a
  run's length); in small type the whole row's probability (``prob_label``,
  "p": all its actions up to the drop) and how many steps it runs to its
  drop; "accepted";
* the frames: each the current RGB frame, nearest-neighbour upscaled to at
  least ``FRAME_PX`` pixels, with the predicted FG segment over it and the
  action's icon at the predicted waypoint (arrows for F B L R in the
  ``IMAGE_DIRECTION`` convention, marks for G D P N); the step numbers run
  along the top and the action letters under the frames;
* the confidence strip under the letters: one cell per step m that the row
  runs, filled to the height of P(its first m actions are right)
  (``Suggestions.step_probs``: nonincreasing along the row), its number
  written in it, a line across at the confidence theta and a bar after
  step n*;
* a legend of the icons, the segment, the strip, the colour scale and the marks.

Which steps.  n* (``suggestions.accept_steps``) is the largest m whose P(first m right)
>= theta (``CONFIDENCE``, 0.9, the assistant's default): a plain accept runs
n* steps and stops; frames past n* are faded.  Accepting a row "to its drop"
runs its actions up to and including its first D (the assistant's rule; the
caller may pass its own counts, ``executable``, e.g. for a 3-DoF robot);
frames past that are paler still.  Drawing all ``L`` steps at 128 px is 2560
px wide for L = 20 and shows mostly what will not run, so the image shows the
longest run of the rows plus ``EXTRA_STEPS`` (what the model expects next),
at most ``MAX_STEPS`` columns (a row that runs longer says how many steps are
not shown); ``steps`` fixes the count instead (the mission video does, so
that its frames keep one size).  ``Suggestions`` without ``step_probs``
(built by hand) have no strip and no n*: the headline is the whole row's p
and frames fade past the drop.

The whole probability shown is ``suggestions.probs`` unless ``probs`` gives
another one of the same shape (a calibrated probability): the layout does not
depend on which.  ``row_views`` and ``draw_strip`` are the parts the console
reuses (it draws the strip's cells from the rows' data), so the page and the
images show the same rows.  All drawing is OpenCV on RGB uint8 arrays; files
are written atomically.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Sequence

import cv2
import numpy as np

from sats_jax import fileio
from sats_jax.actions import ACTION_INDEX, ACTION_NAMES, ACTIONS
from sats_jax.decode.reference import segment_centroid
from sats_jax.decode import suggestions as SU
from sats_jax.decode.suggestions import CONFIDENCE, FG_THRESHOLD, IMAGE_DIRECTION, Suggestions

SEGMENT_RGB = (0, 200, 255)   # fill of the predicted FG segment
OUTLINE_RGB = (255, 230, 0)   # its outline at the threshold
ICON_RGB = (255, 255, 255)    # action icons (drawn on a black halo)
LABEL_BG_RGB = (240, 240, 240)
TEXT_RGB = (20, 20, 20)
FADED_TEXT_RGB = (160, 160, 160)   # letters past n* (run only to the drop)
PALE_TEXT_RGB = (205, 205, 205)    # letters past the drop (never run)
NOTE_RGB = (90, 90, 90)            # the panel's small type
ACCEPTED_RGB = (0, 150, 60)   # the frame around the accepted row
BAR_TRACK_RGB = (222, 222, 222)
# The probability scale: blue at 0, violet, orange, red at 1 (saturated all along: no value is grey,
# white or black, so a small p reads as well as a large one).
PROBABILITY_STOPS = ((0.0, (30, 110, 230)), (0.35, (150, 60, 190)), (0.7, (235, 110, 40)), (1.0, (200, 20, 20)))

FRAME_PX = 128      # a frame is drawn at least this many pixels on its shorter side
GAP = 4             # pixels between frames and between rows
LABEL_WIDTH = 190   # the rank / probability panel
HEADER_HEIGHT = 30  # the step numbers
LETTER_HEIGHT = 34  # the action letters under the frames
STRIP_HEIGHT = 30   # the confidence strip under the letters
EXTRA_STEPS = 2     # steps shown after the longest run (faded)
MAX_STEPS = 12      # columns at most (12 * 132 px + the panel fits a 1920 px screen)
FADE = 0.6          # how far a step past n* (run only to the drop) is blended toward white
FADE_PAST_DROP = 0.82   # how far a step past the drop (never run) is
FONT = cv2.FONT_HERSHEY_SIMPLEX


def probability_rgb(prob: float) -> tuple[int, int, int]:
  """The colour of probability ``prob`` (``PROBABILITY_STOPS``: blue at 0 to red at 1, linear between)."""
  p = float(np.clip(prob, 0.0, 1.0))
  for (p0, c0), (p1, c1) in zip(PROBABILITY_STOPS, PROBABILITY_STOPS[1:]):
    if p <= p1:
      f = (p - p0) / (p1 - p0)
      return tuple(int(round(a + f * (b - a))) for a, b in zip(c0, c1))
  return PROBABILITY_STOPS[-1][1]


def frame_scale(height: int, width: int, frame_px: int = FRAME_PX) -> int:
  """The integer upscaling that draws an ``height`` x ``width`` frame at least ``frame_px`` on its shorter side."""
  return max(1, math.ceil(frame_px / min(height, width)))


def runs_to_drop(actions) -> int:
  """How many actions accepting a row runs: up to and including its first D, cut before the first -1."""
  n = 0
  for a in np.asarray(actions).tolist():
    if a < 0:
      break
    n += 1
    if a == ACTION_INDEX["D"]:
      break
  return n


@dataclasses.dataclass(frozen=True)
class RowView:
  """What one row of the list shows (the images draw it; the console sends it as data)."""
  rank: str            # "#1" ... or "GT"
  row: int             # row of the suggestions (-1 for the ground truth)
  prob: float | None   # the whole row's probability shown (None for the ground truth)
  actions: np.ndarray  # [n] int the actions of the shown columns (n <= the column count)
  runs: int            # how many actions accepting the row to its drop runs (may exceed n)
  accepted: bool
  plan: str = ""       # what accepting runs, as runs of one letter (``plan_text``): all of it, shown or not
  step_probs: np.ndarray | None = None   # [L] float64 P(first m right), 0 past ``runs`` (None: not known)
  accept: int | None = None              # n*: the steps a plain accept runs (None without step_probs)

  @property
  def plain_steps(self) -> int:
    """How many steps are drawn unfaded: n*, or ``runs`` for a row without step probabilities."""
    return self.runs if self.accept is None else self.accept

  @property
  def accept_prob(self) -> float | None:
    """P(first n* right), the headline (None without step_probs or when n* is 0)."""
    if self.step_probs is None or not self.accept:
      return None
    return float(self.step_probs[self.accept - 1])

  def letters(self) -> str:
    """The actions accepting the row runs, e.g. ``"GRRD"`` (as far as shown)."""
    return "".join(ACTIONS[a] for a in self.actions[:self.runs])


TIMES_SIGN = "\u00d7"   # plan_text's "F\u00d74" where the text is not drawn with OpenCV's ASCII fonts


def plan_text(actions, times: str = "x") -> str:
  """Actions as runs of one letter, e.g. ``"G Fx9 Rx11 D"`` for GFFFFFFFFFRRRRRRRRRRRD.

  Rows of one list often differ only in how long a run lasts (runs of 10 +- 2
  steps), past the columns shown; this says it in a few characters.
  ``actions`` are indices, one row (a negative one, padding, ends the plan), or
  a string of letters; ``times`` goes between a letter and its count ("x" where
  the text is drawn with OpenCV's ASCII fonts, ``TIMES_SIGN`` elsewhere).

  Raises:
    ValueError: a letter that is no action, an index past the last action, or not one row.
  """
  if isinstance(actions, str):
    unknown = sorted(set(actions) - set(ACTIONS))
    if unknown:
      raise ValueError(f"plan {actions!r}: {', '.join(map(repr, unknown))} is no action; "
                       f"the actions are {' '.join(ACTIONS)}")
    actions = [ACTION_INDEX[a] for a in actions]
  actions = np.asarray(actions, np.int64)
  if actions.ndim != 1:
    raise ValueError(f"plan_text takes one row of actions, got shape {actions.shape}")
  if (actions >= len(ACTIONS)).any():
    raise ValueError(f"action index {int(actions.max())} is past the last action ({len(ACTIONS) - 1})")
  parts = []
  for a in actions:
    if a < 0:
      break
    if parts and parts[-1][0] == a:
      parts[-1][1] += 1
    else:
      parts.append([int(a), 1])
  return " ".join(ACTIONS[a] + (f"{times}{n}" if n > 1 else "") for a, n in parts)


def row_views(suggestions: Suggestions, probs=None, executable: Sequence[int] | None = None,
              accepted: int | None = None, steps: int | None = None, accept_steps: Sequence[int] | None = None,
              confidence: float = CONFIDENCE) -> tuple[list[RowView], int]:
  """The valid rows of one robot's suggestions as ``RowView`` s, best first, and the column count.

  Args:
    suggestions: one robot's ``Suggestions`` (``actions`` [k, L]; ``step_probs``
      [k, L] or None).
    probs: [k] the whole probability to show, or None for ``suggestions.probs``.
    executable: [k] how many actions accepting each row to its drop runs, or
      None for ``runs_to_drop`` of each row.
    accepted: the accepted row (framed), or None.
    steps: the number of columns, or None for the longest run plus
      ``EXTRA_STEPS``, at most ``MAX_STEPS`` and ``L``.
    accept_steps: [k] each row's n* (``ShownSuggestions.accept_steps``), or
      None for ``suggestions.accept_steps(step_probs, confidence)``; at most the row's run.
    confidence: theta of n* when ``accept_steps`` is None.

  Returns:
    ``(views, columns)``.

  Raises:
    ValueError: ``probs``, ``executable`` or ``accept_steps`` not one per row, ``steps`` < 1.
  """
  actions = np.asarray(suggestions.actions)
  if actions.ndim != 2:
    raise ValueError(f"render one robot's suggestions ([k, L] actions), got {actions.shape}")
  k, length = actions.shape
  probs = np.asarray(suggestions.probs if probs is None else probs, np.float64)
  if probs.shape != (k,):
    raise ValueError(f"probs must be one per row, [{k}], got {probs.shape}")
  runs = [runs_to_drop(a) for a in actions] if executable is None else [int(n) for n in executable]
  if len(runs) != k:
    raise ValueError(f"executable must be one count per row ({k}), got {len(runs)}")
  step_probs, n_star = None, [None] * k
  if suggestions.step_probs is not None:
    step_probs = np.asarray(suggestions.step_probs, np.float64)
    step_probs = np.where(np.arange(length) < np.asarray(runs)[:, None], step_probs, 0.0)   # what runs, only
    n_star = (SU.accept_steps(step_probs, confidence) if accept_steps is None
              else np.asarray(accept_steps, np.int64))
    if n_star.shape != (k,):
      raise ValueError(f"accept_steps must be one count per row ({k}), got {n_star.shape}")
    n_star = [min(int(n), r) for n, r in zip(n_star, runs)]
  valid = np.flatnonzero(np.asarray(suggestions.valid))
  if steps is None:
    steps = min(length, MAX_STEPS, max([runs[i] for i in valid], default=0) + EXTRA_STEPS)
  if steps < 1:
    raise ValueError(f"steps must be >= 1, got {steps}")
  views = []
  for position, i in enumerate(valid):
    shown = actions[i, :steps]
    if (shown < 0).any():
      shown = shown[:np.argmax(shown < 0)]
    views.append(RowView(f"#{position + 1}", int(i), float(probs[i]), shown, runs[i], accepted == i,
                         plan_text(actions[i, :runs[i]]), None if step_probs is None else step_probs[i],
                         n_star[i]))
  return views, int(steps)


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
    scale: integer upscaling of the frame (nearest neighbour).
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


def _fade(image: np.ndarray, amount: float = FADE) -> np.ndarray:
  """``image`` blended ``amount`` of the way toward white."""
  return (image.astype(np.float32) * (1 - amount) + 255 * amount).astype(np.uint8)


def _fade_of(step: int, plain: int, runs: int) -> float:
  """How far the frame of ``step`` (0-based) is faded: 0 up to n* (``plain``), ``FADE`` to the drop, then more."""
  return 0.0 if step < plain else FADE if step < runs else FADE_PAST_DROP


def draw_strip(frame_rgb, images, actions, waypoints, runs: int, scale: int, columns: int | None = None,
               threshold: float = FG_THRESHOLD, accept: int | None = None) -> np.ndarray:
  """A row's predicted frames left to right, each followed by ``GAP`` white pixels; steps past n* faded.

  Every column is ``W * scale + GAP`` wide, so text laid out in equal columns
  over the strip (the step numbers, the letters, the confidence strip) lines
  up with the frames.

  Args:
    frame_rgb: [H, W, 3] uint8 the current frame.
    images: [>= n, H, W] predicted P(FG).
    actions: [n] action indices of the shown steps.
    waypoints: [>= n, 2] (row, col) predicted waypoints.
    runs: how many steps accepting the row to its drop runs (the rest are faded more).
    scale: integer upscaling of each frame.
    columns: the strip's width in columns (white past ``n``), or None for ``n``.
    threshold: FG segment threshold of the outlines.
    accept: n*, the steps a plain accept runs (the frames after it are
      faded), or None for ``runs``.

  Returns:
    [H * scale, columns * (W * scale + GAP), 3] uint8 RGB.
  """
  height, width = frame_rgb.shape[:2]
  cell = width * scale + GAP
  columns = len(actions) if columns is None else columns
  plain = runs if accept is None else accept
  out = np.full((height * scale, max(1, columns) * cell, 3), 255, np.uint8)
  for j, action in enumerate(list(actions)[:columns]):
    panel = draw_frame(frame_rgb, np.asarray(images[j], np.float32), int(action), waypoints[j], scale, threshold)
    amount = _fade_of(j, plain, runs)
    out[:, j * cell:j * cell + width * scale] = _fade(panel, amount) if amount else panel
  return out


def draw_confidence(step_probs, accept: int, runs: int, cell_width: int, columns: int,
                    confidence: float | None = CONFIDENCE) -> np.ndarray:
  """The confidence strip: per step m that the row runs, a cell filled to the height of P(first m right).

  The cells line up with ``draw_strip``'s frames (``cell_width`` + ``GAP`` per
  column).  Each is filled from the bottom in ``probability_rgb`` of its P,
  lighter past n*, with the number written in it; a dashed line crosses the
  cells at ``confidence`` (the cut that made n*) and a dark bar stands in the
  gap after step n*.  Steps past ``runs`` are left white.

  Args:
    step_probs: [>= runs] P(first m right), m = 1..
    accept: n*.
    runs: how many steps accepting the row to its drop runs.
    cell_width: a frame's width in pixels (``W * scale``).
    columns: the strip's width in columns.
    confidence: theta (the dashed line), or None for none.

  Returns:
    [STRIP_HEIGHT, columns * (cell_width + GAP), 3] uint8 RGB.
  """
  cell = cell_width + GAP
  out = np.full((STRIP_HEIGHT, max(1, columns) * cell, 3), 255, np.uint8)
  top, bottom = 2, STRIP_HEIGHT - 3
  span = bottom - top
  for j in range(min(columns, runs)):
    p = float(np.clip(step_probs[j], 0.0, 1.0))
    x0, x1 = j * cell, j * cell + cell_width - 1
    cv2.rectangle(out, (x0, top), (x1, bottom), BAR_TRACK_RGB, -1)
    fill = int(round(span * p))
    if fill > 0:
      colour = probability_rgb(p)
      if j >= accept:
        colour = tuple(int(c * (1 - FADE) + 255 * FADE) for c in colour)
      cv2.rectangle(out, (x0, bottom - fill), (x1, bottom), colour, -1)
    if confidence is not None:
      y = bottom - int(round(span * float(confidence)))
      for x in range(x0, x1, 8):
        cv2.line(out, (x, y), (min(x + 4, x1), y), (40, 40, 40), 1)
    cv2.rectangle(out, (x0, top), (x1, bottom), (110, 110, 110), 1)
    text, size = f"{p:.2f}", 0.5 if cell_width >= 64 else 0.35
    (tw, th), _ = cv2.getTextSize(text, FONT, size, 1)
    if tw + 8 <= cell_width:   # the number on a white label, readable on any fill
      cv2.rectangle(out, (x0 + 2, top + 2), (x0 + tw + 7, bottom - 2), (255, 255, 255), -1)
      _put(out, text, x0 + 5, top + (span + th) // 2, size, TEXT_RGB if j < accept else NOTE_RGB)
  if 0 < accept < columns:   # where a plain accept stops
    out[:, accept * cell - GAP:accept * cell] = TEXT_RGB
  return out


def _put(image, text: str, x: int, y: int, size: float, colour=TEXT_RGB, thick: int = 1, centre: bool = False):
  """Writes ``text`` with its baseline at ``y``, starting at ``x`` (or centred on it)."""
  if centre:
    x -= cv2.getTextSize(text, FONT, size, thick)[0][0] // 2
  cv2.putText(image, text, (int(x), int(y)), FONT, size, colour, thick, cv2.LINE_AA)


def _fit(image, text: str, x: int, y: int, size: float, width: int, colour=TEXT_RGB, thick: int = 1) -> None:
  """``_put``, the font shrunk (to half at most) so it fits ``width`` pixels; then whole words dropped from the
  end, with ".." (a cut inside "Rx11" would read as another count)."""
  def fits(t, scale):
    return cv2.getTextSize(t, FONT, size * scale, thick)[0][0] <= width
  for scale in (1.0, 0.9, 0.8, 0.7, 0.6, 0.5):
    if fits(text, scale):
      return _put(image, text, x, y, size * scale, colour, thick)
  words = text.split(" ")
  while len(words) > 1 and not fits(" ".join(words) + " ..", 0.5):
    words.pop()
  _put(image, " ".join(words) + " ..", x, y, size * 0.5, colour, thick)


def draw_bar(image, prob: float, x: int, y: int, width: int, height: int) -> None:
  """The probability bar at (x, y): a grey track, filled ``prob`` of its width in ``probability_rgb``."""
  cv2.rectangle(image, (x, y), (x + width, y + height), BAR_TRACK_RGB, -1)
  fill = max(2, int(round(width * float(np.clip(prob, 0.0, 1.0)))))
  cv2.rectangle(image, (x, y), (x + fill, y + height), probability_rgb(prob), -1)
  cv2.rectangle(image, (x, y), (x + width, y + height), (110, 110, 110), 1)


def _label_panel(view: RowView, height: int, prob_label: str, columns: int, note: str | None,
                 accepted_steps: int | None = None, confidence: float | None = CONFIDENCE) -> np.ndarray:
  panel = np.full((height, LABEL_WIDTH, 3), LABEL_BG_RGB, np.uint8)
  _put(panel, view.rank, 10, 34, 1.1, thick=2)
  last = 172 if height >= 180 else 148 if height >= 156 else height - 8
  if view.prob is not None and view.step_probs is None:   # no step probabilities: the whole p is the headline
    _put(panel, f"runs {view.runs}", 80, 32, 0.6, NOTE_RGB)
    _put(panel, f"{prob_label} {view.prob:.2f}", 10, 70, 0.85, thick=2)
    draw_bar(panel, view.prob, 10, 82, LABEL_WIDTH - 24, 16)
  elif view.prob is not None:
    _put(panel, f"{view.runs} to drop" if view.plan.endswith("D") else f"{view.runs} in all", 70, 32, 0.55, NOTE_RGB)
    n = view.accept
    word = "step" if n == 1 else "steps"
    if n:
      _fit(panel, f"{n} {word}  P {view.accept_prob:.2f}", 10, 70, 0.7, LABEL_WIDTH - 16, TEXT_RGB, thick=2)
    else:
      below = "" if confidence is None else f"  P < {confidence:g}"   # no step reaches theta
      _fit(panel, "0 steps" + below, 10, 70, 0.7, LABEL_WIDTH - 16, FADED_TEXT_RGB, thick=2)
    draw_bar(panel, view.accept_prob or 0.0, 10, 82, LABEL_WIDTH - 24, 16)
    _fit(panel, f"{prob_label} {view.prob:.2f} whole row", 10, 146 if height >= 180 else 140, 0.45,
         LABEL_WIDTH - 16, NOTE_RGB)
  if note:
    _put(panel, note, 10, 70, 0.6, NOTE_RGB)
  if view.plan:   # the whole plan in short: rows that differ past the shown columns differ here
    _fit(panel, view.plan, 10, 120, 0.55, LABEL_WIDTH - 16, (60, 60, 60))
  if view.accepted:   # framed in green too; it takes the place of the note below
    text = "accepted" if accepted_steps is None else f"accepted, runs {accepted_steps}"
    _fit(panel, text, 10, last, 0.65, LABEL_WIDTH - 16, ACCEPTED_RGB, thick=2)
  elif view.runs > columns:
    _put(panel, f"+{view.runs - columns} steps not shown", 10, last, 0.5, NOTE_RGB)
  return panel


def draw_row(frame_rgb, view: RowView, images, waypoints, scale: int, columns: int, prob_label: str = "p",
             note: str | None = None, threshold: float = FG_THRESHOLD, confidence: float | None = CONFIDENCE,
             accepted_steps: int | None = None) -> np.ndarray:
  """One row: the panel, the frames, the action letters under them and (with step probabilities) the strip.

  Args:
    frame_rgb: [H, W, 3] uint8 the current frame.
    view: the row (``row_views``).
    images: [L, H, W] the row's predicted P(FG).
    waypoints: [L, 2] its waypoints.
    scale: integer upscaling of each frame.
    columns: the list's column count.
    prob_label: the name written before the whole probability.
    note: a line written in the panel instead of the probability (the ground truth's).
    threshold: FG segment threshold of the outlines.
    confidence: theta of n* (the strip's line), or None for no line.
    accepted_steps: the steps the accepted row was run for (written beside "accepted"), or None.

  Returns:
    [H * scale + LETTER_HEIGHT (+ STRIP_HEIGHT with ``view.step_probs``),
    LABEL_WIDTH + columns * (W * scale + GAP), 3] uint8 RGB.
  """
  height, width = frame_rgb.shape[:2]
  cell = width * scale + GAP
  plain = view.plain_steps
  strip = draw_strip(frame_rgb, images, view.actions, waypoints, view.runs, scale, columns, threshold, plain)
  letters = np.full((LETTER_HEIGHT, strip.shape[1], 3), 255, np.uint8)
  for j, action in enumerate(view.actions):
    colour = TEXT_RGB if j < plain else FADED_TEXT_RGB if j < view.runs else PALE_TEXT_RGB
    _put(letters, ACTIONS[action], j * cell + (cell - GAP) // 2, 27, 0.9, colour, 2, centre=True)
  parts = [strip, letters]
  if view.step_probs is not None:
    parts.append(draw_confidence(view.step_probs, plain, view.runs, width * scale, columns, confidence))
  body = np.concatenate(parts, axis=0)
  panel = _label_panel(view, body.shape[0], prob_label, columns, note, accepted_steps, confidence)
  row = np.concatenate([panel, body], axis=1)
  if view.accepted:
    cv2.rectangle(row, (0, 0), (row.shape[1] - 1, row.shape[0] - 1), ACCEPTED_RGB, 5)
  return row


def step_header(columns: int, cell: int, width: int) -> np.ndarray:
  """The step numbers 1 .. ``columns`` over the frames (columns ``cell`` px wide after the panel)."""
  header = np.full((HEADER_HEIGHT, width, 3), 255, np.uint8)
  _put(header, "step", 10, 22, 0.65, (90, 90, 90))
  for j in range(columns):
    _put(header, str(j + 1), LABEL_WIDTH + j * cell + (cell - GAP) // 2, 22, 0.7, TEXT_RGB, 2, centre=True)
  return header


def _legend_entries(prob_label: str, confidence: float | None = CONFIDENCE, steps: bool = True):
  """(swatch width, draw(swatch), text) of each legend entry (``steps``: those of n* and the strip)."""
  def icon(action):
    def draw(swatch):
      swatch[:] = (95, 95, 95)
      draw_action_icon(swatch, action, (swatch.shape[1] / 2, swatch.shape[0] / 2), 30)
    return draw

  def segment(swatch):
    fg = np.zeros((8, 8), np.float32)
    fg[2:6, 2:6] = 0.9
    alpha = 0.8 * cv2.resize(fg, swatch.shape[1::-1], interpolation=cv2.INTER_NEAREST)[..., None]
    swatch[:] = (95 * (1 - alpha) + np.array(SEGMENT_RGB, np.float32) * alpha).astype(np.uint8)
    cv2.rectangle(swatch, (10, 10), (29, 29), OUTLINE_RGB, 2)

  def scale(swatch):
    for x in range(swatch.shape[1]):
      swatch[8:32, x] = probability_rgb(x / (swatch.shape[1] - 1))
    swatch[:8], swatch[32:] = 255, 255
    _put(swatch, "0", 0, 7 + 33, 0.4)
    _put(swatch, "1", swatch.shape[1] - 9, 7 + 33, 0.4)

  def faded(amount):
    def draw(swatch):
      swatch[:] = 95
      draw_action_icon(swatch, ACTION_INDEX["F"], (20, 20), 30)
      swatch[:] = _fade(swatch, amount)
    return draw

  def sample(text, size, colour, thick):
    def draw(swatch):
      swatch[:] = LABEL_BG_RGB
      _put(swatch, text, 4, 25, size, colour, thick)
    return draw

  def strip(swatch):
    cells = draw_confidence([0.97, 0.93, 0.6], 2, 3, swatch.shape[1] // 3 - GAP, 3, confidence)
    swatch[:] = 255
    swatch[5:5 + STRIP_HEIGHT] = cells[:, :swatch.shape[1]]

  def accepted(swatch):
    swatch[:] = 255
    cv2.rectangle(swatch, (2, 2), (swatch.shape[1] - 3, swatch.shape[0] - 3), ACCEPTED_RGB, 4)

  entries = [(40, icon(ACTION_INDEX[a]), f"{a} {ACTION_NAMES[a]}") for a in ACTIONS]
  entries += [(40, segment, f"predicted object: fill P(FG), outline P(FG) > {FG_THRESHOLD:g}")]
  if not steps:
    return entries + [(100, scale, f"{prob_label}: probability of the row"),
                      (40, faded(FADE_PAST_DROP), "faded: not run by accepting"),
                      (40, accepted, "the accepted row")]
  theta = "" if confidence is None else f" >= {confidence:g}"
  return entries + [
      (150, strip, "strip: P(the first m steps are right), per step m"
       + (f"; line at {confidence:g}" if theta else "")),
      (100, scale, "colour of P and p"),
      (118, sample("2 steps  P 0.93", 0.45, TEXT_RGB, 2), f"n*, the most steps with P{theta}, and their P"),
      (118, sample(f"{prob_label} 0.42 whole row", 0.42, NOTE_RGB, 1), "the whole row, to its drop"),
      (40, faded(FADE), "faded: after n* (run only to the drop)"),
      (40, faded(FADE_PAST_DROP), "paler: after the drop (not run)"),
      (40, accepted, "the accepted row")]


def draw_legend(width: int, prob_label: str = "p", confidence: float | None = CONFIDENCE,
                steps: bool = True) -> np.ndarray:
  """The legend of the icons, the segment, the strip, the probability colours and the marks, wrapped to ``width``.

  ``steps`` False: the legend of a list without step probabilities (no strip, no n*).
  """
  entries = _legend_entries(prob_label, confidence, steps)
  line_h, pad = 50, 10
  placed, x, y = [], pad, pad
  for swatch_w, draw, text in entries:
    entry_w = swatch_w + 8 + cv2.getTextSize(text, FONT, 0.55, 1)[0][0] + 24
    if x + entry_w > width and x > pad:
      x, y = pad, y + line_h
    placed.append((x, y, swatch_w, draw, text))
    x += entry_w
  legend = np.full((y + line_h + pad, width, 3), 255, np.uint8)
  cv2.line(legend, (0, 2), (width - 1, 2), (200, 200, 200), 1)
  for x, y, swatch_w, draw, text in placed:
    swatch = np.zeros((40, swatch_w, 3), np.uint8)
    draw(swatch)
    sw = swatch[:, :max(0, min(swatch_w, width - x))]
    legend[y:y + 40, x:x + sw.shape[1]] = sw
    _put(legend, text, x + swatch_w + 8, y + 26, 0.55)
  return legend


def _ground_truth_waypoints(images, threshold, start):
  waypoints, previous = [], start
  for fg in images:
    previous = segment_centroid(fg, previous, threshold)
    waypoints.append(previous)
  return np.stack(waypoints)


def render_suggestions(frame_rgb, suggestions: Suggestions, *, probs=None, prob_label: str = "p",
                       accepted: int | None = None, executable: Sequence[int] | None = None,
                       steps: int | None = None, frame_px: int = FRAME_PX, ground_truth=None,
                       legend: bool = True, threshold: float = FG_THRESHOLD,
                       accept_steps: Sequence[int] | None = None, confidence: float = CONFIDENCE,
                       accepted_steps: int | None = None) -> np.ndarray:
  """The suggestion list as an image (see the module docstring for the layout).

  Args:
    frame_rgb: [H, W, 3] uint8 current RGB frame.
    suggestions: one robot's ``Suggestions`` (NumPy or JAX arrays); its
      ``step_probs`` (the shown P(first m right)) make the strip and n*.
    probs: [k] the whole probability to show (e.g. a calibrated one), or None
      for ``suggestions.probs``.
    prob_label: its name in the rows and the legend.
    accepted: the row the operator accepted (framed), or None.
    executable: [k] how many actions accepting each row to its drop runs, or
      None for up to and including its first D.
    steps: the number of columns, or None (the longest run plus ``EXTRA_STEPS``).
    frame_px: each frame is drawn at least this many pixels on its shorter side.
    ground_truth: optional ``(actions [n], images [n, H, W])`` of what really
      happened (actions as indices or letters), drawn as a first row "GT".
    legend: whether to draw the legend under the rows.
    threshold: FG segment threshold of the outlines.
    accept_steps: [k] each row's n* (``ShownSuggestions.accept_steps``), or
      None for ``suggestions.accept_steps(suggestions.step_probs, confidence)``.
    confidence: theta: the strip's line, and n* when ``accept_steps`` is None.
    accepted_steps: how many steps the accepted row runs (written beside
      "accepted"), or None.

  Returns:
    [HEADER_HEIGHT + rows * (H * s + LETTER_HEIGHT + STRIP_HEIGHT + GAP) - GAP
    + legend, LABEL_WIDTH + columns * (W * s + GAP), 3] uint8 RGB, with s =
    ``frame_scale(H, W, frame_px)`` (no STRIP_HEIGHT without ``step_probs``).

  Raises:
    ValueError: a frame that is not [H, W, 3], images of another size, or
      ``probs`` / ``executable`` / ``accept_steps`` that are not one per row.
  """
  frame_rgb = np.asarray(frame_rgb, np.uint8)
  if frame_rgb.ndim != 3 or frame_rgb.shape[-1] != 3:
    raise ValueError(f"frame_rgb must be [H, W, 3] uint8, got {frame_rgb.shape}")
  images = np.asarray(suggestions.images)
  waypoints = np.asarray(suggestions.waypoints)
  height, width = frame_rgb.shape[:2]
  if images.shape[-2:] != (height, width):
    raise ValueError(f"images are {images.shape[-2:]} but the frame is {(height, width)}")
  views, columns = row_views(suggestions, probs, executable, accepted, steps, accept_steps, confidence)
  has_steps = suggestions.step_probs is not None
  scale = frame_scale(height, width, frame_px)
  cell = width * scale + GAP
  rows = []
  if ground_truth is not None:
    gt_actions, gt_images = ground_truth
    gt_actions = np.array([ACTION_INDEX[a.upper()] if isinstance(a, str) else int(a) for a in gt_actions], np.int32)
    gt_images = np.asarray(gt_images, np.float32)
    start = np.array([(height - 1) / 2, (width - 1) / 2])
    gt = RowView("GT", -1, None, gt_actions[:columns], len(gt_actions), False, plan_text(gt_actions))
    rows.append(draw_row(frame_rgb, gt, gt_images, _ground_truth_waypoints(gt_images, threshold, start), scale,
                         columns, prob_label, note="what happened", threshold=threshold))
  for view in views:
    rows.append(draw_row(frame_rgb, view, images[view.row], waypoints[view.row], scale, columns, prob_label,
                         threshold=threshold, confidence=confidence,
                         accepted_steps=accepted_steps if view.accepted else None))
  total_width = LABEL_WIDTH + columns * cell
  if not views:
    empty = np.full((height * scale + LETTER_HEIGHT + STRIP_HEIGHT * has_steps, total_width, 3), 255, np.uint8)
    empty[:, :LABEL_WIDTH] = LABEL_BG_RGB
    _put(empty, "none", 10, 40, 0.9, thick=2)
    _put(empty, "no suggestion above the threshold", LABEL_WIDTH + 10, 40, 0.7)
    rows.append(empty)
  out = [step_header(columns, cell, total_width)]
  for n, row in enumerate(rows):
    if n:
      out.append(np.full((GAP, total_width, 3), 255, np.uint8))
    out.append(row)
  if legend:
    out.append(draw_legend(total_width, prob_label, confidence, has_steps))
  return np.concatenate(out, axis=0)


def save_suggestions_png(path: str | os.PathLike, frame_rgb, suggestions: Suggestions, **kwargs) -> np.ndarray:
  """Renders ``suggestions`` and writes the PNG atomically; returns the image."""
  image = render_suggestions(frame_rgb, suggestions, **kwargs)
  fileio.write_png(path, image)
  return image


def suggestions_to_json(suggestions: Suggestions, include_images: bool = True, *, step_probs_raw=None,
                        accept_steps=None, confidence: float = CONFIDENCE) -> dict:
  """``Suggestions`` as a dict of (nested) lists, ready for ``json.dumps``.

  Args:
    suggestions: NumPy or JAX ``Suggestions`` (any batch shape).
    include_images: whether to include the ``images`` field (k * L * H * W floats).
    step_probs_raw: [..., k, L] the decoder's step probabilities when
      ``suggestions.step_probs`` are other ones (calibrated), or None: they
      are the decoder's.
    accept_steps: [..., k] each row's n*, or None for
      ``suggestions.accept_steps(suggestions.step_probs, confidence)``.
    confidence: theta of n* when ``accept_steps`` is None.

  Returns:
    ``{"actions", "probs", "waypoints", "valid", "step_probs", "step_probs_raw",
    "accept_steps"[, "images"]}`` of Python ints, floats and bools, in the
    shapes of the fields; the three step fields are None for ``Suggestions``
    without ``step_probs``.
  """
  step_probs = suggestions.step_probs
  if step_probs is not None:
    step_probs = np.asarray(step_probs, np.float64)
    accept_steps = SU.accept_steps(step_probs, confidence) if accept_steps is None else accept_steps
    step_probs_raw = step_probs if step_probs_raw is None else step_probs_raw
  out = {
      "actions": np.asarray(suggestions.actions).astype(int).tolist(),
      "probs": np.asarray(suggestions.probs, np.float64).tolist(),
      "waypoints": np.asarray(suggestions.waypoints, np.float64).tolist(),
      "valid": np.asarray(suggestions.valid).astype(bool).tolist(),
      "step_probs": None if step_probs is None else step_probs.tolist(),
      "step_probs_raw": None if step_probs is None else np.asarray(step_probs_raw, np.float64).tolist(),
      "accept_steps": None if step_probs is None else np.asarray(accept_steps).astype(int).tolist(),
  }
  if include_images:
    out["images"] = np.asarray(suggestions.images, np.float64).tolist()
  return out

