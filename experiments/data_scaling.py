"""What bounds held-out accuracy on ``gm``: the data, or something else?  One training run per condition.

  python experiments/data_scaling.py --condition stream   # one GPU, 450 s: one 10-minute command
  JAX_PLATFORMS=cpu python experiments/data_scaling.py --condition 5x --quick   # the runner on the CPU

Set-up (every condition): the ``paper`` network on ``gm`` at 64x64, bf16
compute, batch 64, lr 3e-4 (``train_gm_paper.py``'s GPU recipe), one device,
``--time-limit`` seconds on the training clock (compile and stream generation
included), evaluated every ``--eval-every`` steps on the held-out 20 % of the
paper-size ``gm`` dataset (seed 0: the same windows as ``train_gm_paper.json``).

Conditions (``CONDITIONS``):

- ``fixed``: the stored dataset's 80 % training split, 1,760 episodes (the
  path every earlier run took).
- ``1x``, ``5x``, ``25x``: a stream (``sats train --stream``) whose pools
  cycle over 10, 50 or 250 pools of 176 episodes: 1, 5 or 25 times the
  training split's 1,760 distinct episodes, at the stream's compute (each pool
  rolled out anew), so that only the number of distinct episodes differs from
  ``stream``.
- ``stream``: every pool fresh, planned at a seed of its own.
- ``stream_fg5``: ``stream`` with ``fg_weight`` 5 instead of 20: the loss
  weighting, the other suspect.

Each run merges its record into ``data_scaling.json`` (``runs[condition]``,
each with its own command, commit, device and date) and redraws
``data_scaling.png`` (held-out future-action accuracy against the training
clock, one line a run) from every run in the file.  Runs made on separate
machines are joined with ``--merge``:

  python experiments/data_scaling.py --merge a/data_scaling.json b/data_scaling.json

The figure and the table draw the exact Bayes ceilings of
``accuracy_ceiling_gm.json`` for four information sets: the whole past with
the type, i.e. the operator's intent (the upper bound, 0.838); perfect
perception of the whole episode without the type (``--memory 64``: any
observer's ceiling); perfect perception of the ``c`` frames and actions the
network reads (``perception``); the background with the last ``c`` actions
(achievable).  ``bound`` in the JSON compares each run's plateau
(the mean held-out accuracy over the second half of its clock) with them.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402
from experiments import train_gm_paper as TGP  # noqa: E402

NAME = "data_scaling"
TRAIN_EPISODES = 1760          # the paper-size gm dataset's 80 % training split
# condition: (stream pools: None = fresh, 0 = no stream (the stored set); train config overrides)
CONDITIONS = {"fixed": (0, {}), "1x": (10, {}), "5x": (50, {}), "25x": (250, {}), "stream": (None, {}),
              "stream_fg5": (None, {"fg_weight": 5.0})}


def _stream_config(pools, quick: bool):
  from sats_jax.data import stream as S  # pylint: disable=g-import-not-at-top
  if quick:   # 16x16, two episodes a type, the C backend
    return S.StreamConfig(dataset="gm", instances=1, refresh_steps=2, backend="cpu", length_multiple=16,
                          pools=None if pools is None else max(1, pools // 10))
  return S.StreamConfig(dataset="gm", pools=pools)


def distinct_episodes(stream_record: dict | None, stream_pools, dataset, config) -> int:
  """Distinct training episodes the run saw: the stored training split's, or the stream's pools up to the cycle."""
  if stream_record is None:
    from sats_jax.data import windows as W  # pylint: disable=g-import-not-at-top
    return len(W.split_episodes(dataset.meta, test_fraction=config.train.test_fraction, seed=0)[0])
  first, last = stream_record["pools"]
  used = last - first + 1
  return stream_record["episodes_per_pool"] * (used if stream_pools is None else min(used, stream_pools))


# The exact Bayes ceilings drawn beside the runs: (key, label, line style).  ``whole_episode`` is
# ``perception`` with the whole past (accuracy_ceiling_gm_memory<M>.json, M at least the longest episode).
CEILINGS = (("type_past", "type (intent) + whole past: upper bound", "--"),
            ("whole_episode", "whole episode seen, no type: any observer", "-"),
            ("perception", "last c frames + actions seen perfectly", "-."),
            ("background_last_c", "background + last c actions: achievable", ":"))
# Past actions in accuracy_ceiling_gm_memory64.json: the whole past but in windows t > 64, 1e-10 of the windows'
# mass (the enumerated gm episodes have at most 68 actions).
WHOLE_MEMORY = 64


def ceilings() -> dict:
  """The exact Bayes accuracies of ``CEILINGS`` on gm (``accuracy_ceiling_gm*.json``), with the window c."""
  path = common.RESULTS / "accuracy_ceiling_gm.json"
  whole = common.RESULTS / f"accuracy_ceiling_gm_memory{WHOLE_MEMORY}.json"
  if not path.is_file():
    return {}
  d = json.loads(path.read_text())
  out = {"context": d["context"], **{rule: d["exact"]["accuracy"][rule] for rule, _, _ in CEILINGS
                                      if rule in d["exact"]["accuracy"]}}
  if whole.is_file():
    out["whole_episode"] = json.loads(whole.read_text())["exact"]["accuracy"]["perception"]
  return out


RUN_KEYS = ("device_kind", "git_commit", "distinct_episodes", "final_step", "time_limit_s", "evaluations",
            "seconds_to_target", "heldout_future_action_accuracy")   # what the table, figure and bound read


def plateau(run: dict) -> float | None:
  """The mean held-out accuracy over the evaluations in the second half of a run's clock (its last
  evaluation's, which is where the run ended, not its time limit)."""
  evals = run["evaluations"]
  if not evals:
    return None
  half = max(e["elapsed_s"] for e in evals) / 2
  late = [e["action_accuracy"] for e in evals if e["elapsed_s"] >= half]
  return sum(late) / len(late)


