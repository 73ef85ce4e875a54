"""docs/make_images.py picks the list with the longest hand-over and the video frame of its run from the demo's log."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SPEC = importlib.util.spec_from_file_location("make_images", Path(__file__).parent.parent / "docs" / "make_images.py")
make_images = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(make_images)

LOG = """sats demo: SATS assisting a SIMULATED operator
[t=    0.0 s] task 1/2 b1: plan G R×2 D (4 actions)
  step   0  suggestions  #1 0.30 GRRD n*=1  -> accept #1 for 1 steps
  step   0  accepted     accept #1 for 1 step: P 0.99 that it is yours (whole p=0.300); runs 1: G -> autonomous
  step   0  autonomous (suggestion #1)  G
  step   1  suggestions  #2 0.40 RRD n*=3  -> accept #2 for 3 steps
  step   1  accepted     accept #2 for 3 steps: P 0.93 that all 3 are yours (whole p=0.400): R×2 D -> autonomous
  step   1  autonomous (suggestion #2)  R
  step   2  autonomous (suggestion #2)  R
  step   3  autonomous (suggestion #2)  D
[t=    9.0 s] task 1 done
[t=    9.0 s] task 2/2 b2: plan G D (2 actions)
  step   0  manual      G""".splitlines()


def test_the_longest_hand_over_and_its_second_autonomous_step():
  # frames: task 1 start, G, R, R, D, task 2 start, G; the 3-step hand-over's run starts at frame 2
  assert make_images.longest_handover(LOG) == ("task01_step001_accepted2", 3)
  one_step = [line for line in LOG if "step   2  autonomous" not in line and "step   3  autonomous" not in line]
  assert make_images.longest_handover(one_step) == ("task01_step001_accepted2", 2)
  with pytest.raises(ValueError, match="accepted no suggestion"):
    make_images.longest_handover([line for line in LOG if "accepted  " not in line])
