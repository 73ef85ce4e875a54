"""Issue #7 (paper IV-E-5, Figs. 13-14): unseen backgrounds and viewports, each metric against the camera yaw.

  JAX_PLATFORMS=cpu python experiments/unseen.py --train-seconds 480                      # CPU, ~20 min
  JAX_PLATFORMS=cpu python experiments/unseen.py --checkpoint out/runs/unseen_gm16_small --yaws=-5:25
  JAX_PLATFORMS=cpu python experiments/unseen.py --quick                                   # CPU, a few min

The model is trained on ``gm`` filmed from the training viewports only (yaw
0, 10 and 20 degrees, ``sats generate --yaws 0,10,20``) with the training
backgrounds ``a``/``b``; without ``--checkpoint`` the runner trains one: the
``small`` network at 16x16 on the CPU against the clock (``--train-seconds``),
and records the equivalent ``sats generate`` / ``sats train`` commands.  (A
``--checkpoint`` bundle that names its training ``yaws`` in ``bundle.json`` must name these; any other
``--checkpoint`` is taken to be trained so, and the JSON says it was not checked.)

Then, at every yaw of ``--yaws`` (an inclusive integer range ``A:B``, write
``--yaws=-5:25``, or a comma list), with the backgrounds training never saw
(``camera.UNSEEN_BACKGROUNDS``, c..f):

* CAR: one simulated ``visual`` operator mission (``evaluate_car``) per unseen
  background, ``--episodes`` tasks each, pooled (autonomous / all commands);
  mission ``i`` has seed ``--seed + i`` at every yaw, so every yaw runs the
  same tasks and only the view changes.  ``dice_accepted`` is the Dice of the
  accepted suggestions of those missions (IV-E-4's rule, P(FG) > 0.05).
* future-action accuracy and Dice: a test set generated at that one yaw
  (``sats generate --unseen --fixed-yaw Y --instances N``: the unseen
  backgrounds drawn per episode, the same scripts and backgrounds at every
  yaw), scored on all of its full windows by ``model.evaluate.evaluate_folder``:
  per-step argmax of the future action logits vs the truth, and the pooled FG
  Dice of the predicted marginals (> 0.5) vs the true FG.

For reference the same three numbers are measured at the training yaws with
the training backgrounds (the same tasks and scripts: in distribution).  The
worst unseen yaw is reported per metric, with our criterion of "degrades
gracefully" (``GRACEFUL_RATIO``: it keeps at least that share of the
in-distribution reference); the paper states none.

Writes ``unseen.json``, ``unseen.md`` and ``unseen.png`` (the three curves
against yaw, training yaws marked) under ``experiments/results/``
(``out/experiments`` with ``--quick``: 3 yaws, 1 task per background, a model
trained for 4 steps; plumbing only).
"""

from __future__ import annotations

import argparse
import collections
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402

NAME = "unseen"
METRICS = ("car", "future_action_accuracy", "dice")
LABELS = {"car": "CAR", "future_action_accuracy": "future-action accuracy", "dice": "FG Dice"}
GRACEFUL_RATIO = 0.8   # our criterion: the worst unseen yaw keeps >= 80 % of the in-distribution value
TRAIN_IMAGE_SIZE = 16
TRAIN_BATCH_SIZE = 16
PAPER = {
    "setup": ("Trained on viewports rotated 0, 10 and 20 degrees around the scene, with a background picked "
              "at random out of three after each mission; tested on three unseen backgrounds (Fig. 13, bottom) "
              "and on one mission per viewport 'from -5 to 25 degrees (viewports used in training are not "
              "included)', which the text counts as 27 iterations (the integer range holds 28), with a random "
              "unseen background per mission (Fig. 14; Fig. 14c shows -5, 16 and 25 degrees)."),
    "result": ("We then performed experiments on this data and observed that the proposed method performs "
               "relatively well in unseen environments."),
    "numbers": ("No per-viewport or per-background number is given: 'the quantitative results given in Tables "
                "1, 2, 3 and 4 are the average values computed over all the experiments, including this one.'"),
}


