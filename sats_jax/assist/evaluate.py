"""The assistant's evaluations: CAR on simulated missions, and the HMM baseline's accuracy.

``evaluate_car`` (paper IV-E-1, Table 1): a simulated operator runs a mission
of ``episodes`` tasks of a dataset's sequence types on a ``SimRobot`` with
SATS in the loop; the result is the CAR overall and per action letter, plus,
for every accepted suggestion, the Dice of its predicted segmentation
(binarised at 0.05, IV-E-4) and the error of its waypoints (IV-E-6) against
what the camera then showed, over the executed steps.

``evaluate_hmm`` (IV-E-2): the HMM is fitted on the training split of a
dataset folder (``windows.split_episodes``, 80/20 by sequence instance) and
predicts the next L actions of every held-out window from its last c; the
score is the future-action accuracy over valid steps.  With a predictor, SATS
is scored on the same windows: the top suggestion's actions (the decoder's
most probable future) and the network's per-step argmax.

``collect_looks``, ``fit_calibration`` and ``evaluate_calibration`` run the
missions whose looks ``calibration`` fits its maps on and scores them with.

All say ``"operators": "simulated"`` where operators are involved: the
numbers depend on ``operators.OperatorConfig``, which is recorded.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sats_jax.assist import calibration as CAL
from sats_jax.assist import hmm as H
from sats_jax.assist import metrics
from sats_jax.assist import mission as M
from sats_jax.assist import operators as O
from sats_jax.assist.assistant import AssistConfig, Assistant
from sats_jax.assist.sim_robot import SimRobot, SimRobotConfig
from sats_jax.actions import FG

SIMULATED_NOTE = ("operators are simulated (sats_jax.assist.operators): their decision rule and timings are "
                  "assumptions, not measurements of people")


def operator_record(config: O.OperatorConfig) -> dict:
  """The operator's assumptions as JSON (what every result that used it carries)."""
  return {"operators": "simulated", "note": SIMULATED_NOTE, "operator": dataclasses.asdict(config)}


class _SegmentTracker:
  """Scores accepted suggestions' images and waypoints against the frames that followed."""

  def __init__(self, assistant):
    self.assistant = assistant
    self.open: dict[int, dict] = {}
    self.dice: list[float] = []
    self.waypoint_errors: list[float] = []
    self.pred_masks, self.true_masks = [], []

  def __call__(self, event: dict) -> None:
    r = event["robot"]
    if event["kind"] == "accept":
      row = event["index"]
      shown = event["suggestions"]
      seg = getattr(self.assistant.observation(r), "seg", None)
      if seg is not None:
        self.open[r] = {"images": shown.images[row], "waypoints": shown.waypoints[row],
                        "n": len(event["actions"]), "segs": [np.asarray(seg)]}
    elif event["kind"] == "autonomous" and r in self.open:
      track = self.open[r]
      if len(track["segs"]) < track["n"]:
        track["segs"].append(np.asarray(event["seg"]))
      else:
        self._close(r)
    elif event["kind"] in ("look", "manual", "task_done", "task_start") and r in self.open:
      self._close(r)

  def _close(self, r: int) -> None:
    track = self.open.pop(r)
    n = min(len(track["segs"]), track["n"])
    true = np.stack(track["segs"][:n]) == FG
    pred = track["images"][:n]
    self.pred_masks.append(pred > metrics.SEGMENT_THRESHOLD)
    self.true_masks.append(true)
    self.dice.append(metrics.dice(pred > metrics.SEGMENT_THRESHOLD, true))
    gt_waypoints = metrics.waypoints_from_masks(true)
    self.waypoint_errors.extend(metrics.waypoint_errors(track["waypoints"][:n], gt_waypoints).tolist())

  def summary(self) -> dict:
    for r in list(self.open):
      self._close(r)
    pooled = (metrics.segment_scores(np.concatenate(self.pred_masks).astype(np.float32), np.concatenate(self.true_masks))
              if self.pred_masks else None)
    return {"accepted_dice_mean": metrics.mean_std(self.dice), "segment_scores_pooled": pooled,
            "waypoint_error_px": metrics.mean_std(self.waypoint_errors)}


