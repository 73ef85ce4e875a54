"""``sats demo``: an assisted mission on the ``gm`` tasks, with a simulated operator, start to finish on a CPU.

What it does:

1. The model.  ``--checkpoint DIR`` (a ``sats train`` workdir or a bundle)
   is used as is.  Otherwise the bundled checkpoint (``sats_jax.assist.bundle``,
   trained on a GPU; its ``bundle.json`` says how).  Without one, the demo's
   own model is built once and cached (under
   ``$SATS_CACHE_DIR``, default ``~/.cache/sats_jax``, keyed by the recipe):
   a small ``gm`` dataset on the MuJoCo C backend (``DemoConfig.instances``
   per sequence type, 16x16 frames), then the ``small`` network trained on it
   (``--steps`` steps, c = 10 observed steps, L = 10 predicted: the CPU budget),
   both with progress bars.  A second run reuses the cache.
2. The mission.  ``DemoConfig.tasks`` tasks drawn from the 22 ``gm`` sequence
   types (fresh instances), one ``SimRobot``, the ``Assistant`` in the loop and
   the ``visual`` simulated operator (``operators``: its rule and times are
   assumptions).  Every step is printed: manual and autonomous commands, the
   suggestion lists it looked at (each row's whole p and its accept length
   n*) and the ones it accepted, each as ``ShownSuggestions.handover_text``
   ("accept #1 for 7 steps: P 0.93 that all 7 are yours"; calibrated where
   the model has a gm calibration, ``assist.calibration``; ``mission.json``
   says ``calibrated``), with the whole p and, where the operator's planned
   stop differs from n*, how many steps it runs; at the end the CAR.
3. The output folder (``--out``, written atomically: staged, then renamed):
   ``mission.mp4`` (the camera and the status beside the last suggestion
   list, the accepted row framed, one video frame per action, mp4v;
   ``sats_jax.assist.video``), ``suggestions/*.png`` (every list it looked
   at, drawn by ``decode.render`` as the paper's Fig. 9 with ranks, n* and
   P(first n* right), confidence strips, step numbers, action letters and a
   legend; ``*_accepted<row>.png`` where it chose one, that row framed),
   ``mission.json`` (the counts, the CAR, the timings, the operator's
   assumptions, the model it used: ``model_record``) and ``log.txt`` (what was
   printed).

On a shared 2-core CPU the first run took 117 s (dataset 23 s, training 83 s, mission 7 s);
the measured time is in ``mission.json`` (``wall_s``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from sats_jax import fileio
from sats_jax.actions import ACTIONS
from sats_jax.assist import evaluate as E
from sats_jax.assist import mission as M
from sats_jax.assist import operators as O
from sats_jax.assist.assistant import Assistant
from sats_jax.assist.sim_robot import SimRobot, SimRobotConfig
from sats_jax.assist.video import MissionVideo
from sats_jax.decode import render

MARKER = "mission.json"   # a folder holding it is a demo output (replaced without --force)


@dataclasses.dataclass(frozen=True)
class DemoConfig:
  """The demo's recipe (the model part is the cache key).

  Attributes:
    image_size: frames of the dataset, the model and the robot.
    context: c, observed steps.
    min_context: train on windows from t >= this (0: suggestions from the
      first frame of a task, its grip included; 1: after its first command).
    horizon: L, predicted steps.
    instances: dataset instances per gm sequence type (22 types).
    train_steps: optimisation steps of the ``small`` network (batch 8).
    tasks: tasks in the mission.
    seed: dataset, training, mission and operator seed.
    fps: video frames per second (one per action).
  """
  image_size: int = 16
  context: int = 10
  min_context: int = 0
  horizon: int = 10
  instances: int = 4
  train_steps: int = 600
  tasks: int = 3
  seed: int = 0
  fps: int = 4

  def model_key(self) -> str:
    """The cache key: the recipe, and a hash of it with the gm sequence types (a new type set retrains)."""
    from sats_jax.data import sequences as Q  # pylint: disable=g-import-not-at-top
    recipe = (f"gm{self.image_size}-c{self.context}-m{self.min_context}-L{self.horizon}-i{self.instances}"
              f"-s{self.train_steps}-seed{self.seed}")
    types = ";".join(f"{t.name}:{t.letters}:{t.background}:{t.mu}:{t.sigma}" for t in Q.SEQUENCE_TYPES["gm"])
    return recipe + "-" + hashlib.sha1((recipe + types).encode()).hexdigest()[:8]


def _from_step(min_context: int) -> str:
  return "from the first frame" if min_context == 0 else f"after command {min_context}"


def cache_dir() -> Path:
  return Path(os.environ.get("SATS_CACHE_DIR", Path.home() / ".cache" / "sats_jax"))


def demo_model(config: DemoConfig, cache: Path | None = None, progress: bool = True, log=print) -> Path:
  """The demo model's workdir, generated and trained if not cached (resumes a killed build).

  Returns:
    The training workdir (pass it to ``predictor.load_predictor``).
  """
  from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
  from sats_jax.model import configs as C  # pylint: disable=g-import-not-at-top
  from sats_jax.model import train as T  # pylint: disable=g-import-not-at-top
  root = (cache or cache_dir()) / "demo" / config.model_key()
  data, workdir = root / "data", root / "run"
  done = root / "done.json"
  if done.is_file():
    log(f"model: cached in {workdir}")
    return workdir
  root.mkdir(parents=True, exist_ok=True)
  log(f"model: none given or cached; building one in {root} "
      f"(gm dataset, {config.instances} instances x 22 types, {config.image_size}x{config.image_size}, CPU)")
  t0 = time.perf_counter()
  G.generate(G.GenerateConfig(dataset="gm", instances=config.instances, seed=config.seed, backend="cpu",
                              image_size=config.image_size), data, progress=progress)
  t1 = time.perf_counter()
  log(f"model: dataset in {t1 - t0:.1f} s; training the small network for {config.train_steps} steps")
  model_config = C.get_config("small", image_size=config.image_size, c=config.context, L=config.horizon,
                              min_context=config.min_context,
                              steps=config.train_steps, log_every=50, eval_every=config.train_steps,
                              checkpoint_every=config.train_steps)
  result = T.train_and_evaluate(model_config, str(data), str(workdir), seed=config.seed, progress=progress)
  t2 = time.perf_counter()
  ev = result.eval_metrics
  fileio.write_json(done, {"recipe": dataclasses.asdict(config), "dataset_s": t1 - t0, "train_s": t2 - t1,
                           "eval": {k: ev[k] for k in ("action_accuracy", "acss_pixel_accuracy", "fg_dice") if k in ev}})
  if ev:
    log(f"model: trained in {t2 - t1:.1f} s; held-out action accuracy {ev['action_accuracy']:.3f}, "
        f"FG Dice {ev['fg_dice']:.3f}")
  return workdir


def list_view(shown, choice) -> dict:
  """``render_suggestions``' keywords for a list the operator looked at: what accepting each row to its drop
  runs, each row's n*, and the row chosen with the steps it runs (the operator's planned stop)."""
  return {"executable": [len(e) for e in shown.executable], "accept_steps": shown.accept_steps,
          "confidence": render.CONFIDENCE if shown.confidence is None else shown.confidence,
          "accepted": None if choice is None else choice.index,
          "accepted_steps": None if choice is None else min(choice.steps, len(shown.executable[choice.index]))}


def accept_line(shown, row: int, prob: float, actions: str) -> str:
  """What the log says of an accepted row: its ``handover_text``, the whole p, the steps run where they are
  not n* (the operator's planned stop), and the actions."""
  n = len(actions)
  ran = "" if shown.accept_steps is not None and n == int(shown.accept_steps[row]) else f"; runs {n}"
  return (f"{shown.handover_text(row)} (whole p={prob:.3f}){ran}: "
          f"{render.plan_text(actions, render.TIMES_SIGN)} -> autonomous")


class _Recorder:
  """Prints the mission step by step and collects the video frames and suggestion images."""

  def __init__(self, n_tasks: int, log, video):
    self.n_tasks, self.log, self.video = n_tasks, log, video   # video: a ``MissionVideo``
    self.task, self.task_name, self.plan = 0, "", ""
    self.frames: list[tuple] = []     # (camera, status, panel): composed as the MP4 is written
    self.pngs: dict[str, np.ndarray] = {}
    self.panel, self.caption = None, "no list yet"
    self.pending = None   # a task's first camera frame, drawn once its first list is known

  def __call__(self, e: dict) -> None:
    from sats_jax.decode import render_suggestions  # pylint: disable=g-import-not-at-top
    kind = e["kind"]
    if kind == "task_start":
      self.task, self.task_name, self.plan = self.task + 1, e["task"], e["plan"]
      self.log(f"\n[t={e['time']:7.1f} s] task {self.task}/{self.n_tasks} {e['task']}: "
               f"plan {render.plan_text(e['plan'], render.TIMES_SIGN)} ({len(e['plan'])} actions)")
      self.flush()
      self.panel, self.caption = None, "no list yet"
      self.pending = e["frame"]
    elif kind == "look":
      shown = e["suggestions"]
      rows = [f"#{i + 1} {shown.probs[i]:.2f} {shown.letters(i) or '-'}"
              + (f" n*={int(shown.accept_steps[i])}" if shown.accept_steps is not None else "")
              for i in range(len(shown.valid)) if shown.valid[i]]
      choice = e["choice"]
      verdict = (f"-> accept #{choice.index + 1} for {choice.steps} steps" if choice is not None
                 else "-> none agrees with the plan; go on by hand")
      self.log(f"  step {shown.step:3d}  suggestions  {' | '.join(rows) or 'none'}  {verdict}")
      view = list_view(shown, choice)
      name = f"task{self.task:02d}_step{shown.step:03d}" + (f"_accepted{choice.index + 1}" if choice else "")
      self.pngs[name] = render_suggestions(shown.frame, shown.as_decoder_output(), **view)
      self.panel = self.video.list_image(shown.frame, shown.as_decoder_output(), **view)
      self.caption = (f"list of step {shown.step}: " +
                      (f"#{choice.index + 1} accepted" if choice is not None else "none accepted"))
      self.flush()
    elif kind == "accept":
      shown = e["suggestions"]
      self.log(f"  step {shown.step:3d}  accepted     {accept_line(shown, e['index'], e['prob'], e['actions'])}")
    elif kind in ("manual", "autonomous"):
      tag = "manual    " if kind == "manual" else f"autonomous (suggestion #{e['suggestion'] + 1})"
      flag = "" if e["planned"] else "  (not the plan's: will be undone)"
      self.log(f"  step {e['step']:3d}  {tag}  {e['action']}{flag}")
      self.flush()
      self._frame(e["frame"], f"step {e['step']}: {kind.upper()} {e['action']}",
                  (70, 70, 70) if kind == "manual" else (0, 140, 50))
    elif kind == "task_done":
      self.log(f"[t={e['time']:7.1f} s] task {self.task} done")

  def _frame(self, frame, what: str, colour) -> None:
    status = [(f"task {self.task}/{self.n_tasks} {self.task_name}", (0, 0, 0)), (what, colour),
              (f"plan {render.plan_text(self.plan)}", (70, 70, 70)), (self.caption, (70, 70, 70))]
    self.frames.append((frame, status, self.panel))

  def flush(self) -> None:
    """The task's start frame, beside the list the operator looked at first (if any came before an action)."""
    if self.pending is not None:
      self._frame(self.pending, "start", (0, 0, 0))
      self.pending = None

  def video_frames(self):
    """The video frames, composed one at a time (each is megabytes: they are not all kept)."""
    return (self.video.frame(*parts) for parts in self.frames)


def write_mp4(path: Path, frames, fps: int) -> None:
  """RGB frames (one size; a list or any iterable) -> an MP4 (mp4v) at ``path``."""
  import cv2  # pylint: disable=g-import-not-at-top
  frames = iter(frames)
  first = next(frames)
  height, width = first.shape[:2]
  writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (width, height))
  if not writer.isOpened():
    raise OSError(f"OpenCV cannot write MP4 (mp4v) to {path}")
  try:
    for frame in itertools.chain([first], frames):
      if frame.shape[:2] != (height, width):
        raise ValueError(f"video frames differ in size: {frame.shape[:2]} after {(height, width)}")
      writer.write(np.ascontiguousarray(frame[..., ::-1]))
  finally:
    writer.release()


