"""Tests of the episode store: round trip, resume after a kill, corruption, mismatch, stats.

Tiny 8x8 episodes made by hand; the store's own arrays are compared with what
went in.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from sats_jax.actions import ACTION_INDEX, ACTIONS
from sats_jax.data import cli as D
from sats_jax.data import store as S

H = W = 8
N_OBJ = 2


def make_episode(letters: str, seed: int = 0, image_size=(H, W)) -> dict:
  """An episode whose actions are ``letters`` and whose pixels are random."""
  rng = np.random.default_rng(seed)
  actions = np.array([ACTION_INDEX[c] for c in letters], np.int8)
  t = len(actions)
  starts = [0] + [i for i in range(1, t) if letters[i] != letters[i - 1]]
  return {
      "actions": actions,
      "tau": rng.uniform(0.9, 1.1, t).astype(np.float32),
      "rgb": rng.integers(0, 256, (t + 1, *image_size, 3), dtype=np.uint8),
      "seg": rng.integers(0, 3, (t + 1, *image_size), dtype=np.uint8),
      "obj_pose": rng.normal(size=(t + 1, N_OBJ, 7)).astype(np.float32),
      "subseq_start": np.array(starts, np.int16),
  }


def make_meta(seq_type: str, instance: int, background: str = "a", yaw: float = 0.0) -> dict:
  return {"sequence_type": seq_type, "dataset": "gm", "background": background, "yaw": yaw,
          "seed": 1000 + instance, "instance": instance}


JOBS = [  # (letters, meta)
    ("GRRRFFD", make_meta("gm-0", 0)),
    ("GRRFFFFD", make_meta("gm-0", 1)),
    ("GLLLD", make_meta("gm-1", 0, "b", 15.0)),
    ("GPFFFD", make_meta("gm-1", 1, "b", 15.0)),
    ("GNBBD", make_meta("gm-2", 0, "b", -15.0)),
]


def write_all(out, jobs=JOBS, shard_size=2, **writer_options):
  with S.DatasetWriter(out, "gm", (H, W), shard_size=shard_size, **writer_options) as writer:
    for k, (letters, meta) in enumerate(jobs):
      writer.add(make_episode(letters, seed=k), meta)
  return out


def assert_same_dataset(a: S.Dataset, b: S.Dataset):
  assert len(a) == len(b)
  assert a.meta == b.meta
  for k in range(len(a)):
    ea, eb = a.episode(k), b.episode(k)
    for name in S.EPISODE_ARRAYS:
      assert ea[name].dtype == eb[name].dtype
      np.testing.assert_array_equal(ea[name], eb[name])
  sa, sb = a.stats(), b.stats()
  assert sa == sb


def test_round_trip(tmp_path):
  out = write_all(tmp_path / "ds")
  ds = S.load_dataset(out)
  assert len(ds) == len(JOBS) and ds.image_size == (H, W) and ds.complete and ds.name == "gm"
  assert ds.meta == [meta for _, meta in JOBS]
  assert ds.keys == [("gm-0", 0), ("gm-0", 1), ("gm-1", 0), ("gm-1", 1), ("gm-2", 0)]
  np.testing.assert_array_equal(ds.lengths, [7, 8, 5, 6, 5])
  for k, (letters, meta) in enumerate(JOBS):
    want, got = make_episode(letters, seed=k), ds.episode(k)
    assert got["meta"] == meta
    for name in S.EPISODE_ARRAYS:
      assert got[name].dtype == S._ARRAYS[name][0]  # pylint: disable=protected-access
      np.testing.assert_array_equal(got[name], want[name])
    assert not got["rgb"].flags.writeable  # views into the shared cache
  # The folder: 3 shards (2 + 2 + 1), no debris, readable with NumPy alone.
  assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "shard_00000.npz", "shard_00001.npz",
                                                   "shard_00002.npz"]
  manifest = json.loads((out / "manifest.json").read_text())
  assert manifest["actions"] == list("GFBLRDPN") and manifest["labels"] == {"BG": 0, "RA": 1, "FG": 2}
  assert manifest["format_version"] == S.FORMAT_VERSION and manifest["image_size"] == [H, W]
  assert [s["episodes"] for s in manifest["shards"]] == [2, 2, 1]
  assert manifest["episodes"][2]["actions"] == "GLLLD" and manifest["episodes"][2]["shard"] == "shard_00001.npz"
  raw = np.load(out / "shard_00001.npz")
  ao, fo = raw["action_offsets"], raw["frame_offsets"]
  np.testing.assert_array_equal(ao, [0, 5, 11])
  np.testing.assert_array_equal(fo, [0, 6, 13])
  np.testing.assert_array_equal(raw["rgb"][fo[1]:fo[2]], make_episode("GPFFFD", seed=3)["rgb"])
  assert ds.stats() == {**manifest["stats"], "shards": 3, "complete": True}


def _killed_after(out, n: int):
  """A writer (shards of 2) killed after adding the first ``n`` jobs: whole shards committed, the rest lost."""
  writer = S.DatasetWriter(out, "gm", (H, W), shard_size=2)
  for k, (letters, meta) in enumerate(JOBS[:n]):
    writer.add(make_episode(letters, seed=k), meta)
  del writer


def test_resume_after_kill_equals_uninterrupted(tmp_path):
  whole = S.load_dataset(write_all(tmp_path / "whole"))
  out = tmp_path / "killed"
  _killed_after(out, 3)  # episode 2 was only queued, never committed
  (out / ".shard_00001.npz.x1y2.tmp").write_bytes(b"half a shard")
  (out / "shard_00001.npz").write_bytes(b"renamed but never committed")
  partial = S.load_dataset(out)
  assert len(partial) == 2 and not partial.complete

  writer = S.DatasetWriter(out, "gm", (H, W), shard_size=2)
  assert writer.done_keys() == {("gm-0", 0), ("gm-0", 1)}
  assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "shard_00000.npz"]
  for k, (letters, meta) in enumerate(JOBS):
    if S.episode_key(meta) not in writer.done_keys():
      writer.add(make_episode(letters, seed=k), meta)
  writer.close()
  resumed = S.load_dataset(out)
  assert resumed.complete
  assert_same_dataset(resumed, whole)


def test_commits_encode_each_entry_once_and_summarize_at_the_end(tmp_path, monkeypatch):
  """A commit after every shard costs its own entries, not all of them again (quadratic in a long run)."""
  encoded, summaries = [], []
  dumps, summarize = S.json.dumps, S.summarize
  monkeypatch.setattr(S.json, "dumps", lambda obj, *a, **k: (encoded.append(obj), dumps(obj, *a, **k))[1])
  monkeypatch.setattr(S, "summarize", lambda *a, **k: (summaries.append(1), summarize(*a, **k))[1])
  out = tmp_path / "ds"
  with S.DatasetWriter(out, "gm", (H, W), shard_size=1) as writer:
    for k, (letters, meta) in enumerate(JOBS):
      writer.add(make_episode(letters, seed=k), meta)
      partial = json.loads((out / "manifest.json").read_text())
      assert len(partial["episodes"]) == k + 1 and partial["stats"] is None and not partial["complete"]
  entries = [o for o in encoded if isinstance(o, dict) and "key" in o]
  assert sorted(tuple(e["key"]) for e in entries) == sorted(S.episode_key(m) for _, m in JOBS)   # once each
  assert len(summaries) == 1                                                                     # at close
  monkeypatch.undo()
  whole = S.load_dataset(write_all(tmp_path / "whole", shard_size=1))
  assert_same_dataset(S.load_dataset(out), whole)
  assert json.loads((out / "manifest.json").read_text())["stats"] == whole.manifest["stats"] != None  # noqa: E711


def test_a_partial_dataset_of_the_indented_manifest_resumes(tmp_path):
  """A run killed under the writer that wrote indented JSON with stats at every commit goes on as before."""
  whole = S.load_dataset(write_all(tmp_path / "whole"))
  out = tmp_path / "old"
  _killed_after(out, 2)                                       # one shard
  manifest = json.loads((out / "manifest.json").read_text())
  manifest["stats"] = S.summarize(manifest["episodes"], manifest["image_size"])
  (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")   # as the earlier writer left it
  with S.DatasetWriter(out, "gm", (H, W), shard_size=2) as writer:
    assert writer.done_keys() == {S.episode_key(m) for _, m in JOBS[:2]}
    for k, (letters, meta) in enumerate(JOBS[2:], start=2):
      writer.add(make_episode(letters, seed=k), meta)
  assert_same_dataset(S.load_dataset(out), whole)


def test_writer_exception_keeps_queued_episodes(tmp_path):
  out = tmp_path / "ds"
  with pytest.raises(RuntimeError):
    with S.DatasetWriter(out, "gm", (H, W), shard_size=10) as writer:
      writer.add(make_episode("GRD"), make_meta("a", 0))
      raise RuntimeError("the autopilot failed")
  ds = S.load_dataset(out)
  assert len(ds) == 1 and not ds.complete


def test_thread_pool_writes_the_same_bytes(tmp_path):
  """workers > 1 only changes when shards are written: same files, same manifest, same order."""
  one, pool = write_all(tmp_path / "one", workers=1), write_all(tmp_path / "pool", workers=3)
  names = sorted(p.name for p in one.iterdir())
  assert names == sorted(p.name for p in pool.iterdir()) == [
      "manifest.json", "shard_00000.npz", "shard_00001.npz", "shard_00002.npz"]
  for name in names:
    assert (one / name).read_bytes() == (pool / name).read_bytes(), name
  assert_same_dataset(S.load_dataset(pool), S.load_dataset(one))


def test_shards_are_plain_npz_at_the_chosen_level(tmp_path):
  default = write_all(tmp_path / "default", shard_size=5)
  level9 = write_all(tmp_path / "level9", shard_size=5, compresslevel=9)
  with np.load(default / "shard_00000.npz") as a, np.load(level9 / "shard_00000.npz") as b:
    assert sorted(a.files) == sorted(b.files)
    for name in a.files:
      np.testing.assert_array_equal(a[name], b[name])
  with pytest.raises(ValueError, match="compresslevel must be 0..9"):
    S.DatasetWriter(tmp_path / "bad", "gm", (H, W), compresslevel=10)
  with pytest.raises(ValueError, match="workers must be at least 1"):
    S.DatasetWriter(tmp_path / "bad", "gm", (H, W), workers=0)


def test_failed_shard_write_stops_the_commits(tmp_path, monkeypatch):
  """A shard that fails on the pool is raised, and nothing after it is committed."""
  real = S._write_shard

  def flaky(path, episodes, level):
    if path.name == "shard_00001.npz":
      raise OSError("disk full")
    return real(path, episodes, level)

  monkeypatch.setattr(S, "_write_shard", flaky)
  out = tmp_path / "ds"
  with pytest.raises(OSError, match="disk full"):
    write_all(out, shard_size=1, workers=2)
  ds = S.load_dataset(out)
  assert ds.keys == [S.episode_key(JOBS[0][1])] and not ds.complete
  monkeypatch.setattr(S, "_write_shard", real)
  with S.DatasetWriter(out, "gm", (H, W), shard_size=1, workers=2) as writer:   # resumes; debris removed
    assert writer.done_keys() == {S.episode_key(JOBS[0][1])}
    for k, (letters, meta) in enumerate(JOBS):
      if S.episode_key(meta) not in writer.done_keys():
        writer.add(make_episode(letters, seed=k), meta)
  assert_same_dataset(S.load_dataset(out), S.load_dataset(write_all(tmp_path / "whole", shard_size=1)))


def test_corrupt_shard_is_named(tmp_path):
  out = write_all(tmp_path / "ds")
  path = out / "shard_00001.npz"
  data = bytearray(path.read_bytes())
  data[len(data) // 2] ^= 0xFF
  path.write_bytes(bytes(data))
  with pytest.raises(S.DatasetError, match="shard_00001.npz"):
    S.load_dataset(out)
  lazy = S.load_dataset(out, verify=False)  # checked when first read
  lazy.episode(0)
  with pytest.raises(S.DatasetError, match="shard_00001.npz.*checksum"):
    lazy.episode(2)
  with pytest.raises(S.DatasetError, match="shard_00001.npz"):
    S.DatasetWriter(out, "gm", (H, W))
  path.write_bytes(bytes(data[:100]))  # truncated
  with pytest.raises(S.DatasetError, match="shard_00001.npz"):
    S.load_dataset(out)
  path.unlink()
  with pytest.raises(S.DatasetError, match="shard_00001.npz"):
    S.load_dataset(out)


def test_shard_that_disagrees_with_manifest(tmp_path):
  """A well-formed shard whose contents differ from what the manifest lists."""
  out = write_all(tmp_path / "ds")
  manifest = json.loads((out / "manifest.json").read_text())
  manifest["episodes"][0]["T"] = 6
  (out / "manifest.json").write_text(json.dumps(manifest))
  with pytest.raises(S.DatasetError, match="shard_00000.npz.*manifest"):
    S.load_dataset(out)


def test_mismatched_out_dir(tmp_path):
  out = write_all(tmp_path / "ds")
  before = {p.name: p.read_bytes() for p in out.iterdir()}
  with pytest.raises(S.DatasetError, match="holds dataset 'gm' at 8x8"):
    S.DatasetWriter(out, "wb", (H, W))
  with pytest.raises(S.DatasetError, match="holds dataset 'gm' at 8x8"):
    S.DatasetWriter(out, "gm", 16)
  assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # untouched

  foreign = tmp_path / "photos"
  foreign.mkdir()
  (foreign / "cat.png").write_bytes(b"meow")
  with pytest.raises(S.DatasetError, match="holds no dataset"):
    S.DatasetWriter(foreign, "gm", (H, W))
  assert [p.name for p in foreign.iterdir()] == ["cat.png"]

  orphan = tmp_path / "orphan"  # shards whose manifest was deleted are not debris
  orphan.mkdir()
  (orphan / "shard_00000.npz").write_bytes(b"someone's data")
  with pytest.raises(S.DatasetError, match="holds no dataset"):
    S.DatasetWriter(orphan, "gm", (H, W))
  assert (orphan / "shard_00000.npz").exists()

  old = tmp_path / "old"
  write_all(old)
  manifest = json.loads((old / "manifest.json").read_text())
  manifest["format_version"] = 0
  (old / "manifest.json").write_text(json.dumps(manifest))
  with pytest.raises(S.DatasetError, match="format version"):
    S.DatasetWriter(old, "gm", (H, W))
  with pytest.raises(S.DatasetError, match="format version"):
    S.load_dataset(old)
  manifest["format_version"] = 1   # rendered before the work area was framed: refused, saying why
  (old / "manifest.json").write_text(json.dumps(manifest))
  with pytest.raises(S.DatasetError, match=r"format version 1, this code reads 2 \(its frames come from the camera pose"):
    S.load_dataset(old)
  with pytest.raises(S.DatasetError, match="no manifest.json"):
    S.load_dataset(foreign)


def test_add_rejects_bad_input(tmp_path):
  writer = S.DatasetWriter(tmp_path / "ds", "gm", (H, W))
  good = make_episode("GRRD")
  bad_cases = {
      "rgb must be uint8": {**good, "rgb": good["rgb"].astype(np.float32)},
      "rgb must have shape": {**good, "rgb": good["rgb"][:-1]},
      "seg labels": {**good, "seg": good["seg"] + 1},
      "actions must be indices": {**good, "actions": good["actions"] + 8},
      "mixes actions": {**good, "subseq_start": np.array([0, 1], np.int16)},
      "lacks arrays": {k: v for k, v in good.items() if k != "tau"},
  }
  for message, episode in bad_cases.items():
    with pytest.raises(ValueError, match=message):
      writer.add(episode, make_meta("a", 0))
  with pytest.raises(ValueError, match="lacks yaw"):
    writer.add(good, {k: v for k, v in make_meta("a", 0).items() if k != "yaw"})
  with pytest.raises(ValueError, match="must be an int"):
    writer.add(good, {**make_meta("a", 0), "instance": "0"})
  writer.add(good, make_meta("a", 0))
  with pytest.raises(ValueError, match="already in the dataset"):
    writer.add(good, make_meta("a", 0))
  with pytest.raises(ValueError, match="objects"):
    writer.add({**good, "obj_pose": np.zeros((5, 3, 7), np.float32)}, make_meta("a", 1))
  writer.close()


def test_stats_on_hand_made_dataset(tmp_path):
  out = write_all(tmp_path / "ds")
  stats = S.load_dataset(out).stats()
  # Subsequences are the F/B/L/R runs (G, D, P, N are single actions between them):
  # GRRRFFD: 3,2   GRRFFFFD: 2,4   GLLLD: 3   GPFFFD: 3   GNBBD: 2
  sub = np.array([3, 2, 2, 4, 3, 3, 2])
  assert stats["sequences"] == 5
  assert stats["sequence_types"] == 3
  assert stats["sequences_per_type"] == {"gm-0": 2, "gm-1": 2, "gm-2": 1}
  assert stats["actions_total"] == 31 and stats["frames_total"] == 36
  assert stats["actions_per_letter"] == {"G": 5, "F": 9, "B": 2, "L": 3, "R": 5, "D": 5, "P": 1, "N": 1}
  assert list(stats["actions_per_letter"]) == list(ACTIONS)
  assert stats["subsequences_total"] == 7
  assert stats["subsequence_length_mean"] == pytest.approx(19 / 7)
  assert stats["subsequence_length_std"] == pytest.approx(float(sub.std()))
  assert stats["subsequences_per_sequence_mean"] == pytest.approx(7 / 5)
  assert stats["sequence_length_mean"] == pytest.approx(31 / 5)
  assert stats["image_size"] == [8, 8]
  assert stats["backgrounds"] == {"a": 2, "b": 3}
  assert stats["yaws"] == {"min": -15.0, "max": 15.0, "distinct": 3, "values": [-15.0, 0.0, 15.0]}
  assert 0.9 <= stats["tau_mean"] <= 1.1
  assert stats["shards"] == 3 and stats["complete"] is True


def test_commands(tmp_path):
  out = write_all(tmp_path / "ds")
  text = D.stats_command(out)
  assert "5 sequences of 3 types" in text and "F 9" in text and "complete" in text
  as_json = json.loads(D.stats_command(out, as_json=True))
  assert as_json["dataset"] == "gm" and as_json["actions_total"] == 31
  png = tmp_path / "show" / "ep3.png"
  message = D.show_command(out, 3, png)
  assert png.exists() and "gm-1 instance 1" in message
  import cv2  # pylint: disable=g-import-not-at-top
  image = cv2.imread(str(png))
  sheet = D.contact_sheet(S.load_dataset(out), 3)
  assert image.shape == sheet.shape and sheet.dtype == np.uint8
  cell = 8 * 12 + 4  # scale 12 for 8x8 frames, 2 px border each side; 7 frames in one row
  assert sheet.shape[1] == 7 * cell
  with pytest.raises(ValueError, match="out of range.*5 episodes"):
    D.show_command(out, 5, png)
  with pytest.raises(ValueError, match=".png"):
    D.show_command(out, 0, tmp_path / "x.jpg")
  with pytest.raises(S.DatasetError):
    D.stats_command(tmp_path / "nothing")
