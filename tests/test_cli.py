"""The ``sats`` command: play, generate, datasets; bad input exits 2 and writes nothing."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from sats_jax import cli
from sats_jax.data import store


def sats(*args) -> int:
  return cli.main([str(a) for a in args])


def test_play_writes_frames_sheet_and_trace(tmp_path, capsys):
  out = tmp_path / "play"
  assert sats("play", "--actions", "G,R,R,R,D", "--out", out, "--image-size", 32) == 0
  trace = json.loads((out / "trace.json").read_text())
  assert isinstance(trace, list) and len(trace) == 5
  assert [e["action"] for e in trace] == list("GRRRD")
  assert trace[0]["held"] == "block0" and trace[-1]["held"] is None
  assert all(set(e["objects"]) == {"block0", "cylinder0", "block1"} for e in trace)
  assert trace[2]["fg_centroid"] is not None and len(trace[2]["fg_centroid"]) == 2
  assert (out / "contact_sheet.png").exists() and (out / "frame_005.png").exists()
  assert "wrote 6 frames" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--actions", "G,X,D"], "unknown action 'X' at position 1"),
    (["--actions", ","], "empty action script"),
    (["--background", "zz"], "unknown background"),
])
def test_play_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, args, message):
  out = tmp_path / "play"
  assert sats("play", *args, "--out", out) == 2
  assert message in capsys.readouterr().err
  assert not out.exists() and not list(tmp_path.iterdir())


def test_play_keeps_an_existing_folder(tmp_path, capsys):
  out = tmp_path / "play"
  out.mkdir()
  (out / "keep.txt").write_text("mine")
  assert sats("play", "--actions", "G", "--out", out) == 2
  assert "not empty" in capsys.readouterr().err
  assert (out / "keep.txt").read_text() == "mine"
  blocked = tmp_path / "file"
  blocked.write_text("x")
  assert sats("play", "--actions", "G", "--out", blocked / "sub") == 2


def test_generate_stats_show_patterns_and_errors(tmp_path, capsys):
  ds = tmp_path / "ds"
  assert sats("generate", "--dataset", "real", "--instances", 1, "--backend", "cpu", "--image-size", 16,
              "--out", ds) == 0
  capsys.readouterr()
  assert sats("datasets", "stats", ds, "--json") == 0
  stats = json.loads(capsys.readouterr().out)
  for key in ("sequences", "sequence_types", "actions_total", "actions_per_letter", "subsequence_length_mean",
              "subsequence_length_std", "subsequences_per_sequence_mean", "image_size"):
    assert key in stats
  assert stats["sequences"] == 6 and stats["actions_per_letter"]["G"] == 6
  assert sats("datasets", "show", ds, "--episode", 0, "--out", tmp_path / "ep.png") == 0
  assert sats("datasets", "patterns", "--dataset", "gm", "--out", tmp_path / "pat.png") == 0
  assert (tmp_path / "ep.png").exists() and (tmp_path / "pat.png").exists()
  before = sorted(p.name for p in ds.iterdir())
  # A folder holding another dataset, N <= 0, an unknown dataset: exit 2, nothing touched.
  assert sats("generate", "--dataset", "gm", "--instances", 1, "--backend", "cpu", "--out", ds) == 2
  assert sats("generate", "--dataset", "gm", "--instances", 0, "--backend", "cpu", "--out", tmp_path / "x") == 2
  with pytest.raises(SystemExit):
    sats("generate", "--dataset", "zz", "--out", tmp_path / "y")
  assert sorted(p.name for p in ds.iterdir()) == before
  # A corrupt shard is named in the error.
  shard = next(ds.glob("shard_*.npz"))
  data = bytearray(shard.read_bytes())
  data[len(data) // 2] ^= 0xFF
  shard.write_bytes(bytes(data))
  capsys.readouterr()
  assert sats("datasets", "stats", ds) == 2
  assert shard.name in capsys.readouterr().err


def test_killed_generate_resumes_to_the_same_dataset(tmp_path):
  """Kill a CPU generate mid-run, run it again: the result equals an uninterrupted run."""
  args = [sys.executable, "-m", "sats_jax.cli", "generate", "--dataset", "real", "--instances", "3",
          "--backend", "cpu", "--image-size", "8", "--shard-size", "2"]
  env = {**os.environ, "JAX_PLATFORMS": "cpu"}
  full = tmp_path / "full"
  subprocess.run(args + ["--out", str(full)], check=True, env=env, capture_output=True, timeout=300)
  part = tmp_path / "part"
  proc = subprocess.Popen(args + ["--out", str(part)], env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
  deadline = time.time() + 240
  while time.time() < deadline:          # wait until at least one shard is committed
    if (part / "manifest.json").exists() and json.loads((part / "manifest.json").read_text())["shards"]:
      break
    time.sleep(0.05)
  proc.send_signal(signal.SIGKILL)
  proc.wait()
  killed = store.load_dataset(part)       # loads: whatever it holds is whole
  assert 0 < len(killed) <= 18 and not killed.complete
  subprocess.run(args + ["--out", str(part)], check=True, env=env, capture_output=True, timeout=300)
  a, b = store.load_dataset(full), store.load_dataset(part)
  assert b.complete and sorted(a.keys) == sorted(b.keys)
  by_key = {k: i for i, k in enumerate(b.keys)}
  for i, k in enumerate(a.keys):
    ea, eb = a.episode(i), b.episode(by_key[k])
    np.testing.assert_array_equal(ea["actions"], eb["actions"])
    np.testing.assert_array_equal(ea["rgb"], eb["rgb"])
