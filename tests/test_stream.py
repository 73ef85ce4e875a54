"""Training on a stream of fresh episodes (``sats_jax.data.stream``): seeds, batches, the train loop.

The stream's pools are planned with seeds no dataset or mission uses; their
windows are the windows a stored dataset of the same episodes gives
(``pack_episodes`` + ``gather_windows``, the fixed-dataset path), and pass the
same checks (``input_pipeline.check_examples``); ``sats train --stream``
trains on them, records the pools it used and goes on with the next pool when
resumed.  The C backend rolls the pools out here (the MJX rollout is the one
``sats generate`` runs, tested in test_autopilot.py); 16x16 frames.
"""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from sats_jax.assist import calibration as CAL
from sats_jax.assist import operators as O
from sats_jax.data import autopilot as AP
from sats_jax.data import generate as G
from sats_jax.data import stream as S
from sats_jax.data import windows as W
from sats_jax.model import input_pipeline as I
from sats_jax.model import toy
from sats_jax.model import train as T

from test_train import TINY

CONFIG = S.StreamConfig(dataset="real", instances=1, refresh_steps=2, backend="cpu", length_multiple=8)


def _instance_seeds(instances) -> set[int]:
  return {int(i.seed) for i in instances}


def test_stream_seeds_are_disjoint_from_held_out_and_mission_seeds():
  assert O.MISSION_SEED_OFFSET + S.MISSION_SEED_LIMIT <= S.STREAM_SEED_BASE, "mission and stream plan seeds overlap"
  assert S.pool_seed(0) == S.STREAM_SEED_BASE and S.pool_seed(7) == S.STREAM_SEED_BASE + 7
  # plan seeds: above every dataset seed a run uses and every mission's (MISSION_SEED_OFFSET + seed)
  assert S.pool_seed(0) > O.MISSION_SEED_OFFSET + S.MISSION_SEED_LIMIT > O.MISSION_SEED_OFFSET + CAL.TRAINING_SEED_BASE
  with pytest.raises(ValueError, match="pool index"):
    S.pool_seed(-1)
  # episode seeds: the first pools against the shipped datasets' (seed 0, the paper's instances, whose 20 %
  # is the held-out split) and against held-out and calibration missions
  stream = set().union(*(_instance_seeds(AP.plan_instances("gm", 8, seed=S.pool_seed(k))) for k in range(4)))
  assert len(stream) == 4 * 8 * 22
  for dataset in ("gm", "real"):
    assert not stream & _instance_seeds(AP.plan_instances(dataset, G.PAPER_INSTANCES[dataset], seed=0))
  missions = set()
  for seed in (*range(5), *range(CAL.TRAINING_SEED_BASE, CAL.TRAINING_SEED_BASE + 5)):
    missions |= _instance_seeds(AP.plan_instances("gm", 2, seed=O.MISSION_SEED_OFFSET + seed))
  assert not stream & missions


def test_stream_config_refuses_bad_values():
  for bad, match in ((dict(dataset="nope"), "unknown stream dataset"), (dict(instances=0), "must be >= 1"),
                     (dict(share=0.0), r"share of a batch must be in \(0, 1\]"),
                     (dict(backend="gpu"), "backend must be mjx or cpu"), (dict(pools=0), "pools must be >= 1")):
    with pytest.raises(ValueError, match=match):
      S.StreamConfig(**bad).validate()


def test_a_stream_of_p_pools_cycles_their_seeds():
  fresh = S.EpisodeStream(CONFIG, TINY.model.image_size, TINY.model.c, min_context=1)
  cycled = S.EpisodeStream(S.StreamConfig(**{**CONFIG.to_dict(), "yaws": CONFIG.yaws, "pools": 3}),
                           TINY.model.image_size, TINY.model.c, min_context=1)
  assert [fresh.seed(k) for k in range(5)] == [S.pool_seed(k) for k in range(5)]
  assert [cycled.seed(k) for k in range(7)] == [S.pool_seed(k % 3) for k in range(7)]
  assert _instance_seeds(cycled.instances(4)) == _instance_seeds(fresh.instances(1))
  assert not _instance_seeds(fresh.instances(4)) & _instance_seeds(fresh.instances(1))


@pytest.fixture(scope="module")
def pool():
  stream = S.EpisodeStream(CONFIG, TINY.model.image_size, TINY.model.c, min_context=1)
  return stream, stream.pool(3)


def test_streamed_batches_are_the_stored_datasets_windows(pool):
  stream, p = pool
  insts = stream.instances(3)
  assert p.seed == S.pool_seed(3) and p.episodes == len(insts) == 6
  # the same episodes through the fixed-dataset path: rolled out, packed, their windows gathered
  episodes = [AP.rollout_cpu(stream.world, stream.cam, inst) for inst in insts]
  packed = W.pack_episodes(episodes)
  table = W.window_index(packed.length, context=TINY.model.c, min_context=1)
  assert p.windows == len(table)
  key = jax.random.key(5)
  got = jax.device_get(S.batch(p.arrays, key, batch_size=64, context=TINY.model.c, future=TINY.model.L))
  rows = table[np.asarray(jax.random.randint(key, (64,), 0, len(table)))]   # the rows S.batch drew
  assert len({tuple(r) for r in rows}) > 20                               # many windows, none padded
  want = W.gather_windows(jax.device_put(packed), rows[:, 0], rows[:, 1], context=TINY.model.c,
                          future=TINY.model.L)
  for k in I.BATCH_FIELDS:
    np.testing.assert_array_equal(got[k], np.asarray(getattr(want, k)), err_msg=k)
  # well-formed: the full windows pass in-memory examples' checks (shapes, dtypes, index ranges), the
  # warm-start ones (t < c) hold NO_ACTION exactly before the episode's start
  full = rows[:, 1] >= TINY.model.c
  assert 0 < full.sum() < len(rows)
  checked = I.check_examples({k: v[full] for k, v in got.items()}, TINY.model, "streamed windows")
  assert checked["obs_frames"].shape == (full.sum(), TINY.model.c, 16, 16, 3)
  padded = rows[:, 1:2] - TINY.model.c + np.arange(TINY.model.c) < 0
  np.testing.assert_array_equal(got["obs_actions"] < 0, padded)
  assert got["future_valid"][:, 0].all()
  assert S.BATCH_FIELDS == I.BATCH_FIELDS


