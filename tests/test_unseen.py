"""The pieces of ``experiments/unseen.py`` (issue #7): yaw ranges, pooled missions, worst yaws, bad input."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = str(Path(__file__).resolve().parent.parent)
if ROOT not in sys.path:
  sys.path.insert(0, ROOT)

from experiments import unseen as U  # noqa: E402  pylint: disable=g-import-not-at-top


def test_parse_yaws_ranges_lists_and_errors():
  assert U.parse_yaws("-5:25") == [float(y) for y in range(-5, 26)]
  assert U.parse_yaws("3, 1,1") == [1.0, 3.0]
  for bad in ("5:1", "", "a:b", "1:2:3", "x", "nan", "1,inf"):
    with pytest.raises(ValueError, match="--yaws"):
      U.parse_yaws(bad)


def _mission(manual, autonomous, dice_mean, dice_n, episodes=2):
  return {"manual_commands": manual, "autonomous_commands": autonomous, "episodes": episodes,
          "accepted_dice_mean": {"mean": dice_mean, "std": 0.0, "n": dice_n}}


def test_pool_missions_counts_commands_and_weights_dice():
  pooled = U.pool_missions([_mission(10, 30, 0.5, 2), _mission(30, 10, 0.8, 6), _mission(0, 0, float("nan"), 0)])
  assert pooled["car"] == pytest.approx(40 / 80) and pooled["tasks"] == 6 and pooled["accepted"] == 8
  assert pooled["dice_accepted"] == pytest.approx((0.5 * 2 + 0.8 * 6) / 8)
  assert U.pool_missions([_mission(1, 1, float("nan"), 0)])["dice_accepted"] is None


def _row(yaw, value, seen=False):
  return {"yaw": yaw, "seen_in_training": seen, "backgrounds": ["c"], "car": value,
          "future_action_accuracy": value, "dice": None if yaw == 7 else value}


def test_summarize_reports_the_worst_unseen_yaw_and_the_verdict():
  rows = [_row(-5, 0.6), _row(0, 0.1, seen=True), _row(3, 0.9), _row(7, 0.85)]
  reference = [_row(0, 1.0, seen=True), _row(10, 0.8, seen=True)]
  s = U.summarize(rows, reference, (0.0, 10.0, 20.0))
  assert s["worst_yaw"]["car"]["yaw"] == -5 and s["worst_yaw_any"]["car"]["yaw"] == 0   # seen yaws apart
  assert s["reference_mean"]["car"] == pytest.approx(0.9)
  assert s["retained"]["car"] == pytest.approx(0.6 / 0.9) and s["graceful"]["car"] is False
  assert s["worst_yaw"]["dice"]["yaw"] == -5                                            # None skipped
  assert s["by_distance"]["5"]["yaws"] == [-5] and s["by_distance"]["3"]["yaws"] == [3, 7]
  assert s["background_effect"] == {"0": {"car": pytest.approx(-0.9), "future_action_accuracy": pytest.approx(-0.9),
                                          "dice": pytest.approx(-0.9)}}


@pytest.mark.parametrize("argv", [["--yaws=9:1"], ["--episodes", "0"], ["--instances", "0"],
                                  ["--train-seconds", "0"], ["--checkpoint", "/nonexistent/sats"]])
def test_bad_input_exits_2(argv, capsys):
  with pytest.raises(SystemExit) as e:
    U.main(argv)
  assert e.value.code == 2 and "error" in capsys.readouterr().err


def test_a_bundle_trained_at_other_yaws_is_refused(tmp_path, capsys):
  """A bundle whose bundle.json names training yaws other than the runner's is an error, not a mislabelled table."""
  import json  # pylint: disable=g-import-not-at-top
  import shutil  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import bundle as BU  # pylint: disable=g-import-not-at-top
  model = tmp_path / "gm_yaws5"
  shutil.copytree(BU.ASSETS / "gm_small", model)
  info = json.loads((model / BU.INFO_FILE).read_text())
  (model / BU.INFO_FILE).write_text(json.dumps({**info, "yaws": [5.0]}))
  with pytest.raises(SystemExit) as e:
    U.main(["--checkpoint", str(model), "--quick"])
  err = capsys.readouterr().err
  assert e.value.code == 2 and "trained at yaws [5.0]" in err and "--yaws 0,10,20" in err

