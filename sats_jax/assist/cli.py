"""``sats demo``, ``sats suggest``, ``sats evaluate car`` and ``sats evaluate calibration``: parse, call, print.

``add_assist_commands(subparsers)`` registers both on the main ``sats``
parser (each ``func(args)`` returns the exit code: 0 success, 2 bad input,
printed as ``sats <cmd>: error: ...`` on stderr, 1 anything else).
"""

from __future__ import annotations

import argparse

import sys

from sats_jax.cli_args import add_confidence, coverage_level, fail, positive_int


def _cmd_demo(args) -> int:
  from sats_jax.assist import demo  # pylint: disable=g-import-not-at-top
  config = demo.DemoConfig(seed=args.seed, tasks=args.tasks,
                           **({"train_steps": args.steps} if args.steps is not None else {}))
  try:
    demo.run_demo(args.out, checkpoint=args.checkpoint, config=config, force=args.force)
  except (FileExistsError, FileNotFoundError, NotADirectoryError, PermissionError, ValueError) as e:
    return fail("demo", str(e))
  return 0


def model_for(dataset: str, checkpoint=None):
  """``(checkpoint, predictor)``: ``checkpoint``, else the bundled model of ``dataset`` (gm, real: the demo's)."""
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import demo  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  if checkpoint is None and dataset not in ("gm", "real"):   # gm, real: the demo's model
    checkpoint = bundle.bundled_for(dataset)
    if checkpoint is None:
      raise ValueError(f"no --checkpoint and no bundled {dataset} model: pass --checkpoint "
                       f"(a `sats train` workdir or bundle trained on {dataset})")
  if checkpoint is None:
    checkpoint = demo.default_model(demo.DemoConfig(), log=lambda text: print(text, file=sys.stderr))
  return checkpoint, P.load_predictor(checkpoint)


def calibration_for(checkpoint, dataset: str, needed: str | None = None):
  """The model's calibration on ``dataset`` (None, with a note on stderr, when it has none).

  Raises:
    ValueError: it has none and ``needed`` (what needs it) is given.
  """
  from sats_jax.assist import calibration as CAL  # pylint: disable=g-import-not-at-top
  calibration = CAL.load_calibration(checkpoint, dataset)
  if calibration is None:
    hint = (f"{checkpoint} has no {dataset} calibration ({CAL.CALIBRATION_FILE}): fit one with "
            f"`sats evaluate calibration --fit --dataset {dataset}`")
    if needed:
      raise ValueError(f"{needed} needs calibrated probabilities; {hint}")
    print(f"note: the probabilities shown are the decoder's raw ones; {hint}", file=sys.stderr)
  return calibration


def _write_json(path, record: dict) -> int:
  import json  # pylint: disable=g-import-not-at-top
  from sats_jax import fileio  # pylint: disable=g-import-not-at-top
  try:
    fileio.write_json(path, json.loads(json.dumps(record, default=_plain)))
  except OSError as e:
    return fail("evaluate", f"cannot write --json {path}: {e}")
  print(f"wrote {path}")
  return 0


def _plain(x):
  import numpy as np  # pylint: disable=g-import-not-at-top
  return x.tolist() if isinstance(x, np.ndarray) else float(x)


