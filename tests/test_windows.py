"""Tests of windowing: a hand-checked episode, JAX vs the NumPy oracle, the split.

The hand-made episode has 5 actions and 2x2 labels; its expected ACSS targets
are written out below so a reader can check them on paper.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sats_jax.actions import ACTION_INDEX, FG_OFFSET, NUM_ACSS
from sats_jax.data import store as S
from sats_jax.data import windows as W

G, F, B, L, R, D, P, N = (ACTION_INDEX[a] for a in "GFBLRDPN")
BG, RA, FG = 0, 1, 2
# ACSS indices: BG 0, RA 1, FG-G 2, FG-F 3, FG-B 4, FG-L 5, FG-R 6, FG-D 7, FG-P 8, FG-N 9
S_BG, S_RA, FG_F, FG_R, FG_D = 0, 1, 3, 6, 7


def hand_episode() -> dict:
  """T = 5 actions G R R F D; frames 0..5 of 2x2 labels."""
  seg = np.array([
      [[BG, FG], [RA, BG]],  # f0
      [[BG, FG], [RA, RA]],  # f1
      [[FG, BG], [RA, BG]],  # f2
      [[FG, BG], [BG, RA]],  # f3
      [[BG, BG], [FG, RA]],  # f4
      [[BG, BG], [FG, BG]],  # f5 (after the last action: never a target)
  ], np.uint8)
  rgb = np.arange(6 * 2 * 2 * 3, dtype=np.uint8).reshape(6, 2, 2, 3)
  return {"actions": np.array([G, R, R, F, D], np.int8), "rgb": rgb, "seg": seg}


def other_episode(t: int = 3, seed: int = 1, size: int = 2) -> dict:
  rng = np.random.default_rng(seed)
  return {"actions": rng.integers(0, 8, t).astype(np.int8),
          "rgb": rng.integers(0, 256, (t + 1, size, size, 3), dtype=np.uint8),
          "seg": rng.integers(0, 3, (t + 1, size, size), dtype=np.uint8)}


# c = 2, L = 3: windows at t = 2, 3, 4.
EXPECTED = {
    2: dict(obs_actions=[G, R], future_actions=[R, F, D], future_valid=[True, True, True],
            init_state=[[S_BG, FG_R], [S_RA, S_RA]],                 # acss(f1, R)
            future_states=[[[FG_R, S_BG], [S_RA, S_BG]],             # acss(f2, R)
                           [[FG_F, S_BG], [S_BG, S_RA]],             # acss(f3, F)
                           [[S_BG, S_BG], [FG_D, S_RA]]]),           # acss(f4, D)
    3: dict(obs_actions=[R, R], future_actions=[F, D, D], future_valid=[True, True, False],
            init_state=[[FG_R, S_BG], [S_RA, S_BG]],                 # acss(f2, R)
            future_states=[[[FG_F, S_BG], [S_BG, S_RA]],
                           [[S_BG, S_BG], [FG_D, S_RA]],
                           [[S_BG, S_BG], [FG_D, S_RA]]]),           # padding repeats t = 4
    4: dict(obs_actions=[R, F], future_actions=[D, D, D], future_valid=[True, False, False],
            init_state=[[FG_F, S_BG], [S_BG, S_RA]],                 # acss(f3, F)
            future_states=[[[S_BG, S_BG], [FG_D, S_RA]]] * 3),
}


def as_numpy(tree):
  return jax.tree.map(np.asarray, tree)


def assert_windows_equal(got, want):
  for name, g, w in zip(W.Windows._fields, got, want):
    np.testing.assert_array_equal(np.asarray(g), np.asarray(w), err_msg=name)
    assert np.asarray(g).dtype == np.asarray(w).dtype, name


def test_hand_made_episode_targets():
  episodes = [other_episode(), hand_episode()]
  packed = W.pack_episodes(episodes, ids=None)
  index = W.window_index(packed.length, context=2)
  np.testing.assert_array_equal(index, [[0, 2], [1, 2], [1, 3], [1, 4]])
  for impl in ("jax", "numpy"):
    if impl == "jax":
      got = as_numpy(W.gather_windows(jax.device_put(packed), index[:, 0], index[:, 1], context=2, future=3))
    else:
      got = W.windows_reference(episodes, index, context=2, future=3)
    assert got.future_states.dtype == np.int32 and got.future_valid.dtype == np.bool_
    assert got.obs_frames.shape == (4, 2, 2, 2, 3) and got.obs_frames.dtype == np.uint8
    for row, t in enumerate([2, 3, 4], start=1):
      want = EXPECTED[t]
      for name, value in want.items():
        np.testing.assert_array_equal(getattr(got, name)[row], value, err_msg=f"{impl} t={t} {name}")
      np.testing.assert_array_equal(got.obs_frames[row], hand_episode()["rgb"][t - 2:t])
      assert got.episode[row] == 1 and got.t[row] == t


def test_transition_pairs():
  packed = W.pack_episodes([hand_episode()])
  batch = W.gather_windows(packed, np.array([0]), np.array([2]), context=2, future=3)
  prev, nxt = W.transition_pairs(batch)
  want = EXPECTED[2]
  np.testing.assert_array_equal(prev[0], [want["init_state"]] + want["future_states"][:2])
  np.testing.assert_array_equal(nxt[0], want["future_states"])
  ref_prev, _ = W.transition_pairs(W.windows_reference([hand_episode()], [[0, 2]], context=2, future=3))
  np.testing.assert_array_equal(ref_prev, prev)
  # The FG state reached by transition j carries future action j.
  for j, a in enumerate(want["future_actions"]):
    states = np.asarray(nxt[0, j])
    assert set(states[states >= 2].tolist()) == {2 + a}


@pytest.mark.parametrize("context,future", [(3, 4), (W.CONTEXT, W.FUTURE)])
def test_jax_equals_reference(context, future):
  lengths = [1, context, context + 1, 7, 25, 40]
  episodes = [other_episode(t, seed=k, size=8) for k, t in enumerate(lengths)]
  ids = [5, 0, 4, 2, 1, 3]  # packed order differs from dataset order
  packed = W.pack_episodes(episodes, ids=ids)
  index = W.window_index(packed.length, context=context)
  assert len(index) == sum(max(0, t - context) for t in np.array(lengths)[ids])
  got = as_numpy(W.gather_windows(jax.device_put(packed), index[:, 0], index[:, 1], context=context, future=future))
  want = W.windows_reference([episodes[k] for k in ids], index, context, future, episode_ids=ids)
  assert_windows_equal(got, want)
  assert got.future_states.max() < NUM_ACSS


def test_warm_start_window_by_hand():
  """t = 1 with c = 2: one padded slot (NO_ACTION, frame f0), then the real G at f0."""
  episodes = [hand_episode()]
  packed = W.pack_episodes(episodes)
  index = W.window_index(packed.length, context=2, min_context=1)
  np.testing.assert_array_equal(index, [[0, 1], [0, 2], [0, 3], [0, 4]])
  rgb = hand_episode()["rgb"]
  for impl in ("jax", "numpy"):
    if impl == "jax":
      got = as_numpy(W.gather_windows(jax.device_put(packed), index[:, 0], index[:, 1], context=2, future=3))
    else:
      got = W.windows_reference(episodes, index, context=2, future=3)
    np.testing.assert_array_equal(got.obs_actions[0], [W.NO_ACTION, G], err_msg=impl)
    np.testing.assert_array_equal(got.obs_frames[0], rgb[[0, 0]], err_msg=impl)
    np.testing.assert_array_equal(got.future_actions[0], [R, R, F], err_msg=impl)
    np.testing.assert_array_equal(got.init_state[0], [[S_BG, 2], [S_RA, S_BG]], err_msg=impl)  # acss(f0, G)
    for row, t in enumerate([2, 3, 4], start=1):   # the full windows are unchanged
      np.testing.assert_array_equal(got.obs_actions[row], EXPECTED[t]["obs_actions"], err_msg=impl)


@pytest.mark.parametrize("context,min_context", [(4, 0), (4, 1), (W.CONTEXT, 3)])
def test_warm_start_jax_equals_reference(context, min_context):
  lengths = [1, 2, context, context + 1, 9, 30]
  episodes = [other_episode(t, seed=k, size=4) for k, t in enumerate(lengths)]
  packed = W.pack_episodes(episodes)
  index = W.window_index(packed.length, context=context, min_context=min_context)
  assert len(index) == sum(max(0, t - min_context) for t in lengths)
  assert index[:, 1].min() == min_context
  got = as_numpy(W.gather_windows(jax.device_put(packed), index[:, 0], index[:, 1], context=context, future=5))
  assert_windows_equal(got, W.windows_reference(episodes, index, context, 5))
  assert (got.obs_actions[got.t < context] == W.NO_ACTION).any()
  assert (got.obs_actions[got.t >= context] >= 0).all()


def test_cold_start_window_by_hand():
  """t = 0 with c = 2: both slots padding (NO_ACTION, f0); the state is acss(seg[0], START_ACTION = D)."""
  episodes = [hand_episode()]
  packed = W.pack_episodes(episodes)
  index = W.window_index(packed.length, context=2, min_context=0)
  np.testing.assert_array_equal(index[:2], [[0, 0], [0, 1]])
  rgb = hand_episode()["rgb"]
  fg_d = FG_OFFSET + D
  assert W.START_ACTION == ACTION_INDEX["D"]
  for impl in ("jax", "numpy"):
    if impl == "jax":
      got = as_numpy(W.gather_windows(jax.device_put(packed), index[:, 0], index[:, 1], context=2, future=3))
    else:
      got = W.windows_reference(episodes, index, context=2, future=3)
    np.testing.assert_array_equal(got.obs_actions[0], [W.NO_ACTION, W.NO_ACTION], err_msg=impl)
    np.testing.assert_array_equal(got.obs_frames[0], rgb[[0, 0]], err_msg=impl)
    np.testing.assert_array_equal(got.future_actions[0], [G, R, R], err_msg=impl)
    np.testing.assert_array_equal(got.init_state[0], [[S_BG, fg_d], [S_RA, S_BG]], err_msg=impl)
    np.testing.assert_array_equal(got.init_state[1], [[S_BG, 2], [S_RA, S_BG]], err_msg=impl)  # t = 1 as before


def test_window_index_rejects_a_bad_min_context():
  for bad in (-1, 11):
    with pytest.raises(ValueError, match="min_context"):
      W.window_index([20], context=10, min_context=bad)


def test_gather_traces_once():
  episodes = [other_episode(t, seed=t, size=4) for t in (12, 15, 30)]
  packed = jax.device_put(W.pack_episodes(episodes))
  index = W.window_index(packed.length, context=4)
  gather = jax.jit(chex.assert_max_traces(W.batch_windows, n=1), static_argnames=("context", "future"))
  rng = np.random.default_rng(0)
  for _ in range(3):
    rows = index[rng.integers(0, len(index), 8)]
    batch = gather(packed, rows[:, 0], rows[:, 1], context=4, future=6)
  assert batch.future_states.shape == (8, 6, 4, 4)


def test_normalize_frames():
  frames = np.array([0, 127, 255], np.uint8)
  np.testing.assert_allclose(W.normalize_frames(frames), [-1.0, 127 / 127.5 - 1, 1.0], atol=1e-6)
  assert W.normalize_frames(frames).dtype == np.float32
  out = W.normalize_frames(jnp.asarray(frames))
  assert isinstance(out, jax.Array) and out.dtype == jnp.float32


def meta_list(counts: dict[str, int], repeats: int = 1) -> list[dict]:
  return [{"sequence_type": t, "instance": i} for t, n in counts.items() for i in range(n) for _ in range(repeats)]


def test_split_by_instance_stratified_deterministic():
  counts = {"gm-0": 10, "gm-1": 5, "gm-2": 2, "gm-3": 1}
  meta = meta_list(counts, repeats=2)  # two episodes (say two yaws) per instance
  train, test = W.split_episodes(meta, 0.2, seed=0)
  assert sorted(np.concatenate([train, test]).tolist()) == list(range(len(meta)))
  assert not set(train.tolist()) & set(test.tolist())
  side = {}
  for k in train:
    side.setdefault((meta[k]["sequence_type"], meta[k]["instance"]), set()).add("train")
  for k in test:
    side.setdefault((meta[k]["sequence_type"], meta[k]["instance"]), set()).add("test")
  assert all(len(s) == 1 for s in side.values())  # an instance never straddles the split
  test_instances = {t: sum(1 for (tt, _), s in side.items() if tt == t and s == {"test"}) for t in counts}
  assert test_instances == {"gm-0": 2, "gm-1": 1, "gm-2": 1, "gm-3": 0}
  again = W.split_episodes(meta, 0.2, seed=0)
  np.testing.assert_array_equal(again[0], train)
  np.testing.assert_array_equal(again[1], test)
  others = [tuple(W.split_episodes(meta, 0.2, seed=s)[1].tolist()) for s in range(1, 6)]
  assert any(o != tuple(test.tolist()) for o in others)
  # Adding a type leaves the other types' splits alone.
  more = meta + meta_list({"gm-9": 4})
  np.testing.assert_array_equal(W.split_episodes(more, 0.2, seed=0)[1][:len(test)], test)
  with pytest.raises(ValueError, match="test_fraction"):
    W.split_episodes(meta, 1.0)


def test_windows_from_a_stored_dataset(tmp_path):
  with S.DatasetWriter(tmp_path / "ds", "gm", 4, shard_size=2) as writer:
    for k, t in enumerate([5, 9, 4, 12, 7]):
      ep = other_episode(t, seed=k, size=4)
      writer.add({**ep, "tau": np.ones(t, np.float32), "obj_pose": np.zeros((t + 1, 1, 7), np.float32),
                  "subseq_start": np.flatnonzero(np.diff(ep["actions"], prepend=-1)).astype(np.int16)},
                 {"sequence_type": f"type-{k % 2}", "dataset": "gm", "background": "a", "yaw": 0.0,
                  "seed": k, "instance": k})
  ds = S.load_dataset(tmp_path / "ds")
  train, test = W.split_episodes(ds.meta, 0.5, seed=0)
  packed = W.pack_episodes(ds, train)
  np.testing.assert_array_equal(packed.episode_id, train)
  index = W.window_index(packed, context=3)
  got = as_numpy(W.gather_windows(packed, index[:, 0], index[:, 1], context=3, future=4))
  want = W.windows_reference([ds.episode(int(k)) for k in train], index, 3, 4, episode_ids=train)
  assert_windows_equal(got, want)
  assert set(got.episode.tolist()) <= set(train.tolist())