def default_model(config: DemoConfig = DemoConfig(), log=print) -> Path:
  """The model used when no ``--checkpoint`` is given: the bundled one, else the demo's own (cached or trained).

  ``SATS_NO_BUNDLE=1`` skips the bundle (to exercise the train-it-yourself path).
  """
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  if bundle.is_bundle(bundle.BUNDLED) and not os.environ.get("SATS_NO_BUNDLE"):
    info = bundle.bundled_info() or {}
    log(f"model: the bundled checkpoint {bundle.BUNDLED} (trained on {info.get('device_kind', '?')}, "
        f"commit {info.get('git_commit', '?')}; held-out action accuracy "
        f"{info.get('heldout_future_action_accuracy', float('nan')):.3f})")
    return bundle.BUNDLED
  return demo_model(config, log=log)


def model_record(workdir, given: bool) -> dict:
  """What ``mission.json`` says of the model the mission used (no absolute path in it).

  Args:
    workdir: what ``load_predictor`` loaded.
    given: it came from ``--checkpoint`` (else from ``default_model``).

  Returns:
    ``source`` (``checkpoint``, ``bundle``: the shipped one, or ``demo``: the
    demo's own, trained here), ``id`` (the bundle's folder name, the demo's
    cache key, or the workdir's name), ``info`` (the bundle's ``bundle.json``,
    the demo's ``done.json``: recipe, timings, held-out metrics; else None) and
    ``config`` (the ``config.json`` it was trained with).
  """
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  from sats_jax.model import checkpoints as ckpt  # pylint: disable=g-import-not-at-top
  path = Path(workdir)
  if bundle.is_bundle(path):
    source, root, info = "checkpoint" if given else "bundle", path, bundle.bundled_info(path)
  else:
    root = ckpt.workdir_and_step(path)[0]
    done = root.parent / "done.json"
    demo_own = not given and done.is_file()
    source, info = ("demo", json.loads(done.read_text())) if demo_own else ("checkpoint", None)
  config_file = root / ckpt.CONFIG_FILE
  return {"source": source, "id": root.parent.name if source == "demo" else root.name, "info": info,
          "config": json.loads(config_file.read_text()) if config_file.is_file() else None}


