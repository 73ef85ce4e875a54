"""Remakes the README's images of the suggestion list: docs/suggestions.png, docs/mission_frame.png, docs/console.png.

    python docs/make_images.py                 # the shipped model; about 2 minutes on 2 CPU cores

1. ``sats demo`` (``run_demo``, the bundled model unless ``--checkpoint``)
   into a temporary folder; the accepted list whose accepted row hands over
   the most steps (its n*, from the log's ``accept #i for N steps`` lines;
   ``suggestions/*_accepted*.png``) becomes ``suggestions.png``.
2. A frame of its ``mission.mp4``: the second autonomous step of that
   suggestion's run (the list beside the camera, the running row framed)
   becomes ``mission_frame.png``.  The video has one frame per line of the
   demo's log that starts a task or runs a command, in the log's order, so
   the log says which frame that is.
3. ``sats_jax.console.screenshot`` (headless Chromium) writes ``console.png``.

Each file is written atomically; ``--skip-console`` leaves the screenshot out
(no Chromium).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

import cv2

from sats_jax import fileio
from sats_jax.assist import demo
from sats_jax.console import screenshot

FRAME_LINE = re.compile(r"^\[t=.*\] task \d+/\d+ |^  step +\d+  (manual|autonomous)")


ACCEPT_LINE = re.compile(r"^  step +(\d+)  accepted +accept #(\d+) for (\d+) step")
TASK_LINE = re.compile(r"^\[t=.*\] task (\d+)/\d+ ")


def longest_handover(log_lines: list[str]) -> tuple[str, int]:
  """The accepted list whose accepted row hands over the most steps (n*; the first such): its PNG's name
  (``demo``'s ``task<TT>_step<SSS>_accepted<row>``) and the video frame of its run's second autonomous step
  (the first, if it ran one).  The video has one frame per log line that starts a task or runs a command."""
  best, task, frames = None, 0, 0
  for n, line in enumerate(log_lines):
    if (m := TASK_LINE.search(line)):
      task = int(m.group(1))
    if (m := ACCEPT_LINE.search(line)) and (best is None or int(m.group(3)) > best[0]):
      best = (int(m.group(3)), f"task{task:02d}_step{int(m.group(1)):03d}_accepted{m.group(2)}", frames, n)
    if FRAME_LINE.search(line):
      frames += 1
  if best is None:
    raise ValueError("the demo accepted no suggestion: no list shows a hand-over")
  _, name, first_frame, at = best
  runs = [line for line in log_lines[at + 1:] if FRAME_LINE.search(line)][:2]
  second = len(runs) == 2 and all(re.match(r"^  step +\d+  autonomous", line) for line in runs)
  return name, first_frame + (1 if second else 0)


def read_frame(path: Path, index: int):
  """Frame ``index`` of the MP4 at ``path`` as RGB."""
  capture = cv2.VideoCapture(str(path))
  try:
    capture.set(cv2.CAP_PROP_POS_FRAMES, index)
    ok, bgr = capture.read()
  finally:
    capture.release()
  if not ok:
    raise ValueError(f"{path} has no frame {index}")
  return bgr[..., ::-1]


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", default="docs", help="the folder to write the three PNGs to")
  parser.add_argument("--checkpoint", default=None, help="a `sats train` workdir or bundle (default: the shipped one)")
  parser.add_argument("--skip-console", action="store_true", help="no console screenshot (no Chromium needed)")
  args = parser.parse_args(argv)
  out = Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  with tempfile.TemporaryDirectory() as tmp:
    run = Path(tmp) / "demo"
    demo.run_demo(run, checkpoint=args.checkpoint, stream=sys.stderr)
    try:
      name, index = longest_handover((run / "log.txt").read_text().splitlines())
    except ValueError as e:
      print(f"error: {e}; nothing to show", file=sys.stderr)
      return 1
    fileio.write_bytes(out / "suggestions.png", (run / "suggestions" / f"{name}.png").read_bytes())
    fileio.write_png(out / "mission_frame.png", read_frame(run / "mission.mp4", index))
    print(f"wrote {out / 'suggestions.png'} ({name}.png) and {out / 'mission_frame.png'} (frame {index})")
  if not args.skip_console:
    print(f"wrote {screenshot.take(out / 'console.png', args.checkpoint)}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
