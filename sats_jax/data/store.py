"""The episode store: a dataset folder of a manifest and npz shards, written atomically.

A dataset is a folder::

  manifest.json        the commit point (see below)
  shard_00000.npz      several whole episodes, concatenated along time
  shard_00001.npz      ...

``manifest.json`` holds the format (``format``, ``format_version``), the
vocabulary the arrays index into (``actions`` in the paper's order G F B L R D
P N, ``labels`` BG=0 RA=1 FG=2, ``acss_states``), ``dataset`` (the name),
``image_size`` [H, W], ``n_objects``, ``complete`` (False while a writer has
it open or after it was killed), ``shards`` (``file``, ``episodes``,
``bytes``, ``sha256`` of each), ``episodes`` (one entry per episode, in the
order they were added: ``key`` [sequence_type, instance], ``shard``,
``index`` in that shard, ``T``, ``actions`` as a letter string,
``subseq_start``, ``duration_s``, and ``meta``: the autopilot's metadata) and
``stats`` (``summarize`` of the episodes; null while the dataset is
incomplete: ``Dataset.stats()`` computes it for any).  It is compact JSON,
``episodes`` last: a writer commits it after every shard, so each commit
costs the bytes written, with every entry encoded once and every summary
left to the end (re-encoding and re-summarizing all entries at each commit
made a run slower the longer it went: quadratic in its episodes).

A shard is a plain npz file (``np.load`` reads it; deflate level
``compresslevel``, 3 by default: faster than ``np.savez_compressed``'s 6, and
larger: the full gm dataset is 39 MB instead of 27) of
``n`` episodes, each array concatenated along time; episode ``k`` of
``actions`` int8 [sum T] and ``tau`` float32 [sum T] is ``[ao[k]:ao[k+1]]``
with ``ao = action_offsets`` int64 [n+1]; of ``rgb`` uint8 [sum T+1, H, W, 3],
``seg`` uint8 [sum T+1, H, W] and ``obj_pose`` float32 [sum T+1, n_obj, 7] it
is ``[fo[k]:fo[k+1]]`` with ``fo = frame_offsets``; of ``subseq_start`` int16
[sum n_sub] (index of each subsequence's first action) it is
``[so[k]:so[k+1]]`` with ``so = subseq_offsets``.

Frame ``i`` of an episode is what the camera shows when action ``i`` is issued;
frame ``T`` is after the last action.  ``obj_pose`` is x, y, z (Y up) and a
quaternion w x y z.

Crash safety.  A shard is written to a temporary name and renamed; then the
manifest (also written atomically) lists it with its sha256.  A shard the
manifest does not list, or a temporary file, is debris of a killed writer:
``DatasetWriter`` removes it when it reopens the folder, and readers never
look at it.  Episodes added but not yet in a committed shard are lost on a
kill and are simply not in ``done_keys()``, so a resumed run makes them again.

Concurrency.  With ``workers > 1`` the writer compresses and writes shards on
a thread pool (zlib and sha256 release the GIL) while the caller goes on; the
manifest is still committed by the calling thread, shard by shard in order,
so what is on disk is always a prefix of what was added.  A shard whose
encode or write failed stops the commits there (the error is raised by the
next ``add``/``flush``/``close``); the shards written after it are debris.
"""

from __future__ import annotations

import collections
from concurrent import futures
import hashlib
import io
import json
import math
import os
import re
import zipfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from sats_jax import actions as A
from sats_jax import fileio

FORMAT = "sats_jax.dataset"
# 2: frames from the framed camera (``world.camera.CameraConfig``'s pose since format 2); a
# version-1 dataset was rendered from another pose and must not be mixed with new episodes.
FORMAT_VERSION = 2
FORMAT_CHANGES = {1: "its frames come from the camera pose before the work area was framed"}
MANIFEST = "manifest.json"
DEFAULT_SHARD_SIZE = 64
DEFAULT_COMPRESSLEVEL = 3
SHARD_RE = re.compile(r"^shard_(\d{5})\.npz$")
TEMP_RE = re.compile(r"^\..+\.tmp$")  # fileio's temporary names: .<name>.<random>.tmp

# Required per-episode metadata and the Python type each is stored as.
META_FIELDS: dict[str, type] = {
    "sequence_type": str, "dataset": str, "background": str, "yaw": float, "seed": int, "instance": int}

