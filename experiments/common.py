"""Shared helpers of the experiment runners: the results header, JSON + Markdown output, quick-mode models.

Every runner writes ``<name>.json`` (with the command, git commit, device
kind, date, ``"operators": "simulated"`` where operators are involved, and the
assumptions) and ``<name>.md`` (our numbers beside the paper's).  Full runs
write under ``experiments/results/``; ``--quick`` runs (tiny settings, to
check that a runner works) write under ``out/experiments/`` (git-ignored), so
a CPU toy run is never mistaken for the paper comparison.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax

from sats_jax import fileio
from sats_jax import provenance

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"
QUICK_RESULTS = ROOT / "out" / "experiments"


def header(quick: bool) -> dict:
  return {
      **provenance.header(),
      "quick": quick,
      **({"note": "--quick: tiny settings to check the runner; NOT a comparison with the paper"} if quick else {}),
  }


def write(name: str, record: dict, markdown: str, quick: bool, out_dir: str | None = None) -> Path:
  """Writes ``<name>.json`` and ``<name>.md``; returns the folder."""
  folder = Path(out_dir) if out_dir else (QUICK_RESULTS if quick else RESULTS)
  folder.mkdir(parents=True, exist_ok=True)
  fileio.write_json(folder / f"{name}.json", _plain(record))
  text = markdown if not quick else "> --quick run: tiny settings, not the paper comparison.\n\n" + markdown
  fileio.write_bytes(folder / f"{name}.md", (text.rstrip() + "\n").encode())
  print(f"wrote {folder / (name + '.json')} and {name}.md")
  return folder


def _plain(x):
  """NumPy scalars and arrays -> JSON types."""
  import numpy as np  # pylint: disable=g-import-not-at-top
  if isinstance(x, dict):
    return {str(k): _plain(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [_plain(v) for v in x]
  if isinstance(x, np.ndarray):
    return x.tolist()
  if isinstance(x, np.generic):
    return x.item()
  return x


def fmt(value, digits: int = 3) -> str:
  if value is None:
    return "-"
  if isinstance(value, float) and value != value:
    return "nan"
  return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def untrained_checkpoint(workdir: Path, image_size: int = 16, c: int = 3, L: int = 4) -> Path:
  """A tiny, UNTRAINED model saved as ``sats train`` would: for --quick plumbing checks only."""
  from sats_jax.model import checkpoints as ckpt  # pylint: disable=g-import-not-at-top
  from sats_jax.model import configs as C  # pylint: disable=g-import-not-at-top
  from sats_jax.model import train as T  # pylint: disable=g-import-not-at-top
  config = C.get_config("small", image_size=image_size, c=c, L=L, conv_features=8, mlp_features=32,
                        visual_features=16, lstm_layers=2, lstm_features=32)
  workdir = Path(workdir)
  if not (workdir / ckpt.CONFIG_FILE).is_file():
    state = T.init_state(config, jax.random.key(0), T.make_mesh())
    ckpt.write_config(workdir, config)
    mngr = ckpt.manager(workdir)
    ckpt.save(mngr, 0, state, config)
    mngr.close()
  return workdir


UNTRAINED_WARNING = ("!!! no --checkpoint and no bundled model: using an UNTRAINED tiny model. The numbers "
                     "check the plumbing and mean nothing; the output goes to out/experiments. !!!")


def resolve_checkpoint(arg: str | None, scratch: Path) -> tuple[str, bool]:
  """``(checkpoint path, untrained)``: ``arg``, else the bundled model, else an untrained tiny one."""
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  if arg:
    return str(arg), False
  if bundle.is_bundle(bundle.BUNDLED):
    return str(bundle.BUNDLED), False
  print(UNTRAINED_WARNING, file=sys.stderr)
  return str(untrained_checkpoint(Path(scratch) / "untrained")), True


def model_record(checkpoint: str, untrained: bool, predictor) -> dict:
  """What the JSON says about the model: path (a shipped bundle's relative to the repository: no machine's
  absolute path), sizes, and whether it is the untrained stand-in."""
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  out = {"checkpoint": bundle.display_path(checkpoint), "untrained": untrained, "image_size": list(predictor.image_size),
         "context": predictor.context, "horizon": predictor.horizon}
  if bundle.is_bundle(checkpoint):
    info = bundle.bundled_info(checkpoint) or {}
    out["bundle"] = {k: info.get(k) for k in ("git_commit", "device_kind", "date", "step", "command", "yaws") if k in info}
  if untrained:
    out["warning"] = UNTRAINED_WARNING
  return out


def dataset_or_generate(data, generate_config):
  """``(Dataset, seconds spent generating)`` of folder ``data``, generated with ``generate_config`` if absent.

  The seconds are None when the folder already held a dataset.
  """
  import time  # pylint: disable=g-import-not-at-top
  from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
  from sats_jax.data import store  # pylint: disable=g-import-not-at-top
  try:
    return store.load_dataset(data), None
  except store.DatasetError:
    t0 = time.perf_counter()
    G.generate(generate_config, data, progress=True)
    return store.load_dataset(data), time.perf_counter() - t0


def write_with_figures(name: str, record: dict, markdown: str, figures: dict, quick: bool, out_dir=None) -> Path:
  """``write`` of ``name``, then each ``{file name: matplotlib Figure}`` as a PNG beside it; the folder."""
  from sats_jax import fileio  # pylint: disable=g-import-not-at-top
  from sats_jax import plots  # pylint: disable=g-import-not-at-top
  folder = write(name, record, markdown, quick, out_dir)
  for file_name, fig in figures.items():
    fig.tight_layout()
    fileio.write_png(folder / file_name, plots.figure_rgb(fig))
    print(f"wrote {file_name}")
  return folder