def evaluate_car(predictor, dataset: str = "gm", episodes: int = 20, seed: int = 0, yaw: float | None = None,
                 operator: O.OperatorConfig = O.VISUAL, on_event=None, background: str | None = None,
                 fork_at: str = "segment", stop_at_drop: bool = True, k: int = 5, calibration=None,
                 coverage: float | None = None, confidence: float | None = None) -> dict:
  """CAR of SATS with a simulated operator on a mission of ``episodes`` tasks.

  Args:
    predictor: a ``predictor.Predictor`` (its image size sets the camera's).
    dataset: whose sequence types the tasks are (``gm``, ``real``, ``wb``, ``pb``).
    episodes: tasks in the mission.
    seed: the mission's and the operator's seed.
    yaw: camera yaw for every task (default 0, the datasets' default).
    operator: the simulated operator's assumptions.
    on_event: also called with every mission event (printing).
    background: backdrop for every task (default: each sequence type's own).
    fork_at: the decoder's fork rule (``Assistant``; ``"centroid"`` is the paper's).
    stop_at_drop: whether a suggestion ends at its first drop (``Assistant``; False is the paper's).
    k: suggestions per list (the cap with ``coverage``).
    calibration: the model's ``calibration.Calibration`` on ``dataset`` (None: raw probabilities; the
      ``trusting`` operator needs one).
    coverage: the conformal list's level (``Assistant``), or None for the top k.
    confidence: theta of the rows' accept lengths (default: the trusting operator's theta, else 0.9).

  Returns:
    A JSON-ready dict: ``car``, ``car_per_action``, ``manual_commands``,
    ``autonomous_commands``, the mission's other counts, segmentation and
    waypoint scores of the accepted suggestions, and the operator record.
  """
  from sats_jax.data import autopilot as AP  # pylint: disable=g-import-not-at-top
  if dataset not in AP.SCENE_OF:
    raise ValueError(f"unknown dataset {dataset!r}; choose one of {', '.join(AP.SCENE_OF)}")
  if episodes < 1:
    raise ValueError(f"--episodes must be >= 1, got {episodes}")
  if operator.trust_theta is not None and calibration is None:
    raise ValueError(f"the {operator.name} operator acts on calibrated probabilities: the model has no "
                     f"calibration for {dataset} (fit one with `sats evaluate calibration --fit`)")
  height, width = predictor.image_size
  if height != width:
    raise ValueError(f"the simulated camera renders square frames; the predictor wants {height}x{width}")
  tasks = O.mission_tasks(dataset, episodes, seed, yaw, background=background)
  robot = SimRobot(SimRobotConfig(scene=AP.SCENE_OF[dataset], image_size=height, yaw=tasks[0].yaw,
                                  background=tasks[0].background))
  if confidence is None:
    confidence = CAL.CONFIDENCE if operator.trust_theta is None else operator.trust_theta
  assistant = Assistant([robot], predictor, AssistConfig(k=k, fork_at=fork_at, stop_at_drop=stop_at_drop,
                                                        coverage=coverage, confidence=confidence),
                        calibration=calibration)
  tracker = _SegmentTracker(assistant)

  def events(event):
    tracker(event)
    if on_event is not None:
      on_event(event)

  result = M.run_mission(assistant, O.SimulatedOperator(operator, seed), [tasks], on_event=events)
  out = result.to_dict()
  out.update(tracker.summary())
  out.update({"dataset": dataset, "episodes": episodes, "seed": seed, "yaw": tasks[0].yaw, "background": background,
              "image_size": [height, width], "context": predictor.context, "horizon": predictor.horizon,
              "predict_calls": assistant.predict_calls, "fork_at": assistant.fork_at,
              "distinct_steps": assistant.decode_config.distinct_steps,
              "stop_at_drop": assistant.stop_at_drop, "k": k, "calibrated": calibration is not None,
              "coverage": coverage, "confidence": confidence, **operator_record(operator)})
  return out