# name -> (stored dtype, the offsets that split it into episodes); trailing shapes: _trailing_shape.
_ARRAYS: dict[str, tuple[np.dtype, str]] = {
    "actions": (np.dtype(np.int8), "action_offsets"),
    "tau": (np.dtype(np.float32), "action_offsets"),
    "rgb": (np.dtype(np.uint8), "frame_offsets"),
    "seg": (np.dtype(np.uint8), "frame_offsets"),
    "obj_pose": (np.dtype(np.float32), "frame_offsets"),
    "subseq_start": (np.dtype(np.int16), "subseq_offsets"),
}
_ROWS_OF = {"action_offsets": "actions", "frame_offsets": "rgb", "subseq_offsets": "subseq_start"}
EPISODE_ARRAYS = tuple(_ARRAYS)
_SHARD_KEYS = {"file", "episodes", "bytes", "sha256"}
_ENTRY_KEYS = {"key", "shard", "index", "T", "actions", "subseq_start", "duration_s", "meta"}



class DatasetError(ValueError):
  """A dataset folder that is missing, foreign, mismatched or corrupt (names the file)."""


def episode_key(meta: dict) -> tuple[str, int]:
  """The identity of an episode within a dataset: (sequence_type, instance)."""
  return (str(meta["sequence_type"]), int(meta["instance"]))


def _trailing_shape(name: str, image_size: tuple[int, int], n_objects: int) -> tuple[int, ...]:
  return {"rgb": (*image_size, 3), "seg": tuple(image_size), "obj_pose": (n_objects, 7)}.get(name, ())


def _image_size(image_size) -> tuple[int, int]:
  if isinstance(image_size, (int, np.integer)):
    image_size = (image_size, image_size)
  h, w = (int(v) for v in image_size)
  if h < 1 or w < 1:
    raise ValueError(f"image_size must be positive, got {image_size}")
  return (h, w)


# --- validation of what goes in -------------------------------------------------

def check_meta(meta: dict) -> dict:
  """Validates episode metadata; returns a JSON-able copy with canonical types.

  Raises:
    ValueError: naming the missing or mistyped field.
  """
  if not isinstance(meta, dict):
    raise ValueError(f"episode meta must be a dict, got {type(meta).__name__}")
  missing = [k for k in META_FIELDS if k not in meta]
  if missing:
    raise ValueError(f"episode meta lacks {', '.join(missing)}; required: {', '.join(META_FIELDS)}")
  out = dict(meta)
  accepted = {str: (str,), int: (int, np.integer), float: (int, float, np.integer, np.floating)}
  for key, kind in META_FIELDS.items():
    value = meta[key]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, accepted[kind]) or \
        (kind is float and not math.isfinite(value)):
      what = {str: "a str", int: "an int", float: "a finite number"}[kind]
      raise ValueError(f"episode meta {key!r} must be {what}, got {value!r}")
    out[key] = kind(value)
  try:
    return json.loads(json.dumps(out))
  except (TypeError, ValueError) as e:
    raise ValueError(f"episode meta must be JSON-able: {e}") from e


