"""The Wall / Pyramid Builder runner's own pieces (experiments/builders.py): placement check, plans, layouts."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from sats_jax.actions import ACTIONS
from sats_jax.world import scene as S

ROOT = str(Path(__file__).resolve().parent.parent)
if ROOT not in sys.path:
  sys.path.insert(0, ROOT)
from experiments import builders as B  # noqa: E402  pylint: disable=g-import-not-at-top

MOVES = {"R": (1, 0), "L": (-1, 0), "F": (0, -1), "B": (0, 1)}


def _walk(scene, actions):
  """(x, z) of the carriage at each G and D of ``actions`` from S."""
  x, z = scene.source
  stops = {}
  for a in actions:
    letter = ACTIONS[int(a)]
    if letter in MOVES:
      x, z = x + MOVES[letter][0] * S.STEP, z + MOVES[letter][1] * S.STEP
    elif letter in "GD":
      stops[letter] = (round(x, 6), round(z, 6))
  return stops


def test_placement_on_hand_made_positions():
  slots = np.array([[0.0, 0.02, -0.15], [0.1, 0.06, -0.15], [0.2, 0.02, -0.15]])
  halves = np.array([[0.05, 0.02, 0.025]] * 3)
  level = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
  exact = B.placement(slots, slots, halves, level)
  assert exact["ok"].all() and exact["share"] == 1.0
  np.testing.assert_allclose(exact["tilt_deg"], np.zeros(3), rtol=0, atol=1e-6)
  # within a quarter of the half-size along every axis: still placed; just past it: not
  near = slots + np.array([0.24, -0.24, 0.24]) * halves
  assert B.placement(near, slots, halves, level)["ok"].all()
  off = slots.copy()
  off[0, 0] += 0.26 * halves[0, 0]          # X
  off[1, 1] += 2 * halves[1, 1]             # resting one brick too high
  off[2, 2] -= S.STEP                       # one grid step forward
  out = B.placement(off, slots, halves, level)
  assert out["ok"].tolist() == [False, False, False] and out["share"] == 0.0
  assert float(out["error"][2, 2]) == pytest.approx(-S.STEP)
  # a brick in its place but tilted 10 degrees about Z fails; without quats tilt is not tested
  tilted = level.copy()
  tilted[1] = [np.cos(np.radians(5)), 0.0, 0.0, np.sin(np.radians(5))]
  out = B.placement(slots, slots, halves, tilted)
  assert out["ok"].tolist() == [True, False, True] and float(out["share"]) == pytest.approx(2 / 3)
  assert float(out["tilt_deg"][1]) == pytest.approx(10.0)
  assert B.placement(slots, slots, halves)["ok"].all()
  with pytest.raises(ValueError, match="must match"):
    B.placement(slots[:2], slots, halves)


def test_correction_plan_goes_to_the_block_then_to_its_slot():
  scene = S.make_scene("pb")
  seq = B.correction_type(scene, 1, (0.05, 0.0))
  assert (seq.letters, seq.lengths, seq.slot) == ("RFGFD", (14, 6, 1, 4, 1), 1)
  for obj, at in ((1, (0.05, 0.0)), (3, (0.30, -0.10)), (0, (-0.15, -0.20))):
    seq = B.correction_type(scene, obj, at)
    actions = np.concatenate([[list(ACTIONS).index(c)] * n for c, n in zip(seq.letters, seq.lengths)])
    stops = _walk(scene, actions)
    assert stops["G"] == pytest.approx(at)
    assert stops["D"] == pytest.approx((scene.slots[obj][0], scene.slots[obj][2]))
  assert "L" in B.correction_type(scene, 3, (0.30, -0.10)).letters
  assert "B" in B.correction_type(scene, 0, (-0.15, -0.20)).letters


def test_wrong_start_layout_and_its_checks():
  scene = S.make_scene("pb")
  pos = B.wrong_start_layout(scene, 4, {1: (0.05, 0.0), 3: (0.30, -0.10)})
  slots = np.asarray(scene.slots)
  np.testing.assert_allclose(pos[[0, 2]], slots[[0, 2]], rtol=1e-6, atol=1e-12)
  np.testing.assert_allclose(pos[1], [0.05, 0.025, 0.0], rtol=1e-6, atol=1e-12)
  np.testing.assert_allclose(pos[3], [0.30, 0.025, -0.10], rtol=1e-6, atol=1e-12)
  np.testing.assert_allclose(pos[4:], np.array([[o.pos[0], o.half[1], o.pos[1]] for o in scene.objects[4:]]), rtol=1e-6, atol=1e-12)
  at_s = np.hypot(pos[:, 0] - scene.source[0], pos[:, 2] - scene.source[1]) < 1e-6
  assert not at_s.any()
  with pytest.raises(ValueError, match="not among the laid slots"):
    B.wrong_start_layout(scene, 4, {5: (0.05, 0.0)})
  with pytest.raises(ValueError, match="off the"):
    B.wrong_start_layout(scene, 4, {1: (0.06, 0.0)})
  with pytest.raises(ValueError, match="overlaps block 2"):
    B.wrong_start_layout(scene, 4, {1: (0.125, -0.10)})
  with pytest.raises(ValueError, match="reach"):
    B.wrong_start_layout(scene, 4, {1: (0.50, 0.0)})


def test_wrong_start_plan_corrects_first_then_builds_the_rest():
  tasks = B.wrong_start_tasks("pb", 4, {3: (0.30, -0.10), 1: (0.05, 0.0)}, seed=3)
  names = [t.name for t in tasks]
  assert names[:2] == ["fix1/0", "fix3/0"]
  assert [B.placed_object(n) for n in names] == [1, 3, 4, 5, 6, 7, 8, 9]
  assert tasks[0].positions is not None and all(t.positions is not None for t in tasks[2:])
  fed = B.feeds(tasks)
  assert fed["fix1/0"] is None and fed["fix3/0"] is None and [fed[n] for n in names[2:]] == [4, 5, 6, 7, 8, 9]
  assert ACTIONS[tasks[0].actions[0]] == "R" and ACTIONS[tasks[0].actions[-1]] == "D"
  assert np.all((tasks[0].tau >= 0.9) & (tasks[0].tau <= 1.1))
  with pytest.raises(ValueError):
    B.placed_object("b3/0")


def test_build_tasks_one_per_slot_in_order_ending_at_the_slot():
  scene = S.make_scene("wb")
  tasks = B.build_tasks("wb", seed=1)
  assert [B.placed_object(t.name) for t in tasks] == list(range(len(scene.slots)))
  for k, t in enumerate(tasks):
    assert t.letters[0] == "G" and t.letters[-1] == "D" and t.letters.count("D") == 1
    assert _walk(scene, t.actions)["D"] == pytest.approx((scene.slots[k][0], scene.slots[k][2]))
  assert [t.name for t in B.build_tasks("wb", seed=1)] == [t.name for t in tasks]   # deterministic
  with pytest.raises(ValueError):
    B.build_tasks("gm")


def test_build_site_keeps_the_world_and_feeds_the_next_brick():
  import dataclasses  # pylint: disable=g-import-not-at-top
  from sats_jax.assist.sim_robot import SimRobotConfig  # pylint: disable=g-import-not-at-top
  scene = S.make_scene("pb")
  tasks = B.build_tasks("pb", seed=0)[:3]
  site = B.BuildSite(SimRobotConfig(scene="pb", image_size=8), tasks[0].positions, [0, 1, None])
  site.reset(positions=None)
  sm = site.world.sm
  pos = site.world.object_poses(site.state)[:, :3]
  np.testing.assert_allclose(pos[0], B.feed_position(scene, 0), rtol=0, atol=1e-9)
  # as if task 1 had left block 0 in its slot, turned 30 degrees about Y and still spinning, and block 5 nudged
  qpos, qvel = site.state.qpos.copy(), site.state.qvel.copy()
  q0, v0, q5 = sm.object_qpos[0], sm.object_qvel[0], sm.object_qpos[5]
  qpos[q0:q0 + 3] = scene.slots[0]
  qpos[q0 + 3:q0 + 7] = [np.cos(np.radians(15)), 0.0, np.sin(np.radians(15)), 0.0]
  qvel[v0 + 4] = 0.2
  qpos[q5] += 0.01
  site._state = dataclasses.replace(site.state, qpos=qpos, qvel=qvel)  # pylint: disable=protected-access
  obs = site.reset(positions=tasks[1].positions)   # the mission's perfect layout is ignored
  after = site.world.object_poses(site.state)
  np.testing.assert_allclose(after[0, :3], scene.slots[0], rtol=1e-6, atol=1e-12)
  np.testing.assert_allclose(after[0, 3:], qpos[q0 + 3:q0 + 7], rtol=1e-6, atol=1e-12)
  assert float(site.state.qvel[v0 + 4]) == pytest.approx(0.2)
  np.testing.assert_allclose(after[1, :3], B.feed_position(scene, 1), rtol=1e-6, atol=1e-12)
  np.testing.assert_allclose(after[1, 3:], [1, 0, 0, 0], rtol=1e-6, atol=1e-12)
  assert float(after[5, 0]) == pytest.approx(float(qpos[q5]))
  assert int(site.state.held) == -1 and obs.frame.shape == (8, 8, 3)
  # the geoms were moved with the objects (what the camera renders)
  g = int(np.flatnonzero(sm.geom_object == 0)[0])
  np.testing.assert_allclose(site.state.geom_xpos[g], scene.slots[0], rtol=1e-6, atol=1e-12)
  # a correction task (None): nothing is fed, nothing moves
  site.reset()
  np.testing.assert_allclose(site.world.object_poses(site.state)[:, :3], after[:, :3], rtol=1e-6, atol=1e-12)


def test_correction_order_waits_for_a_covered_slot_and_refuses_a_cycle():
  scene = S.make_scene("pb")
  slot = lambda k: (scene.slots[k][0], scene.slots[k][2])  # noqa: E731
  # block 3 lies in slot 1: it moves first, then block 1 into the freed slot
  misplaced = {1: (0.05, 0.0), 3: slot(1)}
  start = B.wrong_start_layout(scene, 4, misplaced)
  assert B.correction_order(scene, start, misplaced) == [3, 1]
  assert [t.name for t in B.wrong_start_tasks("pb", 4, misplaced)[:2]] == ["fix3/0", "fix1/0"]
  # none covers another's slot: block order
  misplaced = {1: (0.05, 0.0), 3: (0.30, -0.10)}
  assert B.correction_order(scene, B.wrong_start_layout(scene, 4, misplaced), misplaced) == [1, 3]
  # blocks 1 and 3 swapped: each waits for the other
  swapped = {1: slot(3), 3: slot(1)}
  with pytest.raises(ValueError, match="cover each other"):
    B.correction_order(scene, B.wrong_start_layout(scene, 4, swapped), swapped)
  with pytest.raises(ValueError, match="its own slot"):
    B.wrong_start_layout(scene, 4, {1: slot(1)})


def test_the_quick_run_writes_its_record_with_each_task_plan(tmp_path):
  """The runner end to end (untrained tiny models, one build a mission): what it writes, not what it scores."""
  import json  # pylint: disable=g-import-not-at-top
  assert B.main(["--quick", "--out-dir", str(tmp_path)]) == 0
  record = json.loads((tmp_path / "builders.json").read_text())
  builds = [b for run in record["runs"].values() for b in run["per_build"]]
  assert builds and all(b["tasks"] for b in builds)
  for task in (t for b in builds for t in b["tasks"]):
    assert task["plan"] and set(task["plan"]) <= set(ACTIONS) | set(" \u00d70123456789"), task