def evaluate_hmm(data_dir, context: int = 10, horizon: int = 20, predictor=None, seed: int = 0,
                 max_windows: int | None = None, batch_size: int = 16, fork_at: str = "segment") -> dict:
  """Future-action accuracy of the HMM baseline (and of SATS, with a predictor) on held-out windows.

  Args:
    data_dir: a dataset folder (``sats generate --out``).
    context, horizon: c and L of the windows (with a predictor: its own).
    predictor: optional ``Predictor`` to score SATS on the same windows.
    seed: the split's seed (``windows.split_episodes``).
    max_windows: score at most this many held-out windows (evenly spaced).
    batch_size: windows per predictor call (a fixed batch: one trace).
    fork_at: the decoder's fork rule for SATS's top suggestion (``"centroid"``: the paper's).

  Returns:
    A JSON-ready dict with the HMM's parameters, ``hmm_accuracy`` and per
    step, the window count and, with a predictor, ``sats_top1_accuracy`` and
    ``sats_argmax_accuracy``.
  """
  from sats_jax import decode as dec  # pylint: disable=g-import-not-at-top
  from sats_jax.data import store  # pylint: disable=g-import-not-at-top
  from sats_jax.data import windows as W  # pylint: disable=g-import-not-at-top
  if predictor is not None:
    context, horizon = predictor.context, predictor.horizon
  dataset = store.load_dataset(data_dir)
  train_ids, test_ids = W.split_episodes(dataset.meta, seed=seed)
  model = H.fit(dataset.episode(int(k))["actions"] for k in train_ids)
  rows = []   # (episode id, t)
  observed, future, valid = [], [], []
  for k in test_ids:
    o, f, v = H.windows_of(dataset.episode(int(k))["actions"], context, horizon)
    rows.extend((int(k), t) for t in range(context, context + len(o)))
    observed.append(o)
    future.append(f)
    valid.append(v)
  if not rows:
    raise ValueError(f"{data_dir}: no held-out window (every test episode has at most c={context} actions)")
  observed, future, valid = (np.concatenate(x) for x in (observed, future, valid))
  if max_windows is not None and len(rows) > max_windows:
    keep = np.unique(np.round(np.linspace(0, len(rows) - 1, max_windows)).astype(int))
    rows = [rows[i] for i in keep]
    observed, future, valid = observed[keep], future[keep], valid[keep]
  predicted = H.predict(model, observed, horizon)
  acc, per_step = metrics.future_action_accuracy(predicted, future, valid)
  out = {"dataset": dataset.name, "data_dir": str(data_dir), "context": context, "horizon": horizon,
         "train_episodes": int(len(train_ids)), "test_episodes": int(len(test_ids)), "windows": len(rows),
         "hmm_accuracy": acc, "hmm_accuracy_per_step": per_step.tolist(),
         "hmm": {"start": model.start.tolist(), "transition": model.transition.tolist(),
                 "emission_diagonal": np.diag(model.emission).tolist(), "smoothing": model.smoothing}}
  if predictor is None:
    return out
  out["fork_at"] = fork_at   # the decoder's rule for SATS's top suggestion (the assistant's by default)
  top1, argmax = [], []
  episodes = {k: dataset.episode(k) for k in {e for e, _ in rows}}
  for start in range(0, len(rows), batch_size):
    chunk = rows[start:start + batch_size]
    padded = chunk + [chunk[-1]] * (batch_size - len(chunk))
    frames = np.stack([episodes[e]["rgb"][t - context:t] for e, t in padded])
    acts = np.stack([episodes[e]["actions"][t - context:t] for e, t in padded]).astype(np.int32)
    segs = np.stack([episodes[e]["seg"][t - 1] for e, t in padded])
    prediction = predictor.predict(frames, acts, segs)
    decoded = dec.decode_batch(prediction.transitions, prediction.init_states, k=1, fork_at=fork_at)
    top1.append(np.asarray(decoded.actions[:len(chunk), 0]))
    argmax.append(np.asarray(prediction.action_probs[:len(chunk)]).argmax(-1))
  out["sats_top1_accuracy"], per = metrics.future_action_accuracy(np.concatenate(top1), future, valid)
  out["sats_top1_accuracy_per_step"] = per.tolist()
  out["sats_argmax_accuracy"], per = metrics.future_action_accuracy(np.concatenate(argmax), future, valid)
  out["sats_argmax_accuracy_per_step"] = per.tolist()
  return out


# --- calibration (sats_jax.assist.calibration): its data come from simulated missions ------------

def collect_looks(predictor, dataset: str, episodes: int, seed: int, k: int = 5, **car_kwargs) -> tuple[CAL.Looks, dict]:
  """The looks of one simulated mission (``evaluate_car``'s, the ``visual`` operator's): ``calibration``'s data.

  Returns:
    ``(Looks, the mission's CAR record)``.
  """
  records, situations = [], []

  def on_event(event):
    if event["kind"] == "look":
      records.append((event["suggestions"], np.asarray(event["plan"])))
      situations.append(_situation(event.get("task"), event["plan"]))

  record = evaluate_car(predictor, dataset, episodes, seed=seed, on_event=on_event, k=k, **car_kwargs)
  return dataclasses.replace(CAL.looks_from(records), situations=tuple(situations)), record