def check_episode(episode: dict, image_size, n_objects: int | None = None) -> dict[str, np.ndarray]:
  """Validates one episode's arrays; returns them as NumPy in the stored dtypes.

  Args:
    episode: ``actions`` [T], ``tau`` [T], ``rgb`` [T+1, H, W, 3] uint8, ``seg``
      [T+1, H, W] (labels 0/1/2), ``obj_pose`` [T+1, n_obj, 7], ``subseq_start``
      [n_sub] (NumPy or JAX arrays).
    image_size: (H, W) the frames must have.
    n_objects: the object count ``obj_pose`` must have (None: any).

  Raises:
    ValueError: naming the array and what is wrong with it.
  """
  image_size = _image_size(image_size)
  missing = [k for k in EPISODE_ARRAYS if k not in episode]
  if missing:
    raise ValueError(f"episode lacks arrays {', '.join(missing)}; required: {', '.join(EPISODE_ARRAYS)}")
  arrays = {k: np.asarray(episode[k]) for k in EPISODE_ARRAYS}
  actions = arrays["actions"]
  if actions.ndim != 1 or actions.size < 1 or not np.issubdtype(actions.dtype, np.integer):
    raise ValueError(f"actions must be a non-empty 1-D integer array, got {actions.dtype} {actions.shape}")
  t = actions.size
  if t >= np.iinfo(np.int16).max:
    raise ValueError(f"episode too long: {t} actions (subseq_start is int16)")
  if actions.min() < 0 or actions.max() >= A.NUM_ACTIONS:
    raise ValueError(f"actions must be indices in [0, {A.NUM_ACTIONS}), got range [{actions.min()}, {actions.max()}]")
  if arrays["obj_pose"].ndim != 3:
    raise ValueError(f"obj_pose must be [T+1, n_obj, 7], got shape {arrays['obj_pose'].shape}")
  n_obj = arrays["obj_pose"].shape[1]
  for name, (dtype, offsets) in _ARRAYS.items():
    if name == "subseq_start":
      continue
    arr = arrays[name]
    want = ((t if offsets == "action_offsets" else t + 1), *_trailing_shape(name, image_size, n_obj))
    if arr.shape != want:
      raise ValueError(f"{name} must have shape {want} (T={t}, image {image_size[0]}x{image_size[1]}), "
                       f"got {arr.shape}")
    if dtype == np.uint8 and arr.dtype != np.uint8:
      raise ValueError(f"{name} must be uint8, got {arr.dtype} (convert it first; nothing is rescaled here)")
    if dtype == np.float32 and not np.issubdtype(arr.dtype, np.floating):
      raise ValueError(f"{name} must be floating point, got {arr.dtype}")
  if n_objects is not None and n_obj != n_objects:
    raise ValueError(f"obj_pose has {n_obj} objects but this dataset has {n_objects}")
  if not np.all(np.isfinite(arrays["tau"])) or np.any(arrays["tau"] <= 0):
    raise ValueError("tau must be positive and finite")
  if arrays["seg"].max(initial=0) > A.FG:
    raise ValueError(f"seg labels must be 0/1/2 (BG/RA/FG), found {arrays['seg'].max()}")
  starts = arrays["subseq_start"]
  if starts.ndim != 1 or starts.size < 1 or not np.issubdtype(starts.dtype, np.integer):
    raise ValueError(f"subseq_start must be a non-empty 1-D integer array, got {starts.dtype} {starts.shape}")
  if starts[0] != 0 or np.any(np.diff(starts) <= 0) or starts[-1] >= t:
    raise ValueError(f"subseq_start must start at 0, increase strictly and stay below T={t}, got {starts.tolist()}")
  run_id = np.cumsum(np.isin(np.arange(t), starts)) - 1
  first_of_run = actions[starts][run_id]
  if np.any(actions != first_of_run):
    bad = int(np.argmax(actions != first_of_run))
    raise ValueError(f"subsequence starting at {int(starts[run_id[bad]])} mixes actions "
                     f"(action {bad} is {A.ACTIONS[actions[bad]]}); each subsequence is a run of one letter")
  return {name: arrays[name].astype(dtype, copy=False) for name, (dtype, _) in _ARRAYS.items()}


def _entry(arrays: dict[str, np.ndarray], meta: dict) -> dict:
  return {
      "key": list(episode_key(meta)),
      "T": int(arrays["actions"].size),
      "actions": "".join(A.ACTIONS[a] for a in arrays["actions"]),
      "subseq_start": [int(s) for s in arrays["subseq_start"]],
      "duration_s": round(float(np.sum(arrays["tau"], dtype=np.float64)), 6),
      "meta": meta,
  }


# --- statistics -------------------------------------------------------------------

def summarize(entries: list[dict], image_size) -> dict:
  """Summary statistics of a dataset from its manifest entries (no shard is read).

  Returns:
    A JSON-able dict: ``sequences``, ``sequence_types`` (how many),
    ``sequences_per_type``, ``actions_total``, ``frames_total``,
    ``actions_per_letter`` (every letter of G F B L R D P N, in order),
    ``sequence_length_mean/std``, ``subsequences_total``,
    ``subsequence_length_mean/std`` (population std), ``subsequences_per_sequence_mean``
    (subsequences: runs of the moves F/B/L/R),
    ``duration_total_s``, ``tau_mean``, ``image_size`` [H, W], ``backgrounds``
    (name -> sequences) and ``yaws`` (``min``, ``max``, ``distinct`` and the
    first 32 distinct ``values``).
  """
  lengths = np.array([e["T"] for e in entries], np.int64)
  # The paper's subsequences are the runs of F/B/L/R (the lines of Fig. 7); the
  # single G, D, P, N between them are runs too, but not subsequences.
  def move_runs(e):
    starts = np.asarray(e["subseq_start"], np.int64)
    runs = np.diff(np.append(starts, e["T"]))
    return runs[[e["actions"][s] in "FBLR" for s in starts]] if len(starts) else runs
  sub_lengths = np.concatenate([move_runs(e) for e in entries] or [np.zeros(0, np.int64)])
  letters = collections.Counter("".join(e["actions"] for e in entries))
  types = collections.Counter(e["meta"]["sequence_type"] for e in entries)
  backgrounds = collections.Counter(e["meta"]["background"] for e in entries)
  yaws = sorted({float(e["meta"]["yaw"]) for e in entries})
  duration = float(sum(e["duration_s"] for e in entries))
  mean = lambda x: float(np.mean(x)) if len(x) else 0.0  # noqa: E731
  std = lambda x: float(np.std(x)) if len(x) else 0.0  # noqa: E731
  return {
      "sequences": len(entries),
      "sequence_types": len(types),
      "sequences_per_type": dict(sorted(types.items())),
      "actions_total": int(lengths.sum()),
      "frames_total": int(lengths.sum() + len(entries)),
      "actions_per_letter": {a: int(letters.get(a, 0)) for a in A.ACTIONS},
      "sequence_length_mean": mean(lengths),
      "sequence_length_std": std(lengths),
      "subsequences_total": int(sub_lengths.size),
      "subsequence_length_mean": mean(sub_lengths),
      "subsequence_length_std": std(sub_lengths),
      "subsequences_per_sequence_mean": float(sub_lengths.size / len(entries)) if entries else 0.0,
      "duration_total_s": round(duration, 6),
      "tau_mean": duration / int(lengths.sum()) if entries else 0.0,
      "image_size": list(_image_size(image_size)),
      "backgrounds": dict(sorted(backgrounds.items())),
      "yaws": {"min": yaws[0] if yaws else None, "max": yaws[-1] if yaws else None,
               "distinct": len(yaws), "values": yaws[:32]},
  }