def parse_yaws(text: str) -> list[float]:
  """``"A:B"`` (every integer from A to B, inclusive) or ``"y1,y2,..."`` -> sorted distinct degrees.

  Raises:
    ValueError: anything else (an empty list, A > B, a non-number, a non-finite value).
  """
  text = str(text).strip()
  try:
    if ":" in text:
      a, b = (int(v) for v in text.split(":"))
      if a > b:
        raise ValueError
      values = [float(v) for v in range(a, b + 1)]
    else:
      values = [float(v) for v in text.split(",") if v.strip()]
  except ValueError:
    values = []
  if not values or not all(np.isfinite(values)):
    raise ValueError(f"--yaws must be A:B (integers, A <= B; write --yaws=-5:25) or comma-separated degrees, "
                     f"got {text!r}")
  return sorted(set(values))


def pool_missions(records: list[dict]) -> dict:
  """One CAR over several missions (autonomous / all commands) and the accepted suggestions' mean Dice."""
  from sats_jax.assist import metrics as M  # pylint: disable=g-import-not-at-top
  manual = sum(r["manual_commands"] for r in records)
  autonomous = sum(r["autonomous_commands"] for r in records)
  dice = [(r["accepted_dice_mean"]["mean"], r["accepted_dice_mean"]["n"]) for r in records
          if r["accepted_dice_mean"]["n"]]
  accepted = sum(n for _, n in dice)
  return {"car": M.car(manual, autonomous), "manual_commands": manual, "autonomous_commands": autonomous,
          "tasks": sum(r["episodes"] for r in records), "accepted": accepted,
          "dice_accepted": sum(m * n for m, n in dice) / accepted if accepted else None}


def worst(rows: list[dict], metric: str) -> dict | None:
  """The row of lowest ``metric`` (the first on ties; rows whose value is None or NaN skipped)."""
  scored = [r for r in rows if r[metric] is not None and r[metric] == r[metric]]
  if not scored:
    return None
  r = min(scored, key=lambda r: r[metric])
  return {"yaw": r["yaw"], "value": r[metric], "backgrounds": r["backgrounds"]}


def nearest_training_distance(yaw: float, training_yaws) -> float:
  return float(min(abs(yaw - t) for t in training_yaws))


def summarize(rows: list[dict], reference: list[dict], training_yaws) -> dict:
  """Worst unseen yaw per metric, the reference means, the verdicts and the means by distance to training."""
  unseen = [r for r in rows if not r["seen_in_training"]]
  out = {"worst_yaw": {m: worst(unseen, m) for m in METRICS},
         "worst_yaw_any": {m: worst(rows, m) for m in METRICS},
         "reference_mean": {}, "unseen_mean": {}, "retained": {}, "graceful": {}, "by_distance": {}}
  for m in METRICS:
    ref = [r[m] for r in reference if r[m] is not None and r[m] == r[m]]
    vals = [r[m] for r in unseen if r[m] is not None and r[m] == r[m]]
    out["reference_mean"][m] = float(np.mean(ref)) if ref else None
    out["unseen_mean"][m] = float(np.mean(vals)) if vals else None
    w, r0 = out["worst_yaw"][m], out["reference_mean"][m]
    out["retained"][m] = w["value"] / r0 if w is not None and r0 else None
    out["graceful"][m] = None if out["retained"][m] is None else bool(out["retained"][m] >= GRACEFUL_RATIO)
  out["background_effect"] = {   # unseen minus training backgrounds, same yaw, same scripts and tasks
      f"{ref['yaw']:g}": {m: (None if row[m] is None or ref[m] is None else row[m] - ref[m]) for m in METRICS}
      for ref in reference for row in rows if row["yaw"] == ref["yaw"]}
  by_distance = collections.defaultdict(list)
  for r in rows:
    by_distance[nearest_training_distance(r["yaw"], training_yaws)].append(r)
  for d in sorted(by_distance):
    group = by_distance[d]
    out["by_distance"][f"{d:g}"] = {
        "yaws": [r["yaw"] for r in group],
        **{m: float(np.nanmean([np.nan if r[m] is None else r[m] for r in group])) for m in METRICS}}
  return out


