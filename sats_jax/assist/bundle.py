"""The pretrained model that ships with the package: params + config + how it was made, no optimizer.

A ``sats train`` workdir holds orbax checkpoints with the Adam state (three
copies of the params) and several steps; a bundle keeps only what prediction
needs, so it is small enough to ship inside the wheel (issue #6: <= 20 MB):

* ``config.json``: the ``Config`` of the run (``configs.Config.to_dict``);
* ``params.msgpack``: the params (``flax.serialization.to_bytes``, float32);
* ``bundle.json``: provenance (the command that trained it, git commit,
  device kind, date, training step, held-out metrics; a run on a stream: its
  pools and their plan seeds, ``stream``) and the params' SHA-256,
  checked on load so a truncated or edited file is an error, not a bad model.

``export_bundle(workdir, out)`` writes one (staged, then renamed: never half
written); ``load_bundle(dir)`` returns a ``ModelPredictor``.  ``BUNDLED`` is
the one in the package, what ``sats demo`` uses when no ``--checkpoint`` is
given: ``assets/gm``, the 64x64 ``operator`` model trained on one GPU by
``benchmarks/gpu_suite.sh bundles``, where the package has it, else the 16x16
``assets/gm_small``.  The builders' scenes have their own (``assets/wb``,
``assets/pb``, likewise: a gm model has never seen a wall):
``bundled_for(dataset)`` is the one ``sats evaluate car --dataset NAME`` and
``experiments/builders.py`` use by default (``real``: the gm model, trained on
synthetic scenes only, as the paper's), None for a dataset without one.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from sats_jax import fileio

ASSETS = Path(__file__).resolve().parent.parent / "assets"
CONFIG_FILE, PARAMS_FILE, INFO_FILE = "config.json", "params.msgpack", "bundle.json"


def _shipped(dataset: str) -> Path:
  """``assets/<dataset>`` (the 64x64 ``operator`` model) where the package has it, else
  ``assets/<dataset>_small`` (16x16)."""
  full = ASSETS / dataset
  return full if (full / PARAMS_FILE).is_file() and (full / INFO_FILE).is_file() else ASSETS / f"{dataset}_small"


BUNDLED = _shipped("gm")
# real: the gm model, as in the paper (trained on synthetic scenes, tested on the real robot's;
# gm holds the six real types, each without rotation).
BUNDLED_FOR = {"gm": BUNDLED, "real": BUNDLED, "wb": _shipped("wb"), "pb": _shipped("pb")}


class BundleError(ValueError):
  """A bundle folder that is missing, incomplete or corrupt."""


def is_bundle(path) -> bool:
  from sats_jax.model.checkpoints import is_bundle as model_is_bundle  # pylint: disable=g-import-not-at-top
  return model_is_bundle(path)


def export_bundle(workdir, out, info: dict | None = None, step: int | None = None) -> Path:
  """Writes the bundle of a ``sats train`` workdir's checkpoint (default: the latest) to ``out``.

  Args:
    workdir: the training workdir.
    out: the bundle folder to create (replaced atomically if it exists).
    info: extra provenance for ``bundle.json`` (e.g. ``command``, metrics).
    step: the checkpoint step (default the latest).

  Returns:
    ``out``.
  """
  from flax import serialization  # pylint: disable=g-import-not-at-top
  import jax  # pylint: disable=g-import-not-at-top
  from sats_jax import provenance  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  from sats_jax.data import stream as S  # pylint: disable=g-import-not-at-top
  predictor = P.load_predictor(workdir, step)
  config_text = (Path(workdir) / CONFIG_FILE).read_text()
  params = jax.device_get(predictor.params)
  blob = serialization.to_bytes(params)
  record = {**provenance.header(), **(info or {}), "params_sha256": hashlib.sha256(blob).hexdigest(),
            "params_bytes": len(blob), "min_context": predictor.min_context}
  stream = Path(workdir) / S.STREAM_FILE     # a run on a stream: its pools and their plan seeds
  if stream.is_file():
    record["stream"] = json.loads(stream.read_text())
  with fileio.staged_dir(out, force=True) as tmp:
    tmp = Path(tmp)
    (tmp / CONFIG_FILE).write_text(config_text)
    (tmp / PARAMS_FILE).write_bytes(blob)
    (tmp / INFO_FILE).write_text(json.dumps(record, indent=2, default=str) + "\n")
  return Path(out)


def load_bundle(path=BUNDLED):
  """A ``ModelPredictor`` from a bundle folder.

  Raises:
    BundleError: a missing file, a checksum mismatch, or params that do not fit the config.
  """
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  from sats_jax.model import checkpoints as ckpt  # pylint: disable=g-import-not-at-top
  try:
    return P.predictor_from_bundle(path)
  except ckpt.CheckpointError as e:
    raise BundleError(str(e)) from e


def bundled_for(dataset: str) -> Path | None:
  """The shipped bundle trained on ``dataset``'s sequence types, or None when the package has none."""
  path = BUNDLED_FOR.get(dataset)
  return path if path is not None and is_bundle(path) else None


def display_path(path) -> str:
  """``path`` as results name it: relative to the package's parent when inside it (no machine's absolute path)."""
  path = Path(path)
  try:
    return str(path.resolve().relative_to(ASSETS.parent.parent))
  except ValueError:
    return str(path)


def bundled_info(path=BUNDLED) -> dict | None:
  """The shipped bundle's ``bundle.json``, or None when the package has none."""
  path = Path(path)
  return json.loads((path / INFO_FILE).read_text()) if is_bundle(path) else None