# --- manifest ------------------------------------------------------------------------

def _new_manifest(name: str, image_size: tuple[int, int]) -> dict:
  return {
      "format": FORMAT,
      "format_version": FORMAT_VERSION,
      "dataset": name,
      "actions": list(A.ACTIONS),
      "labels": dict(A.LABEL_INDEX),
      "acss_states": list(A.ACSS_STATES),
      "image_size": list(image_size),
      "n_objects": None,
      "complete": False,
      "shards": [],
      "episodes": [],
      "stats": None,
  }


def _read_manifest(root: Path) -> dict:
  path = root / MANIFEST
  try:
    manifest = json.loads(path.read_text())
  except FileNotFoundError:
    raise DatasetError(f"{root} is not a dataset: it has no {MANIFEST} (generate one first)") from None
  except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
    raise DatasetError(f"{path}: unreadable manifest ({e}); the dataset is damaged, regenerate it") from e
  if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
    raise DatasetError(f"{path}: not a {FORMAT} manifest; this folder holds something else")
  if manifest.get("format_version") != FORMAT_VERSION:
    why = FORMAT_CHANGES.get(manifest.get("format_version"))
    raise DatasetError(f"{path}: format version {manifest.get('format_version')!r}, this code reads "
                       f"{FORMAT_VERSION}{f' ({why})' if why else ''}; regenerate the dataset with this version")
  if manifest.get("actions") != list(A.ACTIONS) or manifest.get("labels") != dict(A.LABEL_INDEX):
    raise DatasetError(f"{path}: its action alphabet {manifest.get('actions')} or label map "
                       f"{manifest.get('labels')} differs from this code's; regenerate the dataset")
  for key in ("dataset", "image_size", "shards", "episodes"):
    if key not in manifest:
      raise DatasetError(f"{path}: manifest lacks {key!r}; the dataset is damaged, regenerate it")
  if any(not isinstance(s, dict) or not _SHARD_KEYS <= s.keys() for s in manifest["shards"]) or \
      any(not isinstance(e, dict) or not _ENTRY_KEYS <= e.keys() for e in manifest["episodes"]):
    raise DatasetError(f"{path}: a shard or episode entry lacks fields; the dataset is damaged, regenerate it")
  shards = {s["file"]: s for s in manifest["shards"]}
  seen = set()
  for k, e in enumerate(manifest["episodes"]):
    shard = shards.get(e.get("shard"))
    if shard is None or not 0 <= e.get("index", -1) < shard["episodes"]:
      raise DatasetError(f"{path}: episode {k} points at {e.get('shard')!r} index {e.get('index')!r}, "
                         "which the manifest does not list; the dataset is damaged, regenerate it")
    key = tuple(e["key"])
    if key in seen:
      raise DatasetError(f"{path}: episode key {key} appears twice; the dataset is damaged")
    seen.add(key)
  return manifest


def _commit(root: Path, manifest: dict, entry_json: list[str]) -> None:
  """Writes ``manifest`` atomically, ``stats`` summarized only when it is complete.

  ``entry_json``: each episode entry's JSON (``json.dumps``), kept by the writer so that no entry is encoded
  twice.
  """
  manifest["stats"] = summarize(manifest["episodes"], manifest["image_size"]) if manifest["complete"] else None
  if len(entry_json) != len(manifest["episodes"]):
    raise AssertionError(f"{len(entry_json)} encoded entries for {len(manifest['episodes'])} episodes")
  head = json.dumps({k: v for k, v in manifest.items() if k != "episodes"})   # a non-empty dict: ends in "}"
  fileio.write_bytes(root / MANIFEST, f'{head[:-1]}, "episodes": [{", ".join(entry_json)}]}}\n'.encode())