# --- measuring ----------------------------------------------------------------------------

def make_test_set(folder: Path, yaw: float, unseen: bool, instances: int, seed: int, image_size: int):
  """``(Dataset, seconds generating)``: the gm test set at one yaw (unseen or training backgrounds)."""
  from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
  config = G.GenerateConfig(dataset="gm", instances=instances, seed=seed, backend="cpu", image_size=image_size,
                            unseen=unseen, yaws=(yaw,), fixed_yaw=yaw)
  return common.dataset_or_generate(folder, config)


def measure(predictor, yaw: float, unseen: bool, args, scratch: Path) -> dict:
  """One row: CAR (pooled missions), future-action accuracy and Dice (a test set) at ``yaw``."""
  from sats_jax.assist import evaluate as E  # pylint: disable=g-import-not-at-top
  from sats_jax.model import evaluate as ME  # pylint: disable=g-import-not-at-top
  from sats_jax.world import camera as K  # pylint: disable=g-import-not-at-top
  t0 = time.perf_counter()
  folder = scratch / f"gm_{'unseen' if unseen else 'train'}_{yaw:+g}"
  dataset, generated_s = make_test_set(folder, yaw, unseen, args.instances, args.seed, predictor.image_size[0])
  scores = ME.evaluate_folder(predictor.params, predictor.model_config, folder)
  backgrounds = list(K.UNSEEN_BACKGROUNDS) if unseen else [None] * len(K.UNSEEN_BACKGROUNDS)
  missions = [E.evaluate_car(predictor, "gm", args.episodes, seed=args.seed + i, yaw=yaw, background=b)
              for i, b in enumerate(backgrounds)]
  pooled = pool_missions(missions)
  mission_backgrounds = sorted({r["background"] for r in missions if r["background"]})
  test_backgrounds = collections.Counter(m["background"] for m in dataset.meta)
  row = {"yaw": yaw, "seen_in_training": yaw in args.training_yaws,
         "backgrounds": mission_backgrounds or sorted(test_backgrounds),
         "background_kind": "unseen" if unseen else "training",
         "car": pooled["car"], "future_action_accuracy": scores["action_accuracy"], "dice": scores["fg_dice"],
         "dice_accepted": pooled["dice_accepted"],
         "car_missions": [{"background": r["background"] or "per type", "seed": r["seed"], "car": r["car"],
                           "tasks": r["episodes"], "accepted": r["accepted"], "fork_at": r.get("fork_at")}
                          for r in missions],
         **{k: pooled[k] for k in ("manual_commands", "autonomous_commands", "tasks", "accepted")},
         "test_set": {"episodes": len(dataset), "windows": scores["windows"], "examples": scores["examples"],
                      "valid_steps": scores["valid_steps"], "backgrounds": dict(sorted(test_backgrounds.items())),
                      "acss_pixel_accuracy": scores["acss_pixel_accuracy"], "generated_s": generated_s},
         "seconds": time.perf_counter() - t0}
  print(f"yaw {yaw:+5.1f} ({row['background_kind']} backgrounds): CAR {common.fmt(row['car'])}, accuracy "
        f"{common.fmt(row['future_action_accuracy'])}, Dice {common.fmt(row['dice'])} "
        f"[{row['seconds']:.0f} s]", flush=True)
  return row


def yaws_flag(yaws) -> str:
  """``--yaws``'s value for ``sats generate`` and ``experiments/train_bundled.py``: "0,10,20"."""
  return ",".join(f"{y:g}" for y in yaws)