def _cmd_evaluate(args) -> int:
  from sats_jax.data import autopilot as AP  # pylint: disable=g-import-not-at-top
  if args.dataset not in AP.SCENE_OF:
    return fail("evaluate", f"unknown --dataset {args.dataset!r}; choose one of {', '.join(AP.SCENE_OF)}")
  if args.evaluate_command == "calibration":
    return _cmd_evaluate_calibration(args)
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import demo  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import evaluate as E  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import operators as O  # pylint: disable=g-import-not-at-top
  try:
    if args.theta is not None and args.operator != "trusting":
      raise ValueError("--theta is the trusting operator's: pass --operator trusting")
    overrides = {"trust_theta": args.theta} if args.theta is not None else {}
    operator = O.operator_config(args.operator, **overrides)
    checkpoint, predictor = model_for(args.dataset, args.checkpoint)
    needed = ("--operator trusting" if operator.trust_theta is not None else
              "--coverage" if args.coverage is not None else None)
    calibration = calibration_for(checkpoint, args.dataset, needed)
    if args.theta is None and args.confidence is not None and operator.trust_theta is not None:
      operator = O.operator_config(args.operator, trust_theta=args.confidence)
    record = E.evaluate_car(predictor, args.dataset, args.episodes, seed=args.seed, yaw=args.yaw, operator=operator,
                            fork_at=args.fork_at, stop_at_drop=args.stop_at_drop, k=args.k, calibration=calibration,
                            coverage=args.coverage, confidence=args.confidence)
  except (FileNotFoundError, NotADirectoryError, PermissionError, ValueError) as e:
    return fail("evaluate", str(e))
  from sats_jax import provenance  # pylint: disable=g-import-not-at-top
  record = {**provenance.header(), "checkpoint": bundle.display_path(checkpoint), **record}
  print(f"CAR on {args.episodes} {args.dataset} tasks, {operator.name} operator (SIMULATED: "
        f"sats_jax.assist.operators), seed {args.seed}:")
  print(demo.format_car_table(record))
  print(f"manual {record['manual_commands']}, autonomous {record['autonomous_commands']} "
        f"(wrong {record['wrong_autonomous']}), {record['accepted']} suggestions accepted of {record['looks']} looks")
  return _write_json(args.json, record) if args.json else 0


def _cmd_evaluate_calibration(args) -> int:
  from sats_jax import provenance  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import calibration as CAL  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import evaluate as E  # pylint: disable=g-import-not-at-top
  seed = args.seed if args.seed is not None else (CAL.TRAINING_SEED_BASE if args.fit else 0)
  levels = tuple(sorted(set(CAL.LEVELS) | ({args.coverage} if args.coverage is not None else set())))
  try:
    checkpoint, predictor = model_for(args.dataset, args.checkpoint)
    if args.fit:
      CAL.check_training_seed(seed)
      calibration = E.fit_calibration(predictor, args.dataset, args.episodes, seed=seed, k=args.k,
                                        params_sha256=CAL.params_sha256(checkpoint))
      path = CAL.save_calibration(checkpoint, calibration, provenance.header())
      print(f"fitted the {args.dataset} calibration on seed {seed} ({calibration.info['looks']} looks, "
            f"{calibration.info['rows']} rows); whole-event coverage cap {calibration.coverage_cap('whole'):.3f}")
      print(f"wrote {bundle.display_path(path)}")
      record = {**provenance.header(), "checkpoint": bundle.display_path(checkpoint), "fit": True,
                **{k: v for k, v in calibration.to_dict().items() if k != "events"}}
    else:
      calibration = calibration_for(checkpoint, args.dataset, needed="sats evaluate calibration")
      record = E.evaluate_calibration(predictor, calibration, args.dataset, args.episodes, seed, k=args.k,
                                        levels=levels, confidence=CAL.check_confidence(
                                            CAL.CONFIDENCE if args.confidence is None else args.confidence))
      record = {**provenance.header(), "checkpoint": bundle.display_path(checkpoint), **record}
      for event in CAL.ALL_EVENTS:
        r = record["events"][event]
        print(f"{event:6s}: ECE {r['ece_raw']:.3f} -> {r['ece']:.3f}, Brier {r['brier_raw']:.3f} -> {r['brier']:.3f}, "
              f"sharpness {r['sharpness']:.3f}, n {r['n']}")
      h = record["events"][CAL.STEP_EVENT]["handover"]
      print(f"hand-over at {h['confidence']:g}: {h['handed_over']:.3f} of the rows hand over n* >= 1 steps "
            f"(mean n* {h['mean_accept_steps']:.2f}); all n* right in {h['right']:.3f} of them")
      for key, c in record["coverage"].items():
        shown = c[c["event"]]
        print(f"coverage {key}: {c['event']} event, empirical {shown['empirical']:.3f}, mean list "
              f"{shown['mean_length']:.2f}, p95 {shown['p95_length']:.0f}"
              + ("" if shown["reachable"] else f" (unreachable: the capped list holds it in {c['coverage_cap']:.3f})"))
  except (FileNotFoundError, NotADirectoryError, PermissionError, ValueError) as e:
    return fail("evaluate", str(e))
  return _write_json(args.json, record) if args.json else 0