def bound(runs: dict, ceil: dict) -> dict:
  """Each run's plateau, their spread, and each plateau as a fraction of the information ceilings."""
  plateaus = {c: plateau(r) for c, r in runs.items()}
  known = [p for p in plateaus.values() if p is not None]
  out = {"plateau": plateaus, "plateau_spread": max(known) - min(known) if known else None}
  if ceil and known:
    out["fraction_of_perception"] = {c: p / ceil["perception"] for c, p in plateaus.items() if p is not None}
    if "whole_episode" in ceil:
      out["fraction_of_whole_episode"] = {c: p / ceil["whole_episode"] for c, p in plateaus.items() if p is not None}
    out["fraction_of_upper_bound"] = {c: p / ceil["type_past"] for c, p in plateaus.items() if p is not None}
  return out


def figure(runs: dict, ceil: dict):
  """Held-out accuracy against the training clock, one line a run (a matplotlib Figure, no pyplot)."""
  from sats_jax import plots  # pylint: disable=g-import-not-at-top
  fig, axes = plots.grid(1, 1, size=(8.0, 5.6))
  ax = axes[0, 0]
  for cond in (c for c in CONDITIONS if c in runs):
    evals = runs[cond]["evaluations"]
    ax.plot([e["elapsed_s"] for e in evals], [e["action_accuracy"] for e in evals], marker=".",
            label=f"{cond} ({runs[cond]['distinct_episodes']:,} episodes)")
  for rule, label, style in CEILINGS:
    if rule in ceil:
      text = label.replace(" c ", f" {ceil['context']} ")
      ax.axhline(ceil[rule], color="k", ls=style, lw=1, label=f"{ceil[rule]:.3f} {text}")
  ax.set_xlabel("training clock (s, compile and generation included)")
  ax.set_ylabel("held-out future-action accuracy")
  ax.set_title("paper network on gm, 64x64, one run a condition; black: exact Bayes ceilings", fontsize=10)
  ax.grid(alpha=0.3)
  ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)   # below: no line hidden
  return fig


