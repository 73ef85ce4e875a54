"""Does the decoder fork at the right step?  First-action accuracy at junctions, per model.

  python experiments/junctions.py --dataset wb --checkpoints sats_jax/assets/wb   # CPU, ~6 min; several: A,B
  python experiments/junctions.py --quick                       # an untrained tiny model: plumbing only

For every window t >= 1 of fresh episodes (a test set that no training run
used: ``--seed`` 99 by default, ``--instances`` per sequence type), the
model predicts from the dataset's window (``predictor.pad_window``: the
assistant's convention) and the decoder (``decode_batch``, the assistant's
rules: ``fork_at="segment"``, ``stop_at=D``) ranks the futures.  Scored
against the next true action ``a[t]``:

* ``head``: the action head's argmax for future step 0;
* ``top1``: the first action of the top suggestion;
* ``top5``: whether any of the 5 suggestions starts with it.

Windows split into *junctions* (``a[t] != a[t-1]``: a run ends, e.g. R -> F,
or the drop) and the rest.  A decoder that follows transition rows which say
"stay" is right on the rest and wrong at every junction, one step late: the
failure ``fg_weight`` (``sats_jax/model/losses.py``) was added for.  Writes
``junctions.json`` and ``junctions.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from experiments import common  # noqa: E402


def score(predictor, dataset, fork_at: str = "segment", stop_at_drop: bool = True, batch_size: int = 64) -> dict:
  """Junction and non-junction first-action accuracies of one model over every episode of ``dataset``.

  All windows go through the model and the decoder in batches of one size
  (the last one padded), so each is compiled once, whatever the episode lengths.
  """
  from sats_jax import decode as D  # pylint: disable=g-import-not-at-top
  from sats_jax.actions import ACTION_INDEX  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  c = predictor.context
  frames, actions, segs, truth, junction = [], [], [], [], []
  for i in range(len(dataset.keys)):
    e = dataset.episode(i)
    a = e["actions"]
    for t in range(1, len(a)):
      lo = max(0, t - c)
      f, w = P.pad_window(e["rgb"][lo:t], a[lo:t], c)
      frames.append(f)
      actions.append(w)
      segs.append(e["seg"][t - 1])
      truth.append(a[t])
      junction.append(a[t] != a[t - 1])
  truth, junction = np.asarray(truth), np.asarray(junction, bool)
  head, top1, top5 = (np.zeros(len(truth), bool) for _ in range(3))
  stop_at = ACTION_INDEX["D"] if stop_at_drop else None
  for start in range(0, len(truth), batch_size):
    ids = np.arange(start, start + batch_size).clip(max=len(truth) - 1)   # padded with the last window
    pred = predictor.predict(np.stack([frames[i] for i in ids]), np.stack([actions[i] for i in ids]),
                             np.stack([segs[i] for i in ids]))
    shown = D.decode_batch(pred.transitions, pred.init_states, k=5, eps=0.1, fork_at=fork_at, stop_at=stop_at)
    first, valid = np.asarray(shown.actions)[:, :, 0], np.asarray(shown.valid)   # [B, k]
    n = min(batch_size, len(truth) - start)
    want = truth[start:start + n]
    head[start:start + n] = np.asarray(pred.action_probs)[:n, 0].argmax(-1) == want
    top1[start:start + n] = (first[:n, 0] == want) & valid[:n, 0]
    top5[start:start + n] = ((first[:n] == want[:, None]) & valid[:n]).any(-1)
  out = {}
  for kind, mask in (("junction", junction), ("other", ~junction)):
    n = max(int(mask.sum()), 1)
    out[kind] = {"windows": int(mask.sum()), "head_accuracy": float(head[mask].sum() / n),
                 "top1_accuracy": float(top1[mask].sum() / n), "top5_accuracy": float(top5[mask].sum() / n)}
  return out


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--dataset", default="wb", choices=("gm", "real", "wb", "pb"))
  parser.add_argument("--checkpoints", default=None,
                      help="comma-separated bundles or `sats train` workdirs (default: the dataset's bundled model)")
  parser.add_argument("--data", default=None, help="the test episodes (generated here if absent)")
  parser.add_argument("--instances", type=int, default=2, help="per sequence type, when generating")
  parser.add_argument("--seed", type=int, default=99, help="generation seed (not a training seed)")
  parser.add_argument("--quick", action="store_true", help="an untrained tiny model on a tiny set")
  parser.add_argument("--out-dir", default=None)
  args = parser.parse_args(argv)
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
  with tempfile.TemporaryDirectory() as scratch:
    if args.quick:
      paths, untrained = [str(common.untrained_checkpoint(Path(scratch) / "untrained"))], True
    elif args.checkpoints:
      paths, untrained = [p for p in args.checkpoints.split(",") if p], False
    else:
      shipped = bundle.bundled_for(args.dataset)
      if shipped is None:
        parser.error(f"no bundled {args.dataset} model: pass --checkpoints")
      paths, untrained = [str(shipped)], False
    for p in paths:
      if not Path(p).exists():
        parser.error(f"--checkpoints: {p}: no such folder")
    predictors = [P.load_predictor(p) for p in paths]
    size = predictors[0].image_size[0]
    if any(p.image_size[0] != size for p in predictors):
      parser.error("--checkpoints: the models must share one image size (one test set)")
    data = args.data or str(Path(scratch if args.quick else "out/data") /
                            f"{args.dataset}{size}_junctions_seed{args.seed}")
    instances = 1 if args.quick else args.instances
    dataset, _ = common.dataset_or_generate(data, G.GenerateConfig(
        dataset=args.dataset, instances=instances, image_size=size, seed=args.seed, backend="cpu"))
    models = []
    for path, predictor in zip(paths, predictors):
      train_config = json.loads((Path(path) / "config.json").read_text()).get("train", {})
      models.append({**common.model_record(path, untrained, predictor),
                     "fg_weight": train_config.get("fg_weight", 1.0),   # saved before the field: eq. 3's 1
                     **score(predictor, dataset)})
      print(f"{path}: junction top-1 {models[-1]['junction']['top1_accuracy']:.3f}, "
            f"top-5 {models[-1]['junction']['top5_accuracy']:.3f}, head {models[-1]['junction']['head_accuracy']:.3f}")
  record = {**common.header(args.quick), "dataset": args.dataset, "data": data, "episodes": len(dataset.keys),
            "seed": args.seed, "fork_at": "segment", "stop_at_drop": True, "models": models}
  rows = ["| model | junction windows | head | top-1 | top-5 | other windows: top-1 |", "|---|---|---|---|---|---|"]
  for m in models:
    j, o = m["junction"], m["other"]
    rows.append(f"| `{m['checkpoint']}` | {j['windows']} | {common.fmt(j['head_accuracy'])} | "
                f"{common.fmt(j['top1_accuracy'])} | {common.fmt(j['top5_accuracy'])} | {common.fmt(o['top1_accuracy'])} |")
  common.write("junctions", record, f"# First action at junctions ({args.dataset}, {len(dataset.keys)} fresh "
               "episodes)\n\n" + "\n".join(rows), args.quick, args.out_dir)
  return 0


if __name__ == "__main__":
  sys.exit(main())