# --- shards ----------------------------------------------------------------------------

def _encode_shard(episodes: list[dict[str, np.ndarray]], compresslevel: int = DEFAULT_COMPRESSLEVEL) -> bytes:
  """The npz bytes of a shard (what ``np.savez_compressed`` writes, at deflate level ``compresslevel``)."""
  out = {name: np.concatenate([ep[name] for ep in episodes], axis=0) for name in EPISODE_ARRAYS}
  for offsets, name in _ROWS_OF.items():
    out[offsets] = np.concatenate([[0], np.cumsum([len(ep[name]) for ep in episodes])]).astype(np.int64)
  buf = io.BytesIO()
  with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=compresslevel) as zf:
    for name, array in out.items():
      with zf.open(name + ".npy", "w", force_zip64=True) as f:
        np.lib.format.write_array(f, np.ascontiguousarray(array), allow_pickle=False)
  return buf.getvalue()


def _write_shard(path: Path, episodes: list[dict[str, np.ndarray]], compresslevel: int) -> dict:
  """Encodes and atomically writes one shard; returns its manifest entry's ``bytes`` and ``sha256``."""
  data = _encode_shard(episodes, compresslevel)
  fileio.write_bytes(path, data)
  return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _read_verified(root: Path, shard: dict) -> bytes:
  path = root / shard["file"]
  try:
    data = path.read_bytes()
  except OSError as e:
    raise DatasetError(f"{shard['file']}: cannot read the shard ({e}); regenerate the dataset") from e
  digest = hashlib.sha256(data).hexdigest()
  if digest != shard["sha256"] or len(data) != shard["bytes"]:
    raise DatasetError(f"{shard['file']}: checksum mismatch (manifest sha256 {shard['sha256'][:12]}.., "
                       f"{shard['bytes']} bytes; file {digest[:12]}.., {len(data)} bytes): the shard is "
                       f"corrupt or was changed; regenerate the dataset")
  return data


def _check_header(file: str, name: str, npz, image_size, n_objects) -> tuple[int, ...]:
  """Dtype and trailing shape of one array, read from its .npy header only."""
  with npz.zip.open(name + ".npy") as f:
    version = np.lib.format.read_magic(f)
    reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, _, dtype = reader(f)
  want_dtype = _ARRAYS[name][0] if name in _ARRAYS else np.dtype(np.int64)
  trailing = _trailing_shape(name, image_size, n_objects) if name in _ARRAYS else ()
  if dtype != want_dtype or len(shape) != 1 + len(trailing) or tuple(shape[1:]) != trailing:
    raise DatasetError(f"{file}: array {name!r} is {dtype} {shape}, expected {want_dtype} [N, "
                       f"{', '.join(map(str, trailing))}]; the shard does not match the manifest")
  return shape


def _check_shard(root: Path, shard: dict, entries: list[dict], image_size, n_objects,
                 load: bool = False) -> dict[str, np.ndarray] | None:
  """Validates a shard against the manifest (checksum, names, dtypes, shapes, offsets).

  With ``load`` every array is read and checked (labels, action letters) and returned.
  """
  file = shard["file"]
  data = _read_verified(root, shard)
  try:
    npz = np.load(io.BytesIO(data), allow_pickle=False)
    want = set(EPISODE_ARRAYS) | set(_ROWS_OF)
    if set(npz.files) != want:
      raise DatasetError(f"{file}: holds arrays {sorted(npz.files)}, expected {sorted(want)}")
    shapes = {name: _check_header(file, name, npz, image_size, n_objects) for name in sorted(want)}
    offsets = {name: npz[name] for name in _ROWS_OF}
    arrays = {name: npz[name] for name in EPISODE_ARRAYS} if load else None
  except DatasetError:
    raise
  except (zipfile.BadZipFile, OSError, ValueError, KeyError, EOFError) as e:
    raise DatasetError(f"{file}: cannot read the shard ({e}); regenerate the dataset") from e
  n = shard["episodes"]
  for name, off in offsets.items():
    rows = {shapes[a][0] for a, (_, o) in _ARRAYS.items() if o == name}
    if len(rows) != 1 or off.shape != (n + 1,) or off[0] != 0 or off[-1] != rows.pop() or np.any(np.diff(off) < 1):
      raise DatasetError(f"{file}: {name} does not split the arrays into {n} episodes")
  ao, fo, so = offsets["action_offsets"], offsets["frame_offsets"], offsets["subseq_offsets"]
  if np.any(np.diff(fo) != np.diff(ao) + 1):
    raise DatasetError(f"{file}: an episode does not have one more frame than actions")
  for e in entries:
    i = e["index"]
    if ao[i + 1] - ao[i] != e["T"] or so[i + 1] - so[i] != len(e["subseq_start"]):
      raise DatasetError(f"{file}: episode {i} has {ao[i + 1] - ao[i]} actions, the manifest says {e['T']}")
  if not load:
    return None
  for e in entries:
    i = e["index"]
    letters = arrays["actions"][ao[i]:ao[i + 1]]
    if letters.min() < 0 or letters.max() >= A.NUM_ACTIONS or \
        "".join(A.ACTIONS[a] for a in letters) != e["actions"] or \
        arrays["subseq_start"][so[i]:so[i + 1]].tolist() != e["subseq_start"]:
      raise DatasetError(f"{file}: episode {i}'s actions differ from the manifest's")
  if arrays["seg"].max(initial=0) > A.FG:
    raise DatasetError(f"{file}: seg holds label {arrays['seg'].max()}, labels are 0/1/2")
  arrays.update(offsets)
  for arr in arrays.values():
    arr.setflags(write=False)
  return arrays