def _situation(task, plan) -> tuple | None:
  """``(sequence type, the task's actions done)`` of a look whose remaining plan is the rest of its task (no undo
  pending), else None."""
  if task is None:
    return None
  actions, plan = np.asarray(task.actions), np.asarray(plan)
  done = len(actions) - len(plan)
  if done < 0 or not np.array_equal(actions[done:], plan):
    return None
  return task.name.split("/")[0], tuple(int(a) for a in actions[:done])


def next_move_reference(dataset: str, looks: CAL.Looks, levels=CAL.LEVELS, k: int = 5) -> dict:
  """What the generator itself allows a list for the next move (``data.next_move.oracle_list_report``) on these
  looks: per information set (the type and the past; the scene and the past) and level, the smallest mean list
  that holds the next three actions at that level (uncapped and with at most ``k`` rows), and the best coverage
  of any ``k``-row list."""
  from sats_jax.data import next_move  # pylint: disable=g-import-not-at-top
  known = [s for s in (looks.situations or ()) if s is not None]
  if not known:
    return {"looks": 0}
  out = {"looks": len(known), "looks_without_situation": looks.num - len(known)}
  for information in ("type_past", "scene_past"):
    posteriors = [next_move.next_move_posterior(dataset, kind, past, CAL.PREFIX_STEPS, information=information)
                  for kind, past in known]
    out[information] = {f"{level:g}": next_move.oracle_list_report(posteriors, level=level, k=k) for level in levels}
  return out




def fit_calibration(predictor, dataset: str, episodes: int, seed: int = CAL.TRAINING_SEED_BASE, k: int = 5,
                    params_sha256: str | None = None) -> CAL.Calibration:
  """Runs a training-seed mission and fits its calibration (``sats_jax.assist.calibration``'s docstring)."""
  looks, record = collect_looks(predictor, dataset, episodes, CAL.check_training_seed(seed), k=k)
  info = {"dataset": dataset, "seeds": [int(seed)], "episodes": int(episodes), "k": int(k),
          "prefix_steps": CAL.PREFIX_STEPS, "distinct_steps": record.get("distinct_steps"),
          "fork_at": record["fork_at"], "stop_at_drop": record["stop_at_drop"],
          "operator": record["operator"]["name"], "params_sha256": params_sha256}
  return CAL.fit(looks, dataset, info)




def evaluate_calibration(predictor, calibration: CAL.Calibration, dataset: str, episodes: int, seed: int, k: int = 5,
                         levels=CAL.LEVELS, confidence: float = CAL.CONFIDENCE) -> dict:
  """Scores ``calibration`` on a held-out mission (``seed`` must not be one it was fitted on).

  Returns:
    A JSON-ready dict: ``events.whole`` and ``events.prefix`` (``event_report``), ``events.steps``
    (``steps_report``: P(first m right) for every row and m, with ECE per bucket of m, and ``handover``:
    how many steps rows hand over at ``confidence`` and how often all of them came true),
    ``coverage`` (per level: the conformal lists of both events; ``event`` names the one the assistant's
    ``coverage`` cuts to, the next move), and the mission's record.
  """
  if seed in calibration.seeds or seed >= CAL.TRAINING_SEED_BASE:
    raise ValueError(f"seed {seed} is a training seed of the calibration (fitted on {list(calibration.seeds)}; "
                     f"training seeds are >= {CAL.TRAINING_SEED_BASE}): a held-out evaluation needs a fresh one")
  looks, record = collect_looks(predictor, dataset, episodes, seed, k=k)
  events = {e: CAL.event_report(calibration, looks, e, levels) for e in CAL.EVENTS}
  events[CAL.STEP_EVENT] = CAL.steps_report(calibration, looks, confidence=confidence)
  reference = next_move_reference(dataset, looks, levels, k)
  coverage = {}
  for level in levels:
    key = f"{level:g}"
    coverage[key] = {"level": level, "event": CAL.COVERAGE_EVENT,
                     **{e: events[e]["coverage"][key] for e in CAL.EVENTS},
                     "coverage_cap": events[CAL.COVERAGE_EVENT]["coverage_cap"]}
  return {"dataset": dataset, "seed": seed, "episodes": episodes, "k": k, "bins": CAL.BINS,
          "fitted_on": {k_: calibration.info.get(k_) for k_ in ("seeds", "episodes", "looks", "rows")},
          "events": events, "coverage": coverage, "next_move_reference": reference,
          "mission": {k_: record.get(k_)
                      for k_ in ("car", "looks", "accepted", "manual_commands", "autonomous_commands")}}
