"""``experiments/junctions.py``'s scoring on a hand-made case: a "stay" decoder is late at every junction."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = str(Path(__file__).resolve().parent.parent)
if ROOT not in sys.path:
  sys.path.insert(0, ROOT)

from experiments import junctions as J  # noqa: E402  pylint: disable=g-import-not-at-top
from sats_jax.actions import NUM_ACSS, NUM_ACTIONS, parse_actions  # noqa: E402
from sats_jax.assist.predictor import Prediction, init_states_from  # noqa: E402

H = W = 4
C, L = 3, 4


class _Episodes:
  """One episode GRRFFD whose frames are blank and whose FG is one fixed pixel."""

  def __init__(self):
    self.actions = np.asarray(parse_actions("GRRFFD"), np.int32)
    seg = np.zeros((len(self.actions) + 1, H, W), np.uint8)
    seg[:, 1, 1] = 2
    self.ep = {"actions": self.actions, "rgb": np.zeros((len(self.actions) + 1, H, W, 3), np.uint8), "seg": seg}
    self.keys = [("toy", 0)]

  def episode(self, i):
    return self.ep


class _StayPredictor:
  """Transition rows are the identity ("stay"); the action head is told the truth (a perfect head)."""
  context, horizon, image_size = C, L, (H, W)

  def __init__(self, truth):
    self.truth = truth

  def predict(self, frames, actions, segs):
    n = len(actions)
    transitions = np.broadcast_to(np.eye(NUM_ACSS, dtype=np.float32), (n, L, H, W, NUM_ACSS, NUM_ACSS))
    head = np.zeros((n, L, NUM_ACTIONS), np.float32)
    t = np.minimum(np.arange(n), len(self.truth) - 2) + 1    # window i is t = i + 1 (a padded batch repeats the last)
    head[np.arange(n), 0, self.truth[t]] = 1.0
    return Prediction(action_probs=head, transitions=transitions,
                      init_states=np.asarray(init_states_from(segs, np.asarray(actions)[:, -1])))


def test_a_stay_decoder_is_late_at_every_junction_and_right_elsewhere():
  episodes = _Episodes()
  out = J.score(_StayPredictor(episodes.actions), episodes)
  # a[1..5] = R R F F D against a[0..4] = G R R F F: junctions at t = 1 (G->R), 3 (R->F), 5 (F->D).
  assert out["junction"]["windows"] == 3 and out["other"]["windows"] == 2
  assert out["junction"]["head_accuracy"] == 1.0
  assert out["junction"]["top1_accuracy"] == 0.0 and out["junction"]["top5_accuracy"] == 0.0
  assert out["other"]["top1_accuracy"] == 1.0


def test_bad_checkpoint_is_a_clear_error(tmp_path, capsys):
  with pytest.raises(SystemExit):
    J.main(["--checkpoints", str(tmp_path / "nope")])
  assert "no such folder" in capsys.readouterr().err
