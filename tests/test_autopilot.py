"""Sequence types and the autopilot: statistics, junctions, reproducibility, MJX vs CPU."""

import dataclasses

import numpy as np
import pytest

from sats_jax import actions as A
from sats_jax.data import autopilot as AP
from sats_jax.data import generate as G
from sats_jax.data import sequences as Q
from sats_jax.data import store
from sats_jax.world import camera as K

MOVES = {A.ACTION_INDEX[c] for c in "FBLR"}


def run_lengths(actions, starts):
  out = []
  for s in starts:
    n = 1
    while s + n < len(actions) and actions[s + n] == actions[s]:
      n += 1
    out.append(n)
  return out


def test_type_counts_match_the_paper():
  assert len(Q.SEQUENCE_TYPES["real"]) == 6
  assert len(Q.SEQUENCE_TYPES["gm"]) == 22
  assert all(t.background == "b" and "P" not in t.letters and "N" not in t.letters for t in Q.SEQUENCE_TYPES["real"])
  assert all(t.letters[0] == "G" and t.letters[-1] == "D" for t in Q.SEQUENCE_TYPES["gm"])
  rotated = [t for t in Q.SEQUENCE_TYPES["gm"] if t.letters[1] in "PN"]
  assert len(rotated) == 12


def test_types_share_prefixes_and_split_at_junctions():
  junctions = Q.shared_prefixes(Q.SEQUENCE_TYPES["real"])
  assert junctions["G"] == ["F", "R"]          # the root splits
  assert junctions["GRF"] == ["D", "R"]         # after R then F: drop here or go right again
  assert junctions["GFRB"] == ["D", "R"]
  assert len(junctions) >= 5


def test_instance_statistics_match_the_model():
  rng = np.random.default_rng(0)
  lengths, taus = [], []
  for _ in range(300):
    for seq in Q.SEQUENCE_TYPES["gm"]:
      actions, tau, starts = Q.sample_instance(seq, rng)
      moves = [s for s in starts if actions[s] in MOVES]
      singles = [s for s in starts if actions[s] not in MOVES]
      assert run_lengths(actions, singles) == [1] * len(singles)
      lengths += run_lengths(actions, moves)
      runs = run_lengths(actions, list(starts))
      assert Q._inside([A.ACTIONS[actions[s]] for s in starts], runs, Q.START, Q.LIMITS)  # never clamps
      taus.append(tau)
  lengths, taus = np.asarray(lengths), np.concatenate(taus)
  assert abs(lengths.mean() - 10.0) < 0.5 and abs(lengths.std() - 2.0) < 0.3
  assert lengths.min() >= 1
  assert taus.min() >= 0.9 and taus.max() <= 1.1 and abs(taus.mean() - 1.0) < 0.01


def test_instances_are_reproducible_and_independent_of_order():
  a = AP.plan_instances("gm", 3, seed=7)
  b = AP.plan_instances("gm", 3, seed=7)
  c = AP.plan_instances("gm", 3, seed=8)
  assert all(np.array_equal(x.actions, y.actions) and np.array_equal(x.tau, y.tau) for x, y in zip(a, b))
  assert any(not np.array_equal(x.tau, y.tau) for x, y in zip(a, c))
  more = AP.plan_instances("gm", 5, seed=7)      # instance i of a type does not depend on how many
  by_key = {i.key: i for i in more}
  assert all(np.array_equal(by_key[x.key].actions, x.actions) for x in a)


def test_fixed_yaw_changes_the_yaw_only(tmp_path):
  drawn = AP.plan_instances("gm", 2, seed=3, unseen=True)
  fixed = AP.plan_instances("gm", 2, seed=3, unseen=True, fixed_yaw=13.0)
  assert all(i.yaw == 13.0 for i in fixed)
  assert [(i.key, i.background, i.seed) for i in fixed] == [(i.key, i.background, i.seed) for i in drawn]
  assert all(np.array_equal(a.tau, b.tau) for a, b in zip(fixed, drawn))
  assert {i.background for i in fixed} <= set(K.UNSEEN_BACKGROUNDS)
  seen = AP.plan_instances("gm", 1, seed=3, yaws=(0.0, 10.0, 20.0), fixed_yaw=-5.0)
  assert {i.yaw for i in seen} == {-5.0} and {i.background for i in seen} <= set(K.TRAIN_BACKGROUNDS)
  with pytest.raises(ValueError, match="finite"):
    AP.plan_instances("gm", 1, fixed_yaw=float("nan"))
  from sats_jax import cli
  assert cli.main(["generate", "--dataset", "gm", "--instances", "1", "--backend", "cpu", "--fixed-yaw", "nan",
                   "--out", str(tmp_path / "x")]) == 2
  assert not (tmp_path / "x").exists()


def test_unseen_looks_avoid_training_yaws_and_backgrounds():
  insts = AP.plan_instances("real", 20, seed=0, unseen=True)
  assert all(i.yaw not in (0.0, 10.0, 20.0) and -5 <= i.yaw <= 25 for i in insts)
  assert all(i.background in K.UNSEEN_BACKGROUNDS for i in insts)
  with pytest.raises(ValueError, match="positive"):
    AP.plan_instances("gm", 0)