def train_model(args, quick: bool) -> tuple[str, dict]:
  """Generates gm at the training yaws and trains the small network on the CPU; returns (workdir, record)."""
  from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
  from sats_jax.model import configs as C  # pylint: disable=g-import-not-at-top
  from sats_jax.model import train as T  # pylint: disable=g-import-not-at-top
  from sats_jax.world import camera as K  # pylint: disable=g-import-not-at-top
  suffix = "_quick" if quick else ""
  data, workdir = Path(args.data + suffix), Path(args.workdir + suffix)
  instances = 2 if quick else args.train_instances
  yaws = yaws_flag(args.training_yaws)
  dataset, generated_s = common.dataset_or_generate(
      data, G.GenerateConfig(dataset="gm", instances=instances, seed=0, backend="cpu", image_size=TRAIN_IMAGE_SIZE,
                             yaws=tuple(args.training_yaws)))
  looks = {(float(m["yaw"]), m["background"]) for m in dataset.meta}
  if not all(y in args.training_yaws and b in K.TRAIN_BACKGROUNDS for y, b in looks):
    raise SystemExit(f"unseen.py: error: {data} holds episodes off the training yaws {yaws} or backgrounds "
                     f"{'/'.join(K.TRAIN_BACKGROUNDS)}; give another --data")
  overrides = {"eval_every": 10**9, "checkpoint_every": 10**9, "eval_examples": 4096}
  config = C.get_config("small", image_size=TRAIN_IMAGE_SIZE, log_every=100, **overrides)
  if workdir.exists():
    shutil.rmtree(workdir)
  steps = 4 if quick else 10**6
  result = T.train_and_evaluate(config, str(data), str(workdir), steps=steps, batch_size=TRAIN_BATCH_SIZE,
                                time_limit_s=args.train_seconds, progress=True)
  ev = result.eval_metrics
  commands = [f"sats generate --dataset gm --yaws {yaws} --instances {instances} --seed 0 --backend cpu "
              f"--image-size {TRAIN_IMAGE_SIZE} --out {data}",
              f"sats train --data {data} --config small --image-size {TRAIN_IMAGE_SIZE} --batch-size "
              f"{TRAIN_BATCH_SIZE} --steps {steps} --time-limit {args.train_seconds:g} "
              + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in overrides.items()) + f" --workdir {workdir}"]
  record = {"trained_here": True, "equivalent_commands": commands, "data": str(data), "workdir": str(workdir),
            "training_yaws": list(args.training_yaws), "training_backgrounds": sorted({b for _, b in looks}),
            "episodes": len(dataset), "instances_per_type": instances, "generated_s": generated_s,
            "image_size": TRAIN_IMAGE_SIZE, "batch_size": TRAIN_BATCH_SIZE, "time_limit_s": args.train_seconds,
            "step": int(result.state.step), "train_seconds": ev.get("elapsed_s"),
            "heldout_future_action_accuracy": ev.get("action_accuracy"), "heldout_fg_dice": ev.get("fg_dice")}
  return str(workdir), record


# --- output --------------------------------------------------------------------------------

def figure(rows: list[dict], reference: list[dict], training_yaws, summary: dict) -> np.ndarray:
  """Three panels (CAR, accuracy, Dice) against yaw: the unseen-background curve, training yaws marked.

  Grey dashed lines: the training yaws; blue: the unseen backgrounds at every yaw; red squares: the training
  backgrounds at the training yaws (the in-distribution reference); a black ring: the worst unseen yaw.
  Returns an RGB uint8 image.
  """
  from sats_jax import plots  # pylint: disable=g-import-not-at-top
  panels = []
  for m in METRICS:
    bad = summary["worst_yaw"][m]
    panels.append({"title": f"{LABELS[m]} vs camera yaw (deg)", "vlines": list(training_yaws),
                   "line": ([r["yaw"] for r in rows if r[m] is not None], [r[m] for r in rows if r[m] is not None]),
                   "marks": ([r["yaw"] for r in reference if r[m] is not None],
                             [r[m] for r in reference if r[m] is not None]),
                   "ring": None if bad is None else (bad["yaw"], bad["value"])})
  return plots.curves_against("camera yaw (deg)", panels, [
      "blue: unseen backgrounds, every yaw; red: training backgrounds at the training yaws",
      "dashed: training yaws; ring: the worst unseen yaw"])


