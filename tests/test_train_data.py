"""Tests of training from a dataset folder, and of the errors on bad input (data, workdir, NaN loss).

A tiny dataset of toy episodes (``sats_jax.model.toy``, 16x16) is written with
the store's ``DatasetWriter``; every error must name its cause and leave what
was saved as it was.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from sats_jax.data import store
from sats_jax.model import checkpoints as ckpt
from sats_jax import cli  # the sats command (model registers train on it)
from sats_jax.model import configs as C
from sats_jax.model import toy
from sats_jax.model import train as T

TINY = C.get_config("small", image_size=16, c=3, L=4, conv_features=8, mlp_features=32, visual_features=16,
                    lstm_layers=2, lstm_features=32, batch_size=8, log_every=5, eval_every=1000,
                    checkpoint_every=1000, eval_examples=16, learning_rate=3e-3)


def _store_episode(ep: dict) -> dict:
  actions = ep["actions"]
  starts = np.flatnonzero(np.r_[True, actions[1:] != actions[:-1]]).astype(np.int16)
  n = len(actions)
  return {**ep, "tau": np.ones(n, np.float32), "obj_pose": np.zeros((n + 1, 1, 7), np.float32),
          "subseq_start": starts}


def write_toy_dataset(out, episodes_per_type: int = 3, size: int = 16, complete: bool = True):
  episodes = toy.toy_episodes(4 * episodes_per_type, size=size, seed=1)
  writer = store.DatasetWriter(out, "gm", size, shard_size=4)
  for k, ep in enumerate(episodes):
    seq_type = toy.SEQUENCE_TYPES[k % 4]
    writer.add(_store_episode(ep), {"sequence_type": seq_type, "dataset": "gm", "background": "a", "yaw": 0.0,
                                    "seed": k, "instance": k // 4})
  if complete:
    writer.close()
  else:
    writer.flush()
  return out


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
  return write_toy_dataset(tmp_path_factory.mktemp("data") / "toy")


def _listing(root):
  return sorted((str(p.relative_to(root)), p.stat().st_mtime_ns, p.stat().st_size)
                for p in root.rglob("*") if p.is_file())


def test_trains_from_a_dataset_folder(tmp_path, dataset_dir):
  result = T.train_and_evaluate(TINY, str(dataset_dir), tmp_path / "run", steps=3, progress=False)
  assert int(result.state.step) == 3
  assert result.eval_metrics["examples"] > 0  # split_episodes held out instances of every type
  assert np.isfinite(result.train_metrics["loss"])
  assert ckpt.latest_step(ckpt.manager(tmp_path / "run")) == 3


def test_time_limit_stops_evaluated_and_checkpointed_and_resumes(tmp_path, dataset_dir):
  from sats_jax.model import report
  run = tmp_path / "run"
  first = T.train_and_evaluate(TINY, str(dataset_dir), run, steps=6, progress=False, time_limit_s=0.0)
  assert int(first.state.step) == 1 and first.eval_metrics["step"] == 1
  assert ckpt.latest_step(ckpt.manager(run)) == 1
  records = report.read_metrics(run)
  assert all(r["elapsed_s"] >= 0 for r in records) and {r["split"] for r in records} == {"train", "eval"}
  rest = T.train_and_evaluate(TINY, str(dataset_dir), run, steps=6, progress=False)
  assert rest.start_step == 1 and int(rest.state.step) == 6


def test_warm_start_windows_are_trained_on_but_not_evaluated(dataset_dir):
  from sats_jax.model import input_pipeline as I
  full_train, full_test = I.dataset_sources(str(dataset_dir), TINY.model)
  warm_train, warm_test = I.dataset_sources(str(dataset_dir), TINY.model, min_context=1)
  episodes = full_train.arrays[0].length
  assert full_train.size == int(np.sum(np.maximum(episodes - 3, 0)))
  assert warm_train.size == int(np.sum(np.maximum(episodes - 1, 0)))  # t = 1, 2 added per episode
  assert warm_test.size == full_test.size                            # held-out: full windows only
  batch = jax.jit(warm_train.gather)(warm_train.arrays, np.arange(4, dtype=np.int32))
  assert (np.asarray(batch["obs_actions"])[0, :2] == -1).all()        # the first window is t = 1


def test_evaluate_folder_scores_every_full_window_of_a_folder(dataset_dir):
  from sats_jax.model import evaluate as E
  from sats_jax.model import input_pipeline as I
  train, test = I.dataset_sources(str(dataset_dir), TINY.model)
  every = I.folder_source(str(dataset_dir), TINY.model)
  assert every.size == train.size + test.size                        # all episodes, full windows (t >= c)
  params = T.init_state(TINY, jax.random.key(0), T.make_mesh()).params
  out = E.evaluate_folder(params, TINY.model, dataset_dir, batch_size=8, max_examples=12)
  assert out["windows"] == every.size and out["examples"] == 12
  assert 0.0 <= out["action_accuracy"] <= 1.0 and 0.0 <= out["fg_dice"] <= 1.0
  with pytest.raises(ValueError, match="32x32"):
    I.folder_source(str(dataset_dir), C.get_config("small", image_size=32).model)


def test_incompatible_workdir_is_refused_untouched(tmp_path, dataset_dir):
  workdir = tmp_path / "run"
  T.train_and_evaluate(TINY, str(dataset_dir), workdir, steps=1, progress=False)
  before = _listing(workdir)
  other = C.get_config("small", image_size=16, c=3, L=4, conv_features=8, mlp_features=32, visual_features=16,
                       lstm_layers=2, lstm_features=24, batch_size=8)
  with pytest.raises(ckpt.CheckpointError, match=r"lstm_features: 32 vs 24"):
    T.train_and_evaluate(other, str(dataset_dir), workdir, steps=2, progress=False)
  assert _listing(workdir) == before


def test_bad_data_errors_name_the_cause(tmp_path, dataset_dir):
  with pytest.raises(store.DatasetError, match="is not a folder"):
    T.train_and_evaluate(TINY, str(tmp_path / "nope"), tmp_path / "w1", steps=1, progress=False)
  big = C.get_config("small", image_size=32, c=3, L=4, batch_size=8)
  with pytest.raises(ValueError, match=r"has 16x16 frames but the model config expects 32x32"):
    T.train_and_evaluate(big, str(dataset_dir), tmp_path / "w2", steps=1, progress=False)
  partial = write_toy_dataset(tmp_path / "partial", complete=False)
  with pytest.raises(store.DatasetError, match="incomplete"):
    T.train_and_evaluate(TINY, str(partial), tmp_path / "w3", steps=1, progress=False)
  corrupt = write_toy_dataset(tmp_path / "corrupt")
  shard = corrupt / "shard_00001.npz"
  data = bytearray(shard.read_bytes())
  data[len(data) // 2] ^= 0xFF
  shard.write_bytes(bytes(data))
  with pytest.raises(store.DatasetError, match="shard_00001.npz"):
    T.train_and_evaluate(TINY, str(corrupt), tmp_path / "w4", steps=1, progress=False)
  examples = toy.toy_examples(4, size=8, context=3, future=4)
  with pytest.raises(ValueError, match=r"obs_frames must have shape .* image 16x16"):
    T.train_and_evaluate(TINY, examples, tmp_path / "w5", steps=1, progress=False)
  assert not any((tmp_path / f"w{i}").exists() for i in range(1, 6))  # nothing written on bad input


def test_nan_loss_stops_with_the_last_good_checkpoint(tmp_path):
  examples = toy.toy_examples(8, size=16, context=3, future=4)
  with pytest.raises(T.TrainingError, match=r"the loss is nan at step \d"):
    T.train_and_evaluate(TINY, examples, tmp_path / "run", steps=6, learning_rate=1e38, log_every=1,
                         checkpoint_every=1, progress=False)
  steps = ckpt.manager(tmp_path / "run").all_steps()
  assert steps and max(steps) < 6
  restored = ckpt.restore(ckpt.manager(tmp_path / "run"), max(steps), T.abstract_state(TINY, T.make_mesh()))
  assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(restored.params))


def test_cli_errors_exit_2(tmp_path, dataset_dir, capsys):
  code = cli.main(["train", "--data", str(tmp_path / "missing"), "--config", "small",
                   "--workdir", str(tmp_path / "w"), "--steps", "1", "--quiet"])
  assert code == 2
  err = capsys.readouterr().err
  assert err.startswith("sats train: error: ") and "missing" in err
  code = cli.main(["train", "--data", str(dataset_dir), "--config", "small", "--workdir", str(tmp_path / "w"),
                   "--quiet"])
  err = capsys.readouterr().err
  assert code == 2 and "has 16x16 frames" in err and "pass --image-size 16" in err
  assert not (tmp_path / "w").exists()