def markdown(record: dict) -> str:
  f = common.fmt
  lines = ["# What bounds held-out accuracy on gm", "",
           "The paper network at 64x64, one run a condition (`experiments/data_scaling.py --condition C`), each "
           "with the same held-out windows and time limit. `1x`/`5x`/`25x` cycle over that many times the "
           "stored training split's 1,760 episodes at the stream's compute; `stream` plans every pool anew.", "",
           "| condition | device | distinct episodes | steps | held-out accuracy | s to 0.78 | s to 0.80 | s to 0.82 "
           "| generation share of step time |", "|---|---|---|---|---|---|---|---|---|"]
  for cond in (c for c in CONDITIONS if c in record["runs"]):
    r = record["runs"][cond]
    s = r["seconds_to_target"]
    share = (r.get("stream") or {}).get("generate_share_of_step_time")
    lines.append(f"| {cond} | {r['device_kind']} | {r['distinct_episodes']:,} | {r['final_step']} | "
                 f"{f(r['heldout_future_action_accuracy'])} | {f(s.get('0.78'), 0)} | {f(s.get('0.80'), 0)} | "
                 f"{f(s.get('0.82'), 0)} | {f(share, 3)} |")
  ceil, b = record.get("ceilings") or {}, record.get("bound") or {}
  if b.get("plateau"):
    lines += ["", "Plateau (mean held-out accuracy over the second half of the clock): "
              + ", ".join(f"{c} {f(p)}" for c, p in b["plateau"].items()) + f"; spread {f(b['plateau_spread'])}."]
  if ceil:
    lines += ["", f"Exact Bayes ceilings of the metric on gm's generator (`accuracy_ceiling_gm*.json`, c = "
              f"{ceil['context']}): " + "; ".join(f"{label} {f(ceil[rule])}" for rule, label, _ in CEILINGS
                                                   if rule in ceil) + "."]
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--condition", choices=tuple(CONDITIONS), help="the condition to train (or --merge)")
  parser.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                      help="join the runs of these data_scaling.json files (made elsewhere) into the results, "
                           "a later file's run replacing an earlier one of its condition; trains nothing")
  parser.add_argument("--data", default="out/data/gm_paper", help="the paper-size gm dataset (generated if missing)")
  parser.add_argument("--workdir", default=None, help="default out/runs/data_scaling_<condition>")
  parser.add_argument("--time-limit", type=float, default=450.0,
                      help="training seconds, compile and generation included (default 450: with the held-out set's "
                           "generation, one 10-minute command)")
  parser.add_argument("--eval-every", type=int, default=500)
  parser.add_argument("--eval-examples", type=int, default=2048)
  parser.add_argument("--quick", action="store_true", help="the small config, 16x16, the C backend (CPU)")
  parser.add_argument("--out-dir", default=None)
  args = parser.parse_args(argv)
  if (args.condition is None) == (args.merge is None):
    parser.error("give one of --condition (train a run) or --merge (join runs made elsewhere)")
  folder = Path(args.out_dir) if args.out_dir else (common.QUICK_RESULTS if args.quick else common.RESULTS)
  if args.merge:
    runs = {}
    for path in args.merge:
      try:
        file_runs = json.loads(Path(path).read_text())["runs"]
        for cond, run in file_runs.items():
          missing = [k for k in RUN_KEYS if k not in run]
          if cond not in CONDITIONS or missing:
            raise ValueError(f"run {cond!r} " + (f"lacks {missing}" if cond in CONDITIONS else
                                                 f"is not a condition ({', '.join(CONDITIONS)})"))
        runs.update(file_runs)
      except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        parser.error(f"--merge {path}: not a data_scaling.json with runs ({e}); nothing was written")
    _write(folder, runs, args)
    return 0

  from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
  from sats_jax.data import stream as S  # pylint: disable=g-import-not-at-top
  from sats_jax.model import configs as C  # pylint: disable=g-import-not-at-top
  from sats_jax.model import train as T  # pylint: disable=g-import-not-at-top

  pools, extra = CONDITIONS[args.condition]
  name, size, instances = ("small", 16, 2) if args.quick else ("paper", 64, None)
  overrides = {"image_size": size, "eval_every": 2 if args.quick else args.eval_every,
               "eval_examples": 64 if args.quick else args.eval_examples, "checkpoint_every": 10**9,
               "learning_rate": 3e-4, **extra}
  if not args.quick:
    overrides["dtype"] = "bfloat16"
  config = C.get_config(name, **overrides)
  data = Path("out/data/gm_quick16" if args.quick else args.data)
  dataset, generated_s = common.dataset_or_generate(
      data, G.GenerateConfig(dataset="gm", instances=instances, image_size=size, backend="cpu" if args.quick else "mjx"))
  stream = None if pools == 0 else _stream_config(pools, args.quick)

  workdir = Path(args.workdir or f"out/runs/{NAME}_{args.condition}" + ("_quick" if args.quick else ""))
  if workdir.exists():
    shutil.rmtree(workdir)   # a fresh run: the clock starts at step 0
  T.train_and_evaluate(config, str(data), str(workdir), steps=6 if args.quick else 10**6, batch_size=64,
                       time_limit_s=args.time_limit, progress=True, stream=stream)

  stream_record = json.loads((workdir / S.STREAM_FILE).read_text()) if stream is not None else None
  run = {**common.header(args.quick), "condition": args.condition, "config": name, "dtype": config.model.dtype,
         "batch_size": 64, "learning_rate": config.train.learning_rate, "fg_weight": config.train.fg_weight,
         "time_limit_s": args.time_limit, "stream_pools": pools,
         "heldout": {"dataset": "gm", "dir": str(data), "generated_s": generated_s,
                     "sequences": dataset.stats().get("sequences")},
         "stream": stream_record, "distinct_episodes": distinct_episodes(stream_record, pools, dataset, config),
         **TGP.summarize(workdir, 64), "peak_memory_gb": TGP.peak_memory_gb()}
  _write(folder, {args.condition: run}, args)
  return 0 if math.isfinite(run["heldout_future_action_accuracy"] or float("nan")) else 1