def run_demo(out, checkpoint=None, config: DemoConfig = DemoConfig(), force: bool = False, stream=None) -> dict:
  """Runs the demo (see the module docstring) and writes its folder.

  Args:
    out: the output folder (new, empty, a previous demo's, or any with ``force``).
    checkpoint: a ``sats train`` workdir or a bundle, or None for ``default_model``
      (the shipped bundle, else the demo's own model).
    config: the mission's ``tasks``, ``seed`` and ``fps``, and the recipe of the
      demo's own model (used only when that model is the one trained).
    force: replace a non-empty ``out`` that is not a demo's.
    stream: where to print (default stdout).

  Returns:
    The ``mission.json`` dict.

  Raises:
    FileExistsError: ``out`` holds something else and ``force`` is off.
    FileNotFoundError / ValueError: a bad checkpoint.
  """
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  t_start = time.perf_counter()
  stream = stream or sys.stdout
  lines: list[str] = []

  def log(text: str = "") -> None:
    lines.append(text)
    print(text, file=stream, flush=True)

  out = Path(out)
  if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / MARKER).is_file() and not force)):
    raise FileExistsError(f"{out} exists and is not a demo output; pass --force to replace it, or choose another --out")
  log("sats demo: SATS assisting a SIMULATED operator (sats_jax.assist.operators: its decisions and timings "
      "are assumptions, not measurements)")
  workdir = Path(checkpoint) if checkpoint is not None else default_model(config, log=log)
  from sats_jax.assist import calibration as CAL  # pylint: disable=g-import-not-at-top
  predictor = P.load_predictor(workdir)
  calibration = CAL.load_calibration(workdir, "gm")
  log("probabilities: " + ("calibrated (the model's calibration.json: p is the chance that a suggestion's actions "
                           "up to its drop are what the operator intends next)" if calibration is not None else
                           "the decoder's raw ones (the model has no gm calibration: sats evaluate calibration --fit)"))
  t_model = time.perf_counter()
  size = predictor.image_size[0]
  tasks = O.mission_tasks("gm", config.tasks, seed=config.seed)
  robot = SimRobot(SimRobotConfig(scene="gm", image_size=size, background=tasks[0].background))
  assistant = Assistant([robot], predictor, calibration=calibration)
  operator = O.SimulatedOperator(O.VISUAL, seed=config.seed)
  log(f"mission: {config.tasks} gm tasks, 1 robot ({size}x{size} camera), c={predictor.context} observed steps "
      f"(suggestions {_from_step(predictor.min_context)} of each task on), top-5 suggestions of "
      f"L={predictor.horizon} steps")
  recorder = _Recorder(config.tasks, log, MissionVideo((size, size), rows=assistant.k,
                                                      steps=min(predictor.horizon, render.MAX_STEPS),
                                                      confidence=assistant.confidence))
  result = M.run_mission(assistant, operator, [tasks], on_event=recorder)
  recorder.flush()
  t_mission = time.perf_counter()
  summary = result.to_dict()
  log(f"\nCAR {summary['car']:.3f}: {summary['autonomous_commands']} autonomous / "
      f"{summary['manual_commands'] + summary['autonomous_commands']} commands "
      f"({summary['accepted']} suggestions accepted, mean p {summary['mean_accepted_prob'] or 0:.2f}); per action: "
      + ", ".join(f"{a} {v:.2f}" for a, v in summary["car_per_action"].items() if v is not None))
  record = {**summary, "tasks": [t.name for t in tasks], "checkpoint": str(workdir),
            "image_size": [size, size], "context": predictor.context, "horizon": predictor.horizon,
            "calibrated": calibration is not None,
            "model": model_record(workdir, given=checkpoint is not None),
            "mission": {"tasks": config.tasks, "seed": config.seed, "fps": config.fps}, **E.operator_record(O.VISUAL),
            "timings_s": {"model": t_model - t_start, "mission": t_mission - t_model}}
  with fileio.staged_dir(out, force=True) as tmp:
    (tmp / "suggestions").mkdir()
    for name, image in recorder.pngs.items():
      fileio.write_png(tmp / "suggestions" / f"{name}.png", image)
    if recorder.frames:
      write_mp4(tmp / "mission.mp4", recorder.video_frames(), config.fps)
    record["wall_s"] = time.perf_counter() - t_start
    fileio.write_bytes(tmp / "log.txt", ("\n".join(lines) + "\n").encode())
    fileio.write_json(tmp / MARKER, record)
  print(f"wrote mission.mp4 ({len(recorder.frames)} frames), {len(recorder.pngs)} suggestion images, "
        f"mission.json and log.txt to {out} in {record['wall_s']:.1f} s", file=stream, flush=True)
  return record


def format_car_table(record: dict) -> str:
  """The CAR result as a text table (``sats evaluate car``)."""
  per = record["car_per_action"]
  head = "| " + " | ".join(ACTIONS) + " | all |"
  sep = "|" + "---|" * (len(ACTIONS) + 1)
  row = "| " + " | ".join("-" if per[a] is None else f"{per[a]:.3f}" for a in ACTIONS) + f" | {record['car']:.3f} |"
  return "\n".join([head, sep, row])


def load_record(path) -> dict:
  return json.loads(Path(path).read_text())