def _cmd_suggest(args) -> int:
  from sats_jax.assist import suggest as SG  # pylint: disable=g-import-not-at-top
  from sats_jax.data import store  # pylint: disable=g-import-not-at-top
  try:
    payload = SG.suggest(args.checkpoint, args.data, args.episode, args.t, args.out, k=args.k, eps=args.eps,
                         fork_at=args.fork_at, force=args.force, coverage=args.coverage,
                         **({} if args.confidence is None else {"confidence": args.confidence}))
  except (ValueError, FileNotFoundError, FileExistsError, store.DatasetError) as e:
    return fail("suggest", str(e))
  rows = zip(payload["actions_letters"], payload["probs"], payload["prefix_probs"], payload["valid"],
             payload["handover"])
  label = "p" if payload["calibrated"] else "p (raw: no calibration)"
  for rank, (letters, p, prefix, valid, handover) in enumerate(rows, 1):
    if valid:   # the whole p, the first three's, the actions, and how many steps can be handed over
      print(f"#{rank}  {label}={p:.3f} (first 3: {prefix:.3f})  {letters}  -> {handover}")
  print(f"truth     {payload['ground_truth_actions']}")
  print(f"wrote suggestions.json and suggestions.png to {args.out}")
  return 0


def add_assist_commands(subparsers) -> None:
  """Registers ``sats demo`` and ``sats evaluate car`` on the main parser's subparsers."""
  about = ("an assisted gm mission with a simulated operator, on the model that ships with the package "
           "(sats_jax/assets/gm, 64x64) unless --checkpoint is given; without a bundle (or with SATS_NO_BUNDLE=1) "
           "it first trains a small model (a few minutes on a CPU, cached)")
  d = subparsers.add_parser("demo", help=about, description=f"sats demo: {about}.")
  d.add_argument("--out", default="out/demo", help="output folder: mission.mp4, suggestions/, mission.json")
  d.add_argument("--checkpoint", default=None,
                 help="a `sats train` workdir or a model bundle (default: the bundled model)")
  d.add_argument("--steps", type=positive_int, default=None,
                 help="training steps of the model the demo trains when there is no bundle (default 600; "
                      "ignored with --checkpoint or the bundle)")
  d.add_argument("--tasks", type=positive_int, default=3, help="tasks in the mission (default 3)")
  d.add_argument("--seed", type=int, default=0)
  d.add_argument("--force", action="store_true", help="replace a non-empty --out that is not a demo output")
  d.set_defaults(func=_cmd_demo)

  sg = subparsers.add_parser("suggest", help="the suggestion list of a trained model at one step of an episode")
  sg.add_argument("--checkpoint", required=True, help="a `sats train` workdir")
  sg.add_argument("--data", required=True, help="a dataset folder (same image size as the model)")
  sg.add_argument("--episode", type=int, required=True)
  sg.add_argument("--t", type=int, required=True,
                  help="the current step: min_context <= t <= T-1 (t < c: a padded window, as in training)")
  sg.add_argument("--k", type=positive_int, default=5)
  sg.add_argument("--eps", type=float, default=None,
                  help="the decoder's fork threshold (default: the assistant's, 0.02; the paper's: 0.1)")
  sg.add_argument("--fork-at", default="segment", choices=("segment", "centroid"),
                  help="the decoder's fork rule (the assistant's default: segment; centroid: the paper's)")
  sg.add_argument("--coverage", type=coverage_level, default=None,
                  help="show the fewest suggestions that hold the next intended sequence with this probability "
                       "(the model's conformal threshold; --k is the cap)")
  add_confidence(sg)
  sg.add_argument("--out", required=True)
  sg.add_argument("--force", action="store_true")
  sg.set_defaults(func=_cmd_suggest)

  ev = subparsers.add_parser("evaluate", help="evaluate SATS with simulated operators")
  ev_sub = ev.add_subparsers(dest="evaluate_command", required=True)
  car = ev_sub.add_parser("car", help="command automation rate (paper Table 1) on a simulated mission")
  car.add_argument("--checkpoint", default=None,
                   help="a `sats train` workdir or bundle (default: the bundled model of --dataset: "
                        "sats_jax/assets/<gm|wb|pb>_small; real: the gm one)")
  car.add_argument("--dataset", required=True, help="sequence types of the tasks: gm, real, wb or pb")
  car.add_argument("--episodes", type=positive_int, default=20, help="tasks in the mission (default 20)")
  car.add_argument("--seed", type=int, default=0)
  car.add_argument("--yaw", type=float, default=None, help="camera yaw, degrees (default 0)")
  car.add_argument("--operator", default="visual", choices=("visual", "text-only", "trusting"),
                   help="the simulated operator's assumptions (default visual; trusting: runs the row with "
                        "the longest accept length n*(--theta) for n* steps, unchecked)")
  car.add_argument("--theta", type=float, default=None,
                   help="the trusting operator's confidence: it hands over the steps whose calibrated "
                        "P(first m right) >= theta (default 0.9)")
  car.add_argument("--fork-at", default="segment", choices=("segment", "centroid"),
                   help="where the decoder reads a branch's fork row: the FG segment's mean row (default) or "
                        "the centroid's pixel (the paper's rule)")
  car.add_argument("--stop-at-drop", action=argparse.BooleanOptionalAction, default=True,
                   help="a suggestion ends at its first drop and is ranked by what it would run (default); "
                        "--no-stop-at-drop: the paper's ranking of whole L-step sequences")
  _add_list_options(car)
  add_confidence(car)
  car.add_argument("--json", default=None, help="also write the result as JSON here")

  cal = ev_sub.add_parser("calibration", help="are the suggestion probabilities calibrated? (held-out missions); "
                                              "--fit: fit the model's calibration on a training-seed mission")
  cal.add_argument("--checkpoint", default=None,
                   help="a `sats train` workdir or bundle (default: the bundled model of --dataset); its "
                        "calibration.json is read (and, with --fit, written)")
  cal.add_argument("--dataset", required=True, help="sequence types of the tasks: gm, real, wb or pb")
  cal.add_argument("--episodes", type=positive_int, default=40, help="tasks in the mission (default 40)")
  cal.add_argument("--seed", type=int, default=None,
                   help="the mission's seed: held out (< 10000, default 0), or with --fit a training seed "
                        "(>= 10000, default 10000)")
  cal.add_argument("--fit", action="store_true", help="fit the map and conformal scores, write calibration.json")
  _add_list_options(cal)
  add_confidence(cal)   # the held-out hand-over: rows' n* at theta and how often all n* came true
  cal.add_argument("--json", default=None, help="also write the result as JSON here")
  ev.set_defaults(func=_cmd_evaluate)


def _add_list_options(parser) -> None:
  parser.add_argument("--k", type=positive_int, default=5, help="suggestions per list (the cap with --coverage)")
  parser.add_argument("--coverage", type=coverage_level, default=None,
                      help="show the fewest suggestions that hold the next intended sequence with this probability "
                           "(evaluate calibration: also report this level)")