def _write(folder: Path, new_runs: dict, args) -> None:
  """Merge ``new_runs`` into ``folder``'s data_scaling.json and redraw its table and figure."""
  previous = folder / f"{NAME}.json"
  record = json.loads(previous.read_text()) if previous.is_file() else {}
  kept = {c: r for c, r in record.get("runs", {}).items() if c in CONDITIONS and all(k in r for k in RUN_KEYS)}
  dropped = sorted(set(record.get("runs", {})) - set(kept) - set(new_runs))
  if dropped:   # a condition since removed or renamed, or a record of an older format: the new run is kept
    print(f"data_scaling: dropping the earlier run(s) {dropped} of {previous} (not a current condition or "
          f"lacking {', '.join(RUN_KEYS)})", file=sys.stderr)
  runs = {**kept, **new_runs}
  runs = {c: runs[c] for c in CONDITIONS if c in runs}
  ceil = ceilings()
  one = lambda key: ", ".join(sorted({str(r[key]) for r in runs.values()}))   # noqa: E731
  record = {"question": "does held-out accuracy on gm grow with the number of distinct training episodes?",
            "git_commit": one("git_commit"), "device_kind": one("device_kind"),
            "ceiling": ceil.get("type_past"), "ceilings": ceil, "bound": bound(runs, ceil), "runs": runs}
  common.write_with_figures(NAME, record, markdown(record), {f"{NAME}.png": figure(runs, ceil)},
                            args.quick, args.out_dir)


if __name__ == "__main__":
  sys.exit(main())