def test_cpu_generate_then_resume(tmp_path):
  cfg = G.GenerateConfig(dataset="real", instances=1, backend="cpu", image_size=16, shard_size=2)
  stats = G.generate(cfg, tmp_path / "ds", progress=False)
  assert stats["sequences"] == 6 and stats["sequence_types"] == 6
  ds = store.load_dataset(tmp_path / "ds")
  ep = ds.episode(0)
  assert ep["rgb"].shape == (len(ep["actions"]) + 1, 16, 16, 3)
  # The object ends where the path says: it was carried and dropped on the table.
  final = ep["obj_pose"][-1, 0]
  assert float(final[1]) == pytest.approx(0.035, abs=3e-3)
  cfg2 = G.GenerateConfig(dataset="real", instances=2, backend="cpu", image_size=16, shard_size=2)
  stats2 = G.generate(cfg2, tmp_path / "ds", progress=False)    # resumes: adds only instance 1
  assert stats2["sequences"] == 12
  again = store.load_dataset(tmp_path / "ds").episode(0)
  np.testing.assert_array_equal(again["rgb"], ep["rgb"])


# The MJX tests below roll out three `real` episodes of one padded length at 16x16 on the world `generate`
# caches: one compile serves them all.
MJX_CAM = K.CameraConfig(height=16, width=16)


def _mjx_length() -> int:
  return max(len(i.actions) for i in AP.plan_instances("real", 1, seed=0))


@pytest.mark.slow
def test_mjx_batch_matches_cpu_rollout():
  from sats_jax.world.c_world import CWorld      # pylint: disable=g-import-not-at-top
  insts = [i for i in AP.plan_instances("real", 1, seed=3) if i.sequence_type in ("b0", "b3", "b5")]
  cam = MJX_CAM
  length = max(_mjx_length(), max(len(i.actions) for i in insts))
  batch = AP.rollout_batch(G._world("real", "mjx"), cam, insts, length)  # pylint: disable=protected-access
  cw = CWorld("real")
  for inst, ep in zip(insts, batch):
    ref = AP.rollout_cpu(cw, cam, inst)
    assert ep["rgb"].shape == ref["rgb"].shape
    np.testing.assert_allclose(ep["obj_pose"][:, :, :3], ref["obj_pose"][:, :, :3], atol=5e-3)
    assert (ep["seg"] == ref["seg"]).mean() > 0.99


@pytest.mark.slow
def test_mjx_generate_stores_each_batch_while_the_next_rolls_out(tmp_path, monkeypatch):
  """Six episodes in balanced device calls of at most four (two of three): batch k + 1 is dispatched
  before batch k is stored, and the dataset holds each episode as its own batch's rollout films it."""
  from sats_jax.world.mjx_world import MjxWorld  # pylint: disable=g-import-not-at-top
  order, dispatch, collect = [], AP.dispatch_batch, AP.collect_batch
  monkeypatch.setattr(AP, "dispatch_batch", lambda w, c, batch, n: (order.append(("dispatch", len(batch))),
                                                                     dispatch(w, c, batch, n))[1])
  monkeypatch.setattr(AP, "collect_batch", lambda batch, out: (order.append(("store", len(batch))),
                                                               collect(batch, out))[1])
  cfg = G.GenerateConfig(dataset="real", instances=1, backend="mjx", image_size=16, batch_size=4, shard_size=4)
  timings = {}
  stats = G.generate(cfg, tmp_path / "ds", progress=False, timings=timings)
  assert order == [("dispatch", 3), ("dispatch", 3), ("store", 3), ("store", 3)]
  assert stats["sequences"] == 6 and timings["rollout_s"] > 0 and timings["store_s"] > 0
  monkeypatch.undo()
  insts = AP.plan_instances("real", 1, seed=0)
  length = _mjx_length()
  world, cam = G._world("real", "mjx"), MJX_CAM  # pylint: disable=protected-access
  assert isinstance(world, MjxWorld)
  want = AP.rollout_batch(world, cam, insts[:3], length) + AP.rollout_batch(world, cam, insts[3:], length)
  ds = store.load_dataset(tmp_path / "ds")
  assert ds.keys == [(i.sequence_type, i.instance) for i in insts]
  for k, ep in enumerate(want):
    got = ds.episode(k)
    for name in ("actions", "rgb", "seg"):
      np.testing.assert_array_equal(got[name], ep[name])


@pytest.mark.parametrize("dataset", ["wb", "pb"])
def test_builders_place_every_object_in_its_slot(dataset):
  from sats_jax.world.c_world import CWorld      # pylint: disable=g-import-not-at-top
  insts = AP.plan_instances(dataset, 1, seed=0)
  assert len(insts) == 20 and len(Q.shared_prefixes(Q.SEQUENCE_TYPES[dataset])["G"]) == 2
  world = CWorld(dataset)
  cam = K.CameraConfig(height=8, width=8)
  for inst in insts[-2:]:                   # the last slot: everything below is already built
    slot = Q.SEQUENCE_TYPES[dataset][[t.name for t in Q.SEQUENCE_TYPES[dataset]].index(inst.sequence_type)].slot
    ep = AP.rollout_cpu(world, cam, inst)
    final = ep["obj_pose"][-1, :, :3]
    np.testing.assert_allclose(final[:slot + 1], np.asarray(world.scene.slots[:slot + 1]), atol=6e-3)


def test_real_look_differs_from_synthetic_and_moves():
  from sats_jax.world.c_world import CWorld      # pylint: disable=g-import-not-at-top
  inst = AP.plan_instances("real", 1, seed=0)[0]
  assert inst.look is not None and abs(inst.look["fov_scale"] - 1) <= 0.03
  world = CWorld("real")
  cam = K.CameraConfig(height=32, width=32)
  real = AP.rollout_cpu(world, cam, inst)
  plain = AP.rollout_cpu(world, cam, dataclasses.replace(inst, look=None))
  assert np.abs(real["rgb"].astype(int) - plain["rgb"]).mean() > 2.0       # shadows, cables, camera
  assert (real["seg"] != plain["seg"]).any()                                 # the camera moved a little
