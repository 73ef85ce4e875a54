"""Atomic writes: a reader never sees a half-written file or folder.

Every writer in the package goes through these: write to a temporary name in
the same folder, flush, then ``os.replace`` onto the final name.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
  path = Path(path)
  fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
  try:
    with os.fdopen(fd, "wb") as f:
      f.write(data)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    with contextlib.suppress(OSError):
      os.unlink(tmp)
    raise


def write_json(path: str | os.PathLike, obj) -> None:
  write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
  """Writes an RGB (H, W, 3) or grey (H, W) uint8 image as PNG."""
  import cv2  # pylint: disable=g-import-not-at-top
  image = np.asarray(image)
  if image.ndim == 3:
    image = image[..., ::-1]  # OpenCV wants BGR
  ok, buf = cv2.imencode(".png", np.ascontiguousarray(image))
  if not ok:
    raise OSError(f"could not encode PNG for {path}")
  write_bytes(path, buf.tobytes())


@contextlib.contextmanager
def staged_dir(out: str | os.PathLike, force: bool = False):
  """Yields a temporary folder beside ``out`` that becomes ``out`` on success.

  Raises FileExistsError if ``out`` exists and is not empty (unless ``force``:
  then the old folder is replaced, only once the new one is complete).  On any
  error the temporary folder is removed and ``out`` is left as it was.
  """
  out = Path(out)
  if out.exists() and not out.is_dir():
    raise FileExistsError(f"{out} exists and is not a folder")
  if out.is_dir() and any(out.iterdir()) and not force:
    raise FileExistsError(f"{out} exists and is not empty; pass --force to replace it, or choose another --out")
  out.parent.mkdir(parents=True, exist_ok=True)
  tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
  try:
    yield tmp
    old = None
    if out.exists():
      old = out.parent / f".{out.name}.old.{os.getpid()}"
      os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
      shutil.rmtree(old, ignore_errors=True)
  except BaseException:
    shutil.rmtree(tmp, ignore_errors=True)
    raise