def _episodes_of(manifest: dict) -> dict[str, list[dict]]:
  by_shard = collections.defaultdict(list)
  for e in manifest["episodes"]:
    by_shard[e["shard"]].append(e)
  return by_shard


# --- writing --------------------------------------------------------------------------

class DatasetWriter:
  """Adds episodes to a dataset folder, a shard at a time; resumes a killed run.

  Opening a new or empty folder starts a dataset.  Opening a folder that holds a
  (possibly partial) dataset of the same name and image size continues it:
  debris of a killed writer is removed, and ``done_keys()`` says which
  episodes need not be made again.  Any other folder content is an error and is
  never touched.  One writer per folder at a time.

  Usage::

    with DatasetWriter(out, "gm", 64) as writer:
      for meta, make in jobs:
        if episode_key(meta) not in writer.done_keys():
          writer.add(make(), meta)
  """

  def __init__(self, out_dir: str | os.PathLike, dataset_name: str, image_size,
               shard_size: int = DEFAULT_SHARD_SIZE, workers: int = 1,
               compresslevel: int = DEFAULT_COMPRESSLEVEL):
    """Opens ``out_dir`` for writing.

    Args:
      out_dir: the dataset folder (created if missing).
      dataset_name: the dataset's name, stored in the manifest; reopening needs the same.
      image_size: H (square) or (H, W) of every frame.
      shard_size: episodes per shard (the last shard of a run may hold fewer).
      workers: threads that compress and write shards.  1 (the default):
        a full shard is written and committed inside the ``add`` that fills
        it.  More: ``add`` hands it to the pool and returns; it is committed
        by a later ``add``/``flush`` once written (``close`` waits for all).
      compresslevel: deflate level of the shards, 0 (stored) to 9.

    Raises:
      DatasetError: the folder holds another dataset (name, image size or
        format), something that is not a dataset, or a corrupt dataset.
    """
    if not isinstance(dataset_name, str) or not dataset_name:
      raise ValueError(f"dataset_name must be a non-empty str, got {dataset_name!r}")
    if int(shard_size) < 1:
      raise ValueError(f"shard_size must be at least 1, got {shard_size}")
    workers = int(workers)
    if workers < 1:
      raise ValueError(f"workers must be at least 1, got {workers}")
    if not 0 <= int(compresslevel) <= 9:
      raise ValueError(f"compresslevel must be 0..9, got {compresslevel}")
    self.compresslevel = int(compresslevel)
    self.root = Path(out_dir)
    self.image_size = _image_size(image_size)
    self.shard_size = int(shard_size)
    self._pending: list[tuple[dict[str, np.ndarray], dict]] = []
    if self.root.exists() and not self.root.is_dir():
      raise DatasetError(f"{self.root} exists and is not a folder; choose another output folder")
    if (self.root / MANIFEST).exists():
      self.manifest = _read_manifest(self.root)
      theirs = (self.manifest["dataset"], tuple(self.manifest["image_size"]))
      if theirs != (dataset_name, self.image_size):
        raise DatasetError(
            f"{self.root} holds dataset {theirs[0]!r} at {theirs[1][0]}x{theirs[1][1]}, not {dataset_name!r} at "
            f"{self.image_size[0]}x{self.image_size[1]}; choose another output folder or delete that one")
      by_shard = _episodes_of(self.manifest)
      for shard in self.manifest["shards"]:
        _check_shard(self.root, shard, by_shard[shard["file"]], self.image_size, self.manifest["n_objects"])
      self._remove_debris()
    else:
      self.root.mkdir(parents=True, exist_ok=True)
      # Shards without a manifest are not debris (the first manifest precedes any shard): refuse them too.
      foreign = [p.name for p in self.root.iterdir() if not TEMP_RE.match(p.name)]
      if foreign:
        raise DatasetError(f"{self.root} is not empty and holds no dataset ({', '.join(sorted(foreign)[:5])}); "
                           "choose another output folder")
      self.manifest = _new_manifest(dataset_name, self.image_size)
      self._remove_debris()
    self.manifest["complete"] = False
    self._entry_json = [json.dumps(e) for e in self.manifest["episodes"]]   # grows with the manifest's entries
    _commit(self.root, self.manifest, self._entry_json)
    self._done = {tuple(e["key"]) for e in self.manifest["episodes"]}
    self._queued: set[tuple[str, int]] = set()   # added, not yet committed (pending or on the pool)
    self._pool = futures.ThreadPoolExecutor(workers, thread_name_prefix="shard") if workers > 1 else None
    self._inflight: collections.deque = collections.deque()   # (file, future, pending), in shard order
    self._max_inflight = 2 * workers

  def _remove_debris(self) -> None:
    listed = {s["file"] for s in self.manifest["shards"]}
    for path in self.root.iterdir():
      if (TEMP_RE.match(path.name) or (SHARD_RE.match(path.name) and path.name not in listed)) and path.is_file():
        path.unlink()

  def done_keys(self) -> frozenset[tuple[str, int]]:
    """Keys (sequence_type, instance) of the episodes committed to disk."""
    return frozenset(self._done)

  def add(self, episode: dict, meta: dict) -> None:
    """Queues one episode; a full shard is written (or handed to the pool) at once.

    Args:
      episode: the arrays (see ``check_episode``).
      meta: ``sequence_type``, ``dataset``, ``background``, ``yaw``, ``seed``,
        ``instance`` and any other JSON-able fields.

    Raises:
      ValueError: a bad array or field, or a key already added.
    """
    meta = check_meta(meta)
    key = episode_key(meta)
    if key in self._done or key in self._queued:
      raise ValueError(f"episode {key} is already in the dataset; skip the keys in done_keys()")
    arrays = check_episode(episode, self.image_size, self.manifest["n_objects"])
    if self.manifest["n_objects"] is None:
      self.manifest["n_objects"] = int(arrays["obj_pose"].shape[1])
    self._pending.append((arrays, meta))
    self._queued.add(key)
    if len(self._pending) >= self.shard_size:
      self.flush(wait=False)

  def flush(self, wait: bool = True) -> None:
    """Writes the queued episodes as one shard and commits the manifest.

    Args:
      wait: also wait for the shards still being written on the pool and
        commit them (False: commit only those already done, and wait only
        while more than ``2 * workers`` are in flight).
    """
    if self._pending:
      pending, self._pending = self._pending, []
      file = f"shard_{len(self.manifest['shards']) + len(self._inflight):05d}.npz"
      episodes = [arrays for arrays, _ in pending]
      if self._pool is None:
        self._commit_shard(file, _write_shard(self.root / file, episodes, self.compresslevel), pending)
      else:
        self._inflight.append((file, self._pool.submit(_write_shard, self.root / file, episodes,
                                                        self.compresslevel), pending))
    while self._inflight and (wait or self._inflight[0][1].done() or len(self._inflight) > self._max_inflight):
      file, job, pending = self._inflight.popleft()
      try:
        written = job.result()
      except BaseException:
        self._abandon()
        raise
      self._commit_shard(file, written, pending)

  def _abandon(self) -> None:
    """After a failed shard: nothing later is committed (its files are debris for the next writer)."""
    for _, job, _ in self._inflight:
      job.cancel()
    futures.wait([job for _, job, _ in self._inflight])
    for _, _, pending in self._inflight:
      self._queued.difference_update(episode_key(m) for _, m in pending)
    self._inflight.clear()

  def _commit_shard(self, file: str, written: dict, pending: list) -> None:
    shard = {"file": file, "episodes": len(pending), **written}
    entries = [{**_entry(arrays, meta), "shard": file, "index": i} for i, (arrays, meta) in enumerate(pending)]
    manifest = {**self.manifest, "shards": self.manifest["shards"] + [shard],
                "episodes": self.manifest["episodes"] + entries}
    entry_json = self._entry_json + [json.dumps(e) for e in entries]
    _commit(self.root, manifest, entry_json)  # the commit point; before it the shard is debris
    self.manifest, self._entry_json = manifest, entry_json
    keys = {episode_key(m) for _, m in pending}
    self._done.update(keys)
    self._queued.difference_update(keys)

  def _shutdown(self) -> None:
    if self._pool is not None:
      self._pool.shutdown(wait=True)

  def close(self) -> None:
    """Flushes, waits for every shard, and marks the dataset complete."""
    try:
      self.flush(wait=True)
      self.manifest["complete"] = True
      _commit(self.root, self.manifest, self._entry_json)
    finally:
      self._shutdown()

  def __enter__(self) -> "DatasetWriter":
    return self

  def __exit__(self, exc_type, exc, tb) -> None:
    if exc_type is None:
      self.close()
      return
    try:
      self.flush(wait=True)  # the queued episodes are whole; keep them, but the run did not finish
    finally:
      self._shutdown()


