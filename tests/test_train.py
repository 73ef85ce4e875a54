"""Tests of training: the step learns (overfits a batch), traces once, checkpoints and resumes exactly.

All on the CPU with a tiny model (16x16 frames, c=3, L=4) and the toy world of
``sats_jax.model.toy``; ``train_and_evaluate`` is given in-memory examples.
"""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from sats_jax.model import checkpoints as ckpt
from sats_jax.model import configs as C
from sats_jax.model import network as N
from sats_jax.model import report
from sats_jax.model import toy
from sats_jax.model import train as T

TINY = C.get_config("small", image_size=16, c=3, L=4, conv_features=8, mlp_features=32, visual_features=16,
                    lstm_layers=2, lstm_features=32, batch_size=8, log_every=5, eval_every=1000,
                    checkpoint_every=1000, eval_examples=16, learning_rate=3e-3)


@pytest.fixture(scope="module")
def examples():
  return toy.toy_examples(8, size=16, context=3, future=4, seed=0)


def _same_trees(a, b):
  a, b = jax.device_get(a), jax.device_get(b)
  assert jax.tree.structure(a) == jax.tree.structure(b)
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(x, y)


def test_overfits_one_batch_and_traces_once(examples):
  shardings = T.make_mesh()
  traces = T.TRACE_COUNTS["train_step"]
  step = T.jitted_steps(TINY, shardings).train_step  # the one train_and_evaluate uses
  state = T.init_state(TINY, jax.random.key(0), shardings)
  for i in range(TINY.model.lstm_layers):  # init_params: forget-gate biases at 1, the other biases 0
    cell = state.params["recurrent"][f"cells_{i}"]
    np.testing.assert_array_equal(cell["hf"]["bias"], N.FORGET_BIAS)
    np.testing.assert_array_equal(cell["hi"]["bias"], 0.0)
  batch = jax.device_put({k: v[:8] for k, v in examples.items() if k != "episode"}, shardings.batch)
  key = jax.device_put(jax.random.key(1), shardings.replicated)
  first = None
  for _ in range(120):
    state, metrics = step(state, batch, key)
    first = first or jax.device_get(metrics)
    if float(metrics["action_accuracy"]) == 1.0 and float(metrics["transition_accuracy"]) > 0.95:
      break
  metrics = jax.device_get(metrics)
  assert T.TRACE_COUNTS["train_step"] - traces <= 1  # 0 when an earlier test compiled it
  assert T.TRACE_COUNTS["train_step"] >= 1
  assert int(state.step) <= 120
  assert float(metrics["action_accuracy"]) == 1.0
  assert metrics["transition_loss"] < 0.5 * first["transition_loss"]
  assert metrics["loss"] < 0.25 * first["loss"]


def test_loss_decreases_on_toy_data(tmp_path, examples):
  result = T.train_and_evaluate(TINY, examples, tmp_path / "run", steps=40, seed=0, progress=False,
                                eval_every=40)
  records = report.read_metrics(tmp_path / "run")
  train = [r for r in records if r["split"] == "train"]
  assert [r["step"] for r in train] == list(range(5, 45, 5))
  assert train[-1]["loss"] < 0.6 * train[0]["loss"]
  evals = [r for r in records if r["split"] == "eval"]
  assert len(evals) == 1 and evals[0]["step"] == 40
  ev = result.eval_metrics
  assert len(ev["action_accuracy_per_step"]) == TINY.model.L
  assert 0.0 <= ev["fg_dice"] <= 1.0 and ev["acss_pixel_accuracy"] > 0.5
  assert (tmp_path / "run" / report.CURVE_FILE).stat().st_size > 1000
  saved = json.loads((tmp_path / "run" / ckpt.CONFIG_FILE).read_text())
  assert C.config_from_dict(saved).model == TINY.model


def test_save_restore_round_trip(tmp_path):
  shardings = T.make_mesh()
  state = T.init_state(TINY, jax.random.key(3), shardings)
  mngr = ckpt.manager(tmp_path, 2)
  assert ckpt.save(mngr, 7, state, TINY)
  assert not ckpt.save(mngr, 7, state, TINY)  # an existing step is never replaced
  restored = ckpt.restore(ckpt.manager(tmp_path, 2), 7, T.abstract_state(TINY, shardings))
  _same_trees(restored, state)
  assert isinstance(restored, T.TrainState)
  assert restored.params["encoder"]["conv0"]["kernel"].sharding == shardings.replicated
  assert (tmp_path / "checkpoints" / "7" / "config").is_dir()


def test_resumed_run_equals_uninterrupted(tmp_path, examples):
  kwargs = dict(seed=5, progress=False, checkpoint_every=3, eval_every=1000)
  straight = T.train_and_evaluate(TINY, examples, tmp_path / "a", steps=7, **kwargs)
  first = T.train_and_evaluate(TINY, examples, tmp_path / "b", steps=4, **kwargs)   # "killed" after step 4
  assert first.start_step == 0
  resumed = T.train_and_evaluate(TINY, examples, tmp_path / "b", steps=7, **kwargs)
  assert resumed.start_step == 4
  assert int(resumed.state.step) == 7
  _same_trees(resumed.state.params, straight.state.params)
  _same_trees(resumed.state.opt_state, straight.state.opt_state)
  steps = sorted(int(p.name) for p in (tmp_path / "b" / "checkpoints").iterdir() if p.name.isdigit())
  assert steps == [3, 4, 6, 7][-TINY.train.max_checkpoints:]
  # metrics.jsonl reads as one run: no record repeated by the resume.
  train_steps = [r["step"] for r in report.read_metrics(tmp_path / "b") if r["split"] == "train"]
  assert train_steps == sorted(set(train_steps))
  done = T.train_and_evaluate(TINY, examples, tmp_path / "b", steps=7, **kwargs)
  assert done.start_step == 7 and not done.train_metrics


def test_data_order_is_a_pure_function_of_seed_and_step():
  key = jax.random.key(0)
  size, batch = 10, 4
  ids = lambda step: np.asarray(T.batch_ids(key, *T.epoch_offset(step, batch, size), batch_size=batch, size=size))
  stream = np.concatenate([ids(s) for s in range(5)])  # 20 positions = 2 epochs of 10
  assert sorted(stream[:10]) == list(range(10)) and sorted(stream[10:]) == list(range(10))
  np.testing.assert_array_equal(ids(3), ids(3))
  big = np.asarray(T.batch_ids(key, *T.epoch_offset(1, 25, size), batch_size=25, size=size))
  assert big.shape == (25,) and big.min() >= 0 and big.max() < size


def test_resuming_with_other_windows_is_refused(tmp_path):
  saved = C.get_config("small", image_size=16, c=4, min_context=1)
  ckpt.write_config(tmp_path, saved)
  ckpt.check_workdir(tmp_path, saved)                                    # the same run: fine
  with pytest.raises(ckpt.CheckpointError, match="pass --min-context 1"):
    ckpt.check_workdir(tmp_path, C.get_config("small", image_size=16, c=4, min_context=0))
