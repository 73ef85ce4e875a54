"""Tests of the shipped-model bundle: export from a workdir, load, same predictions; corrupt files refused."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from sats_jax.assist import bundle as BU
from sats_jax.assist import predictor as P
from sats_jax.model import checkpoints as ckpt
from sats_jax.model import configs as C
from sats_jax.model import train as T


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  config = C.get_config("small", image_size=16, c=3, L=4, conv_features=8, mlp_features=32, visual_features=16,
                        lstm_layers=2, lstm_features=32, min_context=2)
  root = tmp_path_factory.mktemp("run")
  state = T.init_state(config, jax.random.key(3), T.make_mesh())
  ckpt.write_config(root, config)
  mngr = ckpt.manager(root)
  ckpt.save(mngr, 7, state, config)
  mngr.close()
  return root


def _window(seed=0):
  rng = np.random.default_rng(seed)
  return (rng.integers(0, 256, (2, 3, 16, 16, 3), dtype=np.uint8), rng.integers(0, 8, (2, 3)).astype(np.int32),
          rng.integers(0, 3, (2, 16, 16)).astype(np.uint8))


def test_export_then_load_predicts_the_same(workdir, tmp_path):
  out = BU.export_bundle(workdir, tmp_path / "b", info={"command": "test"})
  assert BU.is_bundle(out) and not BU.is_bundle(workdir)
  info = json.loads((out / BU.INFO_FILE).read_text())
  assert info["command"] == "test" and info["min_context"] == 2 and info["params_bytes"] > 0
  assert sorted(p.name for p in out.iterdir()) == sorted([BU.CONFIG_FILE, BU.PARAMS_FILE, BU.INFO_FILE])
  want = P.load_predictor(workdir).predict(*_window())
  loaded = P.load_predictor(out)                 # load_predictor knows bundles
  assert loaded.min_context == 2
  got = loaded.predict(*_window())
  for g, w in zip(got, want):
    np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


def test_corrupt_or_incomplete_bundles_are_refused(workdir, tmp_path):
  out = BU.export_bundle(workdir, tmp_path / "b")
  blob = (out / BU.PARAMS_FILE).read_bytes()
  (out / BU.PARAMS_FILE).write_bytes(blob[:-10])
  with pytest.raises(BU.BundleError, match="checksum"):
    BU.load_bundle(out)
  (out / BU.PARAMS_FILE).unlink()
  with pytest.raises(BU.BundleError, match="params.msgpack is missing"):
    BU.load_bundle(out)


@pytest.mark.parametrize("dataset", ["gm", "wb", "pb"])
def test_the_shipped_bundles_load_if_present(dataset):
  path = BU.bundled_for(dataset)
  if path is None:
    pytest.skip(f"no bundled {dataset} model in this checkout")
  predictor = BU.load_bundle(path)
  info = BU.bundled_info(path)
  assert info["params_bytes"] <= 20 * 2**20 and info["command"]
  assert info.get("dataset", "gm") == dataset
  assert BU.bundled_for("real") == BU.bundled_for("gm")     # the paper: synthetic training, real test
  if path.name == dataset:   # the shipped 64x64 model (``<dataset>_small``: the 16x16 one, kept for tests)
    assert info["image_size"] == 64 and predictor.image_size == (64, 64) and info["dataset"] == dataset
  h, w = predictor.image_size
  out = predictor.predict(np.zeros((1, predictor.context, h, w, 3), np.uint8),
                          np.zeros((1, predictor.context), np.int32), np.zeros((1, h, w), np.uint8))
  np.testing.assert_allclose(np.asarray(out.transitions).sum(-1), 1.0, rtol=1e-5)


def test_the_demo_records_the_bundled_model_it_used(capsys):
  from sats_jax import cli  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import demo  # pylint: disable=g-import-not-at-top
  if BU.bundled_for("gm") is None:
    pytest.skip("no bundled gm model in this checkout")
  record = demo.model_record(BU.BUNDLED, given=False)
  config = json.loads((BU.BUNDLED / BU.CONFIG_FILE).read_text())
  assert record == {"source": "bundle", "id": BU.BUNDLED.name, "info": BU.bundled_info(), "config": config}
  assert demo.model_record(BU.BUNDLED, given=True)["source"] == "checkpoint"
  with pytest.raises(SystemExit):
    cli.main(["demo", "--help"])
  text = " ".join(capsys.readouterr().out.split())
  assert "on the model that ships with the package" in text and "unless --checkpoint is given" in text
  assert f"sats_jax/assets/{BU.BUNDLED.name}," in text           # the bundle it uses, by name


def test_results_name_a_shipped_bundle_by_its_repository_path():
  """A runner's model record holds no machine's absolute path for a bundle inside the package."""
  import sys  # pylint: disable=g-import-not-at-top
  from pathlib import Path  # pylint: disable=g-import-not-at-top
  root = Path(__file__).resolve().parent.parent
  if str(root) not in sys.path:
    sys.path.insert(0, str(root))
  from experiments import common  # pylint: disable=g-import-not-at-top
  if BU.bundled_for("gm") is None:
    pytest.skip("no bundled gm model in this checkout")
  stub = type("Stub", (), {"image_size": (64, 64), "context": 10, "horizon": 20})()
  record = common.model_record(str(BU.BUNDLED.resolve()), False, stub)
  assert record["checkpoint"] == f"sats_jax/assets/{BU.BUNDLED.name}"
  assert record["bundle"]["git_commit"] == BU.bundled_info(BU.BUNDLED)["git_commit"]
