"""The mission video's frames: the camera beside the suggestion list, one size for the whole video.

A frame is two columns of the same height::

    +------------------+---------------------------------------------+
    | camera           | step  1   2   3 ...  (the list: rank, n* and |
    | (nearest-        | #1   [ ][ ][ ]        P(first n* right), bar,|
    |  neighbour)      |      [.][.][.]        frames, letters, the   |
    |                  | #2   [ ][ ][ ]        confidence strip, the  |
    |                  | ...                   accepted row framed)   |
    | task, step, mode |                                             |
    | plan, list       | legend                                      |
    +------------------+---------------------------------------------+

The list is ``decode.render``'s, drawn at its own size (frames of at least
``render.FRAME_PX`` pixels, never scaled down, so it reads as the PNGs do),
with a fixed column count (``steps``) so that every list has the same width;
each row carries its confidence strip (P(first m right) per step) and fades
its frames past n*; the legend sits at the bottom, under the longest list
(``rows`` rows).  The camera takes the height the status text leaves, in a
whole multiple of its resolution.  Text is OpenCV's (ASCII only).
"""

from __future__ import annotations

import cv2
import numpy as np

from sats_jax.decode import render

STATUS_LINE = 36       # pixels per line of the status text under the camera
STATUS_LINES = 4
MARGIN = 12            # white pixels around and between the columns
MANUAL_RGB = (70, 70, 70)
AUTONOMOUS_RGB = (0, 140, 50)


class MissionVideo:
  """Composes the video frames of one mission (see the module docstring)."""

  def __init__(self, frame_hw: tuple[int, int], rows: int, steps: int, prob_label: str = "p",
               frame_px: int = render.FRAME_PX, confidence: float = render.CONFIDENCE):
    """Sizes the frame for lists of up to ``rows`` rows and ``steps`` columns of ``frame_hw`` frames.

    Args:
      frame_hw: (H, W) of the camera.
      rows: the most rows a list has (the decoder's k).
      steps: the column count of every list.
      prob_label: the name of the whole probability shown.
      frame_px: the lists' frames are drawn at least this many pixels.
      confidence: theta of the rows' n* (the strips' line and the legend).
    """
    height, width = frame_hw
    self.frame_hw, self.steps, self.prob_label, self.frame_px = (height, width), int(steps), prob_label, frame_px
    self.confidence = float(confidence)
    scale = render.frame_scale(height, width, frame_px)
    self.list_width = render.LABEL_WIDTH + self.steps * (width * scale + render.GAP)
    self.legend = render.draw_legend(self.list_width, prob_label, self.confidence)
    list_height = (render.HEADER_HEIGHT + rows * (height * scale + render.LETTER_HEIGHT + render.STRIP_HEIGHT)
                   + (rows - 1) * render.GAP)
    self.height = list_height + self.legend.shape[0] + 2 * MARGIN
    self.height += self.height % 2                     # even sizes, as the MP4 encoders want
    status = STATUS_LINES * STATUS_LINE
    self.camera_scale = max(1, (self.height - 2 * MARGIN - status) // height)
    self.camera_width = width * self.camera_scale
    self.width = MARGIN + self.camera_width + 2 * MARGIN + self.list_width + MARGIN
    self.width += self.width % 2

  def list_image(self, frame_rgb, suggestions, **kwargs) -> np.ndarray:
    """A list as the video draws it: ``render.render_suggestions`` with the video's columns and theta, no legend.

    ``kwargs`` go to ``render_suggestions`` (``accepted``, ``executable``,
    ``accept_steps``: each row's n*, ``accepted_steps``).
    """
    kwargs.setdefault("confidence", self.confidence)
    return render.render_suggestions(frame_rgb, suggestions, steps=self.steps, prob_label=self.prob_label,
                                     frame_px=self.frame_px, legend=False, **kwargs)

  def frame(self, camera_rgb, status: list[tuple[str, tuple[int, int, int]]], panel: np.ndarray | None,
            placeholder: str = "no suggestions yet") -> np.ndarray:
    """One video frame.

    Args:
      camera_rgb: [H, W, 3] uint8 the camera frame.
      status: up to ``STATUS_LINES`` (text, RGB colour) lines under the camera.
      panel: the list to show (``list_image``), or None for ``placeholder``.
      placeholder: the text shown where the list goes when there is none.

    Returns:
      [height, width, 3] uint8 RGB.

    Raises:
      ValueError: a panel wider or taller than the space for lists.
    """
    out = np.full((self.height, self.width, 3), 255, np.uint8)
    camera = np.asarray(camera_rgb, np.uint8)
    if camera.shape[:2] != self.frame_hw:
      raise ValueError(f"camera frame is {camera.shape[:2]}, the video was sized for {self.frame_hw}")
    big = cv2.resize(camera, None, fx=self.camera_scale, fy=self.camera_scale, interpolation=cv2.INTER_NEAREST)
    out[MARGIN:MARGIN + big.shape[0], MARGIN:MARGIN + big.shape[1]] = big
    y = MARGIN + big.shape[0] + STATUS_LINE - 8
    for text, colour in status[:STATUS_LINES]:
      cv2.putText(out, text, (MARGIN, y), render.FONT, 0.8, colour, 2, cv2.LINE_AA)
      y += STATUS_LINE
    x = MARGIN + self.camera_width + 2 * MARGIN
    room = self.height - 2 * MARGIN - self.legend.shape[0]
    if panel is None:
      cv2.putText(out, placeholder, (x + 20, MARGIN + 60), render.FONT, 1.0, MANUAL_RGB, 2, cv2.LINE_AA)
    else:
      if panel.shape[0] > room or panel.shape[1] > self.list_width:
        raise ValueError(f"a list of {panel.shape[:2]} does not fit the video's {(room, self.list_width)}")
      out[MARGIN:MARGIN + panel.shape[0], x:x + panel.shape[1]] = panel
    legend_top = self.height - MARGIN - self.legend.shape[0]
    out[legend_top:legend_top + self.legend.shape[0], x:x + self.list_width] = self.legend
    return out