def test_sats_train_on_a_stream_records_its_pools_and_resumes(tmp_path):
  held_out = toy.toy_examples(8, size=16, context=3, future=4, seed=0)   # the held-out data
  work = tmp_path / "run"
  result = T.train_and_evaluate(TINY, held_out, work, steps=4, seed=0, progress=False, eval_every=4,
                                checkpoint_every=2, stream=CONFIG)
  assert int(result.state.step) == 4 and np.isfinite(result.train_metrics["loss"])
  record = json.loads((work / S.STREAM_FILE).read_text())
  assert record["pools"] == [0, 1] and record["plan_seeds"] == [S.pool_seed(0), S.pool_seed(1)]
  assert record["stream"]["dataset"] == "real" and record["episodes_per_pool"] == 6
  assert record["generate_s_per_pool"] > 0 and record["refresh_periods_timed"] == 1   # steps 0-1, then pool 1
  assert record["generate_share_of_step_time"] == pytest.approx(
      min(1.0, record["generate_s_per_pool"] / record["refresh_period_s"]))
  assert "action_accuracy" in result.eval_metrics           # evaluated on the held-out data
  resumed = T.train_and_evaluate(TINY, held_out, work, steps=6, seed=0, progress=False, eval_every=6,
                                 checkpoint_every=2, stream=CONFIG)
  assert resumed.start_step == 4 and int(resumed.state.step) == 6
  assert json.loads((work / S.STREAM_FILE).read_text())["pools"] == [0, 2]   # steps 4-5: pool 2, a fresh one
  changed = S.StreamConfig(**{**CONFIG.to_dict(), "yaws": CONFIG.yaws, "refresh_steps": 3})
  with pytest.raises(ValueError, match="other refresh_steps .*refresh_steps=2"):   # pools would be mixed up
    T.train_and_evaluate(TINY, held_out, work, steps=8, seed=0, progress=False, stream=changed)
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  info = json.loads((bundle.export_bundle(work, tmp_path / "bundle") / bundle.INFO_FILE).read_text())
  assert info["stream"]["plan_seeds"] == [S.pool_seed(0), S.pool_seed(2)]   # the bundle says what it learnt from
  with pytest.raises(ValueError, match="multiple of the 1 devices|at least one each"):
    T.train_and_evaluate(TINY, held_out, tmp_path / "bad", steps=1, progress=False,
                         stream=S.StreamConfig(dataset="real", instances=1, backend="cpu", share=0.01))


def test_the_cli_takes_the_streams_weight_last(tmp_path, capsys):
  from sats_jax import cli
  rc = cli.main(["train", "--data", str(tmp_path / "none"), "--stream", "real", "--weights", "1",
                 "--workdir", str(tmp_path / "w"), "--config", "small"])
  assert rc == 2
  assert "one for the stream (last): 2, got 1" in capsys.readouterr().err


def test_a_share_below_one_joins_the_datas_training_windows(tmp_path):
  """share 0.5 of a batch of 8: 4 windows of the stream's pool, then 4 of the data's training split."""
  examples = toy.toy_examples(8, size=16, context=3, future=4, seed=0)
  train_src, _ = I.load_sources(examples, TINY.model)
  shardings = T.make_mesh()
  key = jax.random.key(3)
  config = S.StreamConfig(dataset="real", instances=1, refresh_steps=2, backend="cpu", length_multiple=8, share=0.5)
  feed = T._StreamFeed(config, TINY, shardings, train_src, key, 0, tmp_path)  # pylint: disable=protected-access
  assert (feed.n_stream, feed.n_data) == (4, 4)
  got = jax.device_get(feed.batch(3))                                         # step 3: pool 1
  assert feed.current.index == 1 and feed.next.index == 2
  stream = S.batch(feed.current.arrays, jax.random.fold_in(feed.stream_key, 3), batch_size=4, context=3, future=4)
  fetch, _ = T.make_fetchers(train_src, 4, shardings)
  data = fetch(T.replicate(train_src.arrays, shardings), key, *T.epoch_offset(3, 4, train_src.size))
  for k in I.BATCH_FIELDS:
    np.testing.assert_array_equal(got[k], np.concatenate([np.asarray(stream[k]), np.asarray(data[k])]), err_msg=k)
  assert "2 from" not in feed.description() and "4 from train" in feed.description()
  feed.batch(9)                                                               # a jump: step 9's pools
  assert (feed.current.index, feed.next.index) == (4, 5) and feed.current.seed == S.pool_seed(4)