def markdown(record: dict) -> str:
  s, rows, ref = record["summary"], record["rows"], record["reference"]
  model = record["model"]
  training = record.get("training") or {}
  lines = ["# Unseen backgrounds and viewports (paper IV-E-5, Figs. 13-14)", "",
           f"Model: `{model['checkpoint']}`, {model['image_size'][0]}x{model['image_size'][1]}, c = "
           f"{model['context']}, L = {model['horizon']}"
           + (f"; trained here for {common.fmt(training.get('train_seconds'), 0)} s ({training.get('step')} steps) "
              f"on gm at yaws {', '.join(f'{y:g}' for y in training['training_yaws'])} with backgrounds "
              f"{'/'.join(training['training_backgrounds'])}" if training.get("trained_here") else
              f"; trained at yaws {', '.join(f'{y:g}' for y in training['training_yaws'])} (its bundle.json), "
              "backgrounds taken as a/b" if training.get("training_yaws") else
              "; its training views were not checked (taken as yaws 0/10/20, backgrounds a/b)") + ".",
           f"Per yaw: CAR of {record['car_tasks_per_yaw']} simulated-operator tasks ({record['episodes']} per "
           f"unseen background {', '.join(record['unseen_backgrounds'])}, seeds {record['seed']}.."
           f"{record['seed'] + len(record['unseen_backgrounds']) - 1}, the same tasks at every yaw); "
           f"future-action accuracy and FG Dice on all full windows of a gm test set generated at that yaw "
           f"({record['instances']} instance(s) per type, unseen backgrounds drawn per episode, seed "
           f"{record['seed']}). Operators are simulated.", "",
           "| yaw | training yaw | backgrounds | CAR | future-action accuracy | FG Dice | Dice (accepted) | "
           "tasks | test windows |", "|---|---|---|---|---|---|---|---|---|"]
  for r in rows:
    lines.append(f"| {r['yaw']:g} | {'yes' if r['seen_in_training'] else 'no'} | {', '.join(r['backgrounds'])} | "
                 f"{common.fmt(r['car'])} | {common.fmt(r['future_action_accuracy'])} | {common.fmt(r['dice'])} | "
                 f"{common.fmt(r['dice_accepted'])} | {r['tasks']} | {r['test_set']['windows']} |")
  lines += ["", "In distribution, for reference (training yaws, training backgrounds, the same tasks and scripts):",
            "", "| yaw | backgrounds | CAR | future-action accuracy | FG Dice | Dice (accepted) |",
            "|---|---|---|---|---|---|"]
  for r in ref:
    lines.append(f"| {r['yaw']:g} | {', '.join(r['backgrounds'])} | {common.fmt(r['car'])} | "
                 f"{common.fmt(r['future_action_accuracy'])} | {common.fmt(r['dice'])} | "
                 f"{common.fmt(r['dice_accepted'])} |")
  lines += ["", f"| metric | in distribution (mean) | unseen yaws (mean) | worst unseen yaw | worst value | "
            f"retained | graceful (>= {GRACEFUL_RATIO:.0%} kept) |", "|---|---|---|---|---|---|---|"]
  for m in METRICS:
    w = s["worst_yaw"][m]
    verdict = {True: "yes", False: "no", None: "-"}[s["graceful"][m]]
    lines.append(f"| {LABELS[m]} | {common.fmt(s['reference_mean'][m])} | {common.fmt(s['unseen_mean'][m])} | "
                 f"{'-' if w is None else format(w['yaw'], 'g')} | {common.fmt(None if w is None else w['value'])} | "
                 f"{common.fmt(s['retained'][m])} | {verdict} |")
  lines += ["", "By distance to the nearest training yaw (all rows, unseen backgrounds):", "",
            "| degrees off | yaws | CAR | future-action accuracy | FG Dice |", "|---|---|---|---|---|"]
  for d, g in s["by_distance"].items():
    lines.append(f"| {d} | {len(g['yaws'])} | {common.fmt(g['car'])} | {common.fmt(g['future_action_accuracy'])} | "
                 f"{common.fmt(g['dice'])} |")
  if s["background_effect"]:
    lines += ["", "The backgrounds alone: unseen minus training backgrounds at the same training yaw (same scripts "
              "and tasks):", "", "| yaw | CAR | future-action accuracy | FG Dice |", "|---|---|---|---|"]
    for y, d in s["background_effect"].items():
      lines.append(f"| {y} | " + " | ".join(f"{d[m]:+.3f}" if d[m] is not None else "-" for m in METRICS) + " |")
  lines += ["", "Reading the columns: the suggestions the operator accepts (hence CAR) and the FG masks (Dice) come "
            "from the network's ACSS transitions (the decoder reads only those); future-action accuracy is the "
            "argmax of its separate action head. In `gm` the training background also tells the type groups apart "
            "(types `a*` are filmed on background a, the rest on b), a cue the unseen backdrops do not carry.",
            "", "## The paper", "", PAPER["setup"], "", f"> {PAPER['result']}", "", PAPER["numbers"], "",
            "So there is no number of the paper to set beside ours; the comparison is qualitative. Differences: "
            f"we train on two backgrounds (a, b), not three, and test on four unseen ones "
            f"({', '.join(record['unseen_backgrounds'])}), not three; our operators are simulated, not people; "
            "and we score every yaw of the range, training yaws included (with unseen backgrounds).", "",
            f"`{NAME}.png`: the three curves against yaw (blue: unseen backgrounds; red squares: training "
            "backgrounds at the training yaws; dashed: training yaws; ringed: the worst unseen yaw)."]
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--checkpoint", default=None, help="a `sats train` workdir or a bundle trained on yaws 0/10/20 "
                      "(default: train one here)")
  parser.add_argument("--train-seconds", type=float, default=480.0, help="training clock when training here")
  parser.add_argument("--train-instances", type=int, default=12, help="gm instances per type to train on")
  parser.add_argument("--data", default="out/data/gm16_yaws0-10-20", help="training data folder (training here)")
  parser.add_argument("--workdir", default="out/runs/unseen_gm16_small", help="training workdir (training here)")
  parser.add_argument("--yaws", default=None, help="A:B inclusive (write --yaws=-5:25) or y1,y2,...; "
                      "default -5:25 (quick: -1:1)")
  parser.add_argument("--episodes", type=int, default=2, help="CAR tasks per unseen background per yaw")
  parser.add_argument("--instances", type=int, default=1, help="gm instances per type in each yaw's test set")
  parser.add_argument("--seed", type=int, default=1, help="the test sets' and missions' seed (training uses 0)")
  parser.add_argument("--quick", action="store_true", help="3 yaws, 1 task per background, 4 training steps")
  parser.add_argument("--out-dir", default=None, help="default: experiments/results (quick: out/experiments)")
  args = parser.parse_args(argv)
  from sats_jax.data import autopilot as AP  # pylint: disable=g-import-not-at-top
  from sats_jax.world import camera as K  # pylint: disable=g-import-not-at-top
  try:
    yaws = parse_yaws(args.yaws if args.yaws is not None else ("-1:1" if args.quick else "-5:25"))
  except ValueError as e:
    parser.error(str(e))
  for name in ("episodes", "instances", "train_instances"):
    if getattr(args, name) < 1:
      parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
  if not args.train_seconds > 0:
    parser.error(f"--train-seconds must be positive, got {args.train_seconds}")
  if args.checkpoint and not Path(args.checkpoint).exists():
    parser.error(f"--checkpoint {args.checkpoint} does not exist")
  if args.quick:
    args.episodes = 1
  args.training_yaws = tuple(AP.TRAIN_YAWS)

  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  t0 = time.perf_counter()
  training = None
  checkpoint = args.checkpoint
  if checkpoint is None:
    checkpoint, training = train_model(args, args.quick)
  try:
    predictor = P.load_predictor(checkpoint)
  except (FileNotFoundError, ValueError) as e:
    parser.error(f"--checkpoint {checkpoint}: {e}")
  if predictor.image_size[0] != predictor.image_size[1]:
    parser.error(f"the simulated camera renders square frames; the model wants {predictor.image_size}")
  model = common.model_record(checkpoint, False, predictor)
  bundled_yaws = (model.get("bundle") or {}).get("yaws")
  if training is None and bundled_yaws is not None:
    if sorted(float(y) for y in bundled_yaws) != sorted(args.training_yaws):
      parser.error(f"--checkpoint {args.checkpoint}: its bundle.json says it was trained at yaws {bundled_yaws}; "
                   f"this runner's training views are yaws {list(args.training_yaws)} (train one with "
                   f"experiments/train_bundled.py --yaws {yaws_flag(args.training_yaws)})")
    training = {"trained_here": False, "training_yaws": list(args.training_yaws),
                "note": "training yaws checked against the bundle's bundle.json; backgrounds taken as a/b"}
  with tempfile.TemporaryDirectory() as scratch:
    rows = [measure(predictor, y, True, args, Path(scratch)) for y in yaws]
    reference = [measure(predictor, y, False, args, Path(scratch)) for y in args.training_yaws]
  summary = summarize(rows, reference, args.training_yaws)
  at_training = {f"{y:g}": {m: r[m] for m in ("car", "future_action_accuracy", "dice", "dice_accepted")}
                 for y in args.training_yaws for r in reference if r["yaw"] == y}
  from sats_jax.assist import evaluate as E  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import operators as O  # pylint: disable=g-import-not-at-top
  record = {**common.header(args.quick), **E.operator_record(O.VISUAL), "model": model,
            "training": training or {"trained_here": False, "training_yaws_assumed": list(args.training_yaws),
                                     "note": "the checkpoint's training views were not checked"},
            "yaws": yaws, "training_yaws": list(args.training_yaws),
            "unseen_backgrounds": list(K.UNSEEN_BACKGROUNDS), "training_backgrounds": list(K.TRAIN_BACKGROUNDS),
            "episodes": args.episodes, "car_tasks_per_yaw": args.episodes * len(K.UNSEEN_BACKGROUNDS),
            "instances": args.instances, "seed": args.seed, "graceful_ratio": GRACEFUL_RATIO,
            "worst_yaw": summary["worst_yaw"], "at_training_yaws_in_distribution": at_training,
            "summary": summary, "rows": rows, "reference": reference, "paper": PAPER,
            "wall_s": time.perf_counter() - t0}
  folder = common.write(NAME, record, markdown(record), args.quick, args.out_dir)
  from sats_jax import fileio  # pylint: disable=g-import-not-at-top
  fileio.write_png(folder / f"{NAME}.png", figure(rows, reference, args.training_yaws, summary))
  for m in METRICS:
    w = summary["worst_yaw"][m]
    print(f"{LABELS[m]}: in distribution {common.fmt(summary['reference_mean'][m])}, worst unseen yaw "
          f"{'-' if w is None else format(w['yaw'], 'g')} at {common.fmt(None if w is None else w['value'])}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
