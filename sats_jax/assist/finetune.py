"""Fine-tuning on recorded operator sessions, measured: record missions, fine-tune, compare CAR.

The paper's loop (its Fig. 1) is record -> train -> assist.  ``record_missions``
is the record step on the simulated crane: a simulated operator works a
mission with SATS in the loop (``mission.run_mission``) and every finished
task goes through the same ``data.recording.TaskRecorder`` that ``sats
console --record`` uses (the frame at each command, its tau, its labels,
manual or accepted-suggestion steps), so the folder is what a user's
recording would be.  On the simulated crane the labels are the simulator's
(``SimObservation.seg``); on the real one they come from the camera file's
palette.

``finetune_experiment`` measures what fine-tuning buys on the ``real`` stand-in
(the 3-DoF crane's sequence types seen with the real look: shadows, moving
cables, a shifted camera; ``data.autopilot``): the CAR of the synthetic-only
model on held-out missions, then ``record_missions`` with that model in the
loop, ``train.train_and_evaluate`` from it (``init``) on the recording alone,
and the CAR of the fine-tuned model on the same held-out missions.  Recorded
and held-out missions are drawn with disjoint seeds, so they share no task.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from sats_jax.actions import ACTION_INDEX
from sats_jax.assist import evaluate as EV
from sats_jax.assist import mission as M
from sats_jax.assist import operators as O
from sats_jax.assist.assistant import Assistant
from sats_jax.assist.sim_robot import SimRobot, SimRobotConfig


@dataclasses.dataclass(frozen=True)
class FinetuneConfig:
  """The experiment's settings.

  Attributes:
    dataset: whose sequence types and look (``real``: the real stand-in).
    record_tasks: tasks recorded (one mission).
    record_seed: the recorded mission's seed (disjoint from ``eval_seeds``).
    eval_seeds: seeds of the held-out missions CAR is measured on.
    eval_episodes: tasks per held-out mission.
    steps: fine-tuning steps.
    batch_size: fine-tuning batch.
    learning_rate: fine-tuning step size (None: the model's own).
  """
  dataset: str = "real"
  record_tasks: int = 48
  record_seed: int = 1000
  eval_seeds: tuple[int, ...] = (0, 1, 2, 3)
  eval_episodes: int = 20
  steps: int = 300
  batch_size: int = 16
  learning_rate: float | None = 1e-4

  def __post_init__(self):
    if self.record_seed in self.eval_seeds:
      raise ValueError(f"record_seed {self.record_seed} is one of the held-out eval_seeds {self.eval_seeds}")
    if self.record_tasks < 1 or self.eval_episodes < 1 or self.steps < 1 or not self.eval_seeds:
      raise ValueError("record_tasks, eval_episodes and steps must be >= 1, with at least one eval seed")


def record_missions(predictor, out_dir, dataset: str = "real", tasks: int = 4, seed: int = 1000,
                    operator: O.OperatorConfig = O.VISUAL) -> dict:
  """A simulated operator's mission with SATS in the loop, every finished task recorded to ``out_dir``.

  Args:
    predictor: the model in the loop (its image size is the recording's).
    out_dir: the dataset folder (new, or a recording to append to).
    dataset: whose sequence types and look.
    tasks: tasks in the mission.
    seed: the mission's and the operator's seed.
    operator: the simulated operator.

  Returns:
    The mission's ``MissionResult.to_dict()`` plus ``recorded`` (episode keys).
  """
  from sats_jax.data import autopilot as AP  # pylint: disable=g-import-not-at-top
  from sats_jax.data.recording import TaskRecorder  # pylint: disable=g-import-not-at-top
  size = predictor.image_size[0]
  plan = O.mission_tasks(dataset, tasks, seed)
  robot = SimRobot(SimRobotConfig(scene=AP.SCENE_OF[dataset], image_size=size, yaw=plan[0].yaw,
                                  background=plan[0].background))
  assistant = Assistant([robot], predictor)
  recorder = TaskRecorder(out_dir, size, dataset_name=f"{dataset}_recorded", recorded_by="simulated operator")

  def on_event(event: dict) -> None:
    kind = event["kind"]
    if kind == "task_start":
      obs = assistant.observation(0)
      recorder.start(0, obs.frame, obs.seg, sequence_type=event["task"].split("/")[0])
    elif kind in ("manual", "autonomous") and recorder.recording(0):
      recorder.step(0, ACTION_INDEX[event["action"]], event["tau"], kind, event["frame"], event["seg"])
    elif kind == "task_done":
      recorder.finish(0)
    elif kind == "task_abandoned":
      recorder.discard(0)

  result = M.run_mission(assistant, O.SimulatedOperator(operator, seed), [plan], on_event=on_event)
  recorder.close()
  return {**result.to_dict(), "recorded": [list(k) for k in recorder.saved]}


def _car(predictor, config: FinetuneConfig) -> dict:
  runs = [EV.evaluate_car(predictor, config.dataset, config.eval_episodes, seed) for seed in config.eval_seeds]
  return {"car": float(np.mean([r["car"] for r in runs])), "car_per_seed": [r["car"] for r in runs],
          "accepted": sum(r["accepted"] for r in runs), "manual_commands": sum(r["manual_commands"] for r in runs),
          "autonomous_commands": sum(r["autonomous_commands"] for r in runs),
          "tasks_completed": sum(r["tasks_completed"] for r in runs)}


def finetune_experiment(bundle, work: str | Path, config: FinetuneConfig = FinetuneConfig(),
                        log=print) -> dict:
  """CAR before and after fine-tuning ``bundle`` on recorded missions (see the module docstring).

  Args:
    bundle: the synthetic-only model (a bundle or a workdir).
    work: a scratch folder for the recording and the fine-tuning run (must not hold them yet).
    config: the settings.
    log: progress lines.

  Returns:
    A JSON-ready dict: ``car_before``, ``car_after`` (means over the held-out
    seeds) and their per-seed records, ``recorded_tasks``, ``finetune_steps``,
    the seeds, and the seconds each phase took.
  """
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  from sats_jax.model import configs as C  # pylint: disable=g-import-not-at-top
  from sats_jax.model import train as T  # pylint: disable=g-import-not-at-top
  from sats_jax.model import checkpoints as ckpt  # pylint: disable=g-import-not-at-top
  work = Path(work)
  recording, workdir = work / "recording", work / "finetuned"
  if recording.exists() or workdir.exists():
    raise ValueError(f"{work} already holds a recording or a run; give a new scratch folder")
  seconds = {}
  base = P.load_predictor(bundle)
  t0 = time.perf_counter()
  before = _car(base, config)
  seconds["car_before"] = time.perf_counter() - t0
  log(f"synthetic-only model: {config.dataset} CAR {before['car']:.4f} on seeds {list(config.eval_seeds)}")
  t0 = time.perf_counter()
  mission = record_missions(base, recording, config.dataset, config.record_tasks, config.record_seed)
  seconds["record"] = time.perf_counter() - t0
  log(f"recorded {len(mission['recorded'])} of {config.record_tasks} tasks (mission CAR {mission['car']:.4f})")
  model_config, _, min_context = ckpt.load_params(bundle, lambda c: T.abstract_state(c, T.make_mesh()))
  overrides = {"min_context": min_context, "test_fraction": 0.0, "log_every": max(1, config.steps // 4)}
  if config.learning_rate is not None:
    overrides["learning_rate"] = config.learning_rate
  run_config = C.get_config(model_config, **overrides)
  t0 = time.perf_counter()
  T.train_and_evaluate(run_config, [str(recording)], workdir, steps=config.steps, batch_size=config.batch_size,
                       init=bundle, progress=False)
  seconds["finetune"] = time.perf_counter() - t0
  t0 = time.perf_counter()
  after = _car(P.load_predictor(workdir), config)
  seconds["car_after"] = time.perf_counter() - t0
  log(f"fine-tuned model: {config.dataset} CAR {after['car']:.4f} (was {before['car']:.4f})")
  return {"dataset": config.dataset, "car_before": before["car"], "car_after": after["car"],
          "before": before, "after": after, "recorded_tasks": len(mission["recorded"]),
          "recorded_actions": mission["manual_commands"] + mission["autonomous_commands"],
          "recording_mission": {k: mission[k] for k in ("car", "accepted", "tasks_completed", "tasks_abandoned")},
          "finetune_steps": config.steps, "batch_size": config.batch_size,
          "learning_rate": run_config.train.learning_rate, "record_seed": config.record_seed,
          "eval_seeds": list(config.eval_seeds), "eval_episodes": config.eval_episodes,
          "seconds": seconds, **EV.operator_record(O.VISUAL)}