# --- reading --------------------------------------------------------------------------

class Dataset:
  """A validated dataset folder; shards are read on demand (the last two are cached)."""

  def __init__(self, root: Path, manifest: dict):
    self.root = root
    self.manifest = manifest
    self.name: str = manifest["dataset"]
    self.image_size: tuple[int, int] = tuple(manifest["image_size"])
    self.complete: bool = bool(manifest.get("complete", False))
    self._shards = {s["file"]: s for s in manifest["shards"]}
    self._by_shard = _episodes_of(manifest)
    self._cache: collections.OrderedDict[str, dict] = collections.OrderedDict()

  def __len__(self) -> int:
    return len(self.manifest["episodes"])

  def __iter__(self) -> Iterator[dict]:
    return (self.episode(k) for k in range(len(self)))

  @property
  def meta(self) -> list[dict]:
    """Per-episode metadata, in episode order (copies)."""
    return [dict(e["meta"]) for e in self.manifest["episodes"]]

  @property
  def keys(self) -> list[tuple[str, int]]:
    return [tuple(e["key"]) for e in self.manifest["episodes"]]

  @property
  def lengths(self) -> np.ndarray:
    """[E] int64: actions T of each episode."""
    return np.array([e["T"] for e in self.manifest["episodes"]], np.int64)

  def stats(self) -> dict:
    """``summarize`` of the episodes plus ``shards`` and ``complete``."""
    return {**summarize(self.manifest["episodes"], self.image_size),
            "shards": len(self._shards), "complete": self.complete}

  def _shard(self, file: str) -> dict[str, np.ndarray]:
    if file in self._cache:
      self._cache.move_to_end(file)
      return self._cache[file]
    arrays = _check_shard(self.root, self._shards[file], self._by_shard[file], self.image_size,
                          self.manifest["n_objects"], load=True)
    self._cache[file] = arrays
    while len(self._cache) > 2:
      self._cache.popitem(last=False)
    return arrays

  def episode(self, k: int) -> dict[str, Any]:
    """Episode ``k``: its arrays (read-only views, stored dtypes), ``meta`` and ``key``.

    Raises:
      IndexError: ``k`` out of range.
      DatasetError: its shard is corrupt or does not match the manifest.
    """
    if not 0 <= k < len(self):
      raise IndexError(f"episode {k} out of range: the dataset has {len(self)} episodes")
    entry = self.manifest["episodes"][k]
    arrays = self._shard(entry["shard"])
    i = entry["index"]
    out: dict[str, Any] = {}
    for name, (_, offsets) in _ARRAYS.items():
      off = arrays[offsets]
      out[name] = arrays[name][off[i]:off[i + 1]]
    out["meta"] = dict(entry["meta"])
    out["key"] = tuple(entry["key"])
    return out


def load_dataset(root: str | os.PathLike, verify: bool = True) -> Dataset:
  """Opens a dataset folder.

  Args:
    root: the folder.
    verify: check every shard now (sha256, array names, dtypes, shapes,
      offsets against the manifest).  Without it each shard is still fully
      checked when it is first read.

  Raises:
    DatasetError: no dataset, another format version, or a corrupt or
      mismatched shard (the message names the file).
  """
  root = Path(root)
  if not root.is_dir():
    raise DatasetError(f"{root} is not a folder; give a dataset folder (one with {MANIFEST})")
  manifest = _read_manifest(root)
  dataset = Dataset(root, manifest)
  if verify:
    for file, shard in dataset._shards.items():  # pylint: disable=protected-access
      _check_shard(root, shard, dataset._by_shard[file], dataset.image_size,  # pylint: disable=protected-access
                   manifest["n_objects"])
  return dataset
