"""Wall Builder and Pyramid Builder (paper IV-F, IV-G, Figs. 16-17): whole structures, assisted.

  python experiments/builders.py              # the bundled 64x64 wb and pb models (sats_jax/assets/{wb,pb})
  python experiments/builders.py --quick                              # untrained tiny models: plumbing only

Three missions, each built ``--repeats`` times (default 20; build i has seed
``--seed`` + i: its path orders, tau noise and operator stream), one
``SimRobot`` per build, SATS in the loop (``Assistant``) and a simulated
operator (``operators``, ``visual`` by default: its rule and times are
assumptions, recorded in the JSON), played by ``mission.run_mission``:

* ``wall``: the ``wb`` wall in running bond, one task per brick slot in build
  order (bottom row left to right, then the middle row with its half bricks,
  then the top row: 10 tasks), with the ``wb`` model.
* ``pyramid``: the ``pb`` pyramid, one task per block slot (4 bases, 3, 2, 1
  cap: 10 tasks), with the ``pb`` model.
* ``pyramid_wrong_start``: the pyramid again, but the base is already laid
  with two of its four blocks in wrong places (``WRONG_START``: block 1 ten
  centimetres in front of its slot, block 3 five centimetres right of it, both
  resting on the table).  The operator's plan first moves each misplaced block
  to its slot (a *correction* task: from S to the block, G, to the slot, D;
  moves along X first, then Z, on the 2.5 cm action grid; a block whose slot
  another misplaced block covers waits for it: ``correction_order``), then builds the
  remaining slots (4..9) as in ``pyramid``.  Correction paths (moves before
  the grip) are not among the sequence types the model was trained on; their
  CAR is reported apart from the build tasks'.

Choices (the numbers depend on them):

* Tasks.  Build task k is the builder sequence type of slot k (G, the run to
  the slot, D; ``sequences.builder_types``), its path order (R first or F
  first, both are types) drawn per slot from ``--seed``, one fresh noisy
  instance (tau noise only: builder run lengths are exact), from the mission
  seeds (``operators.MISSION_SEED_OFFSET``) that no training set uses.
* The structure persists.  The datasets, and ``evaluate_car`` missions, lay
  the world out anew for every task (``autopilot.builder_layout``: earlier
  slots perfectly built, this brick at S), so a placement error could never
  show.  Here the robot is a ``BuildSite``: a ``SimRobot`` whose reset
  (``run_mission`` resets the robot at every task start) re-homes the crane
  above S with the magnet off and feeds the task's brick to S from the pile
  (a feeder's job, as the paper's builders start each brick at the source;
  it costs no command), and leaves every other object exactly as the last
  task left it: position, orientation and velocity (a brick still settling
  goes on settling).  ``mission.py`` is unchanged.
* Placed correctly.  A brick is placed correctly when, at the end of the
  mission, its centre is within ``TOLERANCE`` = 1/4 of its own half-size of
  its slot along each of X, Y (height: resting on the right support) and Z,
  and it is tilted less than ``MAX_TILT_DEG`` = 5 degrees.  (A perfectly
  executed plan leaves errors below 5 mm in X and 2.5 mm in Y on these
  scenes: contact softness and the drop; one grid step off is 25 mm.)  We
  also check each brick at the end of the task that placed it.  The share is
  over all bricks of the structure (pooled over the builds); a build is
  ``completed`` when every task ended and every brick is placed correctly.
* CAR pools the commands of a mission's builds (overall and per action
  letter); the JSON also has each build's CAR and counts.
* The operator follows its plan exactly and undoes any wrong autonomous
  action with its inverse (``operators``), so with the ``visual`` operator
  (no counting errors) every accepted suggestion runs only planned actions;
  what can still go wrong is the physics.  ``--operator text-only``
  (misjudges where to stop 20 % of the time) lets wrong actions run and be
  undone.

Outputs (``--out-dir``, default ``experiments/results``; ``--quick``:
``out/experiments``): ``builders.json`` (the provenance header; ``car_wb``,
``car_pb``, ``car_pyramid_wrong_start``, per-action CARs, placed-correctly
shares and completed flags; per mission the pooled counts and every build's
record with the placement of every brick; the paper's figures, the
checkpoints, the operator's assumptions), ``builders.md`` (the table, paper
beside ours), ``builders_{wall,pyramid,pyramid_wrong_start}.mp4`` (the first
build of each, one frame per action: the model's 16 px camera view and a
larger render of the same state, the action letter with M = manual / A =
autonomous) and ``builders_<mission>.png`` (its start and final structure).

The paper's CAR: 96.27 % (Wall Builder) and 96.14 % (Pyramid Builder), five
volunteers; ours is a simulated operator with a small CPU-trained model.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402
from sats_jax import fileio  # noqa: E402
from sats_jax.actions import ACTIONS, NUM_ACTIONS  # noqa: E402
from sats_jax.assist import demo  # noqa: E402
from sats_jax.assist import evaluate as E  # noqa: E402
from sats_jax.assist import metrics  # noqa: E402
from sats_jax.assist import mission as M  # noqa: E402
from sats_jax.assist import operators as O  # noqa: E402
from sats_jax.assist.sim_robot import SimRobot, SimRobotConfig  # noqa: E402
from sats_jax.cli_args import positive_int  # noqa: E402
from sats_jax.data import autopilot as AP  # noqa: E402
from sats_jax.data import sequences as Q  # noqa: E402
from sats_jax.decode import render  # noqa: E402
from sats_jax.world import scene as S  # noqa: E402

NAME = "builders"
PAPER_CAR = {"wall": 0.9627, "pyramid": 0.9614}
TOLERANCE = 0.25        # of the brick's half-size, per axis
MAX_TILT_DEG = 5.0
# The wrong start: slots 0..built-1 laid, with these blocks at these (x, z) on the table instead.
WRONG_START = {"built": 4, "misplaced": {1: (0.05, 0.0), 3: (0.30, -0.10)}}
MISSIONS = {"wall": "wb", "pyramid": "pb", "pyramid_wrong_start": "pb"}
VIEW = 160              # pixels of each half of a video frame
FPS = 10


# --- placement ------------------------------------------------------------------------------------

def tilt_deg(quats) -> np.ndarray:
  """Angle in degrees between each object's up axis and +Y, from MuJoCo quaternions (w, x, y, z) [n, 4]."""
  q = np.asarray(quats, np.float64).reshape(-1, 4)
  q = q / np.linalg.norm(q, axis=-1, keepdims=True)
  r_yy = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 3] ** 2)
  return np.degrees(np.arccos(np.clip(r_yy, -1.0, 1.0)))


def placement(positions, slots, halves, quats=None, tolerance: float = TOLERANCE,
              max_tilt: float = MAX_TILT_DEG) -> dict:
  """Which objects rest in their slots.

  Args:
    positions: [n, 3] object centres (x, y up, z).
    slots: [n, 3] where each should rest (``SceneConfig.slots``).
    halves: [n, 3] half extents.
    quats: [n, 4] orientations (w, x, y, z), or None to skip the tilt test.
    tolerance: the allowed error per axis, as a fraction of the object's half-size on that axis.
    max_tilt: degrees.

  Returns:
    ``ok`` [n] bool, ``error`` [n, 3] (metres), ``tilt_deg`` [n] (NaN without
    quats) and ``share`` (the fraction of objects that are ok).
  """
  positions, slots, halves = (np.asarray(a, np.float64).reshape(-1, 3) for a in (positions, slots, halves))
  if not positions.shape == slots.shape == halves.shape:
    raise ValueError(f"positions {positions.shape}, slots {slots.shape} and halves {halves.shape} must match")
  error = positions - slots
  ok = np.all(np.abs(error) <= tolerance * halves, axis=-1)
  tilt = np.full(len(positions), np.nan) if quats is None else tilt_deg(quats)
  if quats is not None:
    ok &= tilt <= max_tilt
  return {"ok": ok, "error": error, "tilt_deg": tilt, "share": float(ok.mean()) if len(ok) else float("nan")}


# --- tasks ----------------------------------------------------------------------------------------

def _task(name: str, actions, tau, positions=None) -> O.Task:
  return O.Task(name=name, actions=np.asarray(actions, np.int32), tau=np.asarray(tau, np.float32),
                background="a", yaw=0.0, positions=positions)


def build_tasks(dataset: str, seed: int = 0, first: int = 0) -> list[O.Task]:
  """One task per slot ``first..n-1`` of the builder ``dataset``, in build order (path order drawn per slot)."""
  if dataset not in ("wb", "pb"):
    raise ValueError(f"builders are wb and pb, not {dataset!r}")
  instances = {i.sequence_type: i for i in AP.plan_instances(dataset, 1, seed=O.MISSION_SEED_OFFSET + seed)}
  rng = np.random.default_rng([seed, 17])
  n = len(S.make_scene(dataset).slots)
  out = []
  for k in range(first, n):
    inst = instances[f"slot{k}-{('RF', 'FR')[int(rng.integers(2))]}"]
    out.append(_task(inst.key, inst.actions, inst.tau, inst.positions))
  return out


def _runs(d0: float, d1: float, plus: str, minus: str) -> list[tuple[str, int]]:
  n = int(round((d1 - d0) / S.STEP))
  return [] if n == 0 else [(plus if n > 0 else minus, abs(n))]


def correction_type(scene: S.SceneConfig, obj: int, at) -> Q.SequenceType:
  """The path that moves object ``obj`` from ``at`` (x, z) to its slot: from S to it, G, to the slot, D.

  Moves go along X first, then Z (R = +x, F = -z), in whole grid steps.
  """
  (sx, sz), (tx, _, tz) = scene.source, scene.slots[obj]
  ax, az = at
  runs = (_runs(sx, ax, "R", "L") + _runs(-sz, -az, "F", "B") + [("G", 1)]
          + _runs(ax, tx, "R", "L") + _runs(-az, -tz, "F", "B") + [("D", 1)])
  return Q.SequenceType(f"fix{obj}", "".join(c for c, _ in runs), "a", lengths=tuple(n for _, n in runs), slot=obj)


def wrong_start_layout(scene: S.SceneConfig, built: int, misplaced: dict) -> np.ndarray:
  """Object positions [n, 3]: slots ``0..built-1`` laid, ``misplaced`` objects at their (x, z) on the table.

  The others wait in the pile; nothing waits at S.

  Raises:
    ValueError: a misplaced object outside the laid slots, in its own slot,
      off the action grid from S, out of the crane's reach, or overlapping
      another object.
  """
  n = len(scene.objects)
  if not 0 < built <= n:
    raise ValueError(f"built must be in 1..{n}, got {built}")
  pos = AP.builder_layout(scene, built - 1)
  pos[built - 1] = scene.slots[built - 1]
  half = np.array([o.half for o in scene.objects])
  for k, (x, z) in misplaced.items():
    if not 0 <= k < built:
      raise ValueError(f"misplaced block {k} is not among the laid slots 0..{built - 1}")
    off = (np.array([x, z]) - np.asarray(scene.source)) / S.STEP
    if np.any(np.abs(off - np.round(off)) > 1e-6):
      raise ValueError(f"misplaced block {k} at {(x, z)} is off the {S.STEP} m action grid from S {scene.source}")
    (xlo, xhi), (zlo, zhi) = S.CARRIAGE_LIMITS
    if not (xlo <= x <= xhi and zlo <= z <= zhi):
      raise ValueError(f"misplaced block {k} at {(x, z)} is out of the crane's reach {S.CARRIAGE_LIMITS}")
    if np.allclose([x, z], [scene.slots[k][0], scene.slots[k][2]]):
      raise ValueError(f"misplaced block {k} at {(x, z)} is in its own slot")
    pos[k] = [x, half[k, 1], z]
  for k in misplaced:
    hit = _overlaps(pos, half, k)
    if hit.any():
      raise ValueError(f"misplaced block {k} at {tuple(pos[k, [0, 2]])} overlaps block {int(np.flatnonzero(hit)[0])}")
  return pos


def _overlaps(pos, half, k: int) -> np.ndarray:
  """[n] bool: the objects whose X-Z footprint overlaps object ``k``'s (not ``k`` itself)."""
  hit = np.all(np.abs(pos[:, [0, 2]] - pos[k, [0, 2]]) < (half[:, [0, 2]] + half[k, [0, 2]] - 1e-9), axis=-1)
  hit[k] = False
  return hit


def correction_order(scene: S.SceneConfig, positions, misplaced) -> list[int]:
  """The order to move the ``misplaced`` objects to their slots: each once its slot is clear.

  A slot is clear when no object still to be moved covers it; among those
  ready, the lowest index first.

  Raises:
    ValueError: the misplaced objects block each other's slots in a cycle
      (it would need a set-aside move, which the plan does not make).
  """
  pos = np.array(positions, np.float64)
  half = np.array([o.half for o in scene.objects])
  todo, order = sorted(misplaced), []
  while todo:
    ready = []
    for k in todo:
      at_slot = pos.copy()
      at_slot[k] = scene.slots[k]
      covers = _overlaps(at_slot, half, k)
      if not any(covers[j] for j in todo if j != k):
        ready.append(k)
    if not ready:
      raise ValueError(f"misplaced blocks {todo} cover each other's slots; no order moves each straight to its slot")
    order.append(ready[0])
    todo.remove(ready[0])
    pos[ready[0]] = scene.slots[ready[0]]
  return order


def wrong_start_tasks(dataset: str, built: int, misplaced: dict, seed: int = 0) -> list[O.Task]:
  """The corrections (one per misplaced block, ``correction_order``), then the build tasks of slots ``built..``."""
  scene = S.make_scene(dataset)
  start = wrong_start_layout(scene, built, misplaced)
  tasks = []
  for k in correction_order(scene, start, misplaced):
    seq = correction_type(scene, k, misplaced[k])
    actions, tau, _ = Q.sample_instance(seq, np.random.default_rng([O.MISSION_SEED_OFFSET + seed, 99, k]))
    tasks.append(_task(f"{seq.name}/0", actions, tau, start if not tasks else None))
  return tasks + build_tasks(dataset, seed, first=built)


def placed_object(task_name: str) -> int:
  """The object a task places: ``slot<k>-..`` (a build task) or ``fix<k>/..`` (a correction) -> k."""
  head = task_name.split("/")[0].split("-")[0]
  for prefix in ("slot", "fix"):
    if head.startswith(prefix) and head[len(prefix):].isdigit():
      return int(head[len(prefix):])
  raise ValueError(f"{task_name!r} is neither a build task (slot<k>-..) nor a correction (fix<k>)")


def feeds(tasks) -> dict:
  """Task name -> the object the feeder puts at S for it (a build task's slot), None for corrections."""
  return {t.name: (placed_object(t.name) if t.name.startswith("slot") else None) for t in tasks}


def feed_position(scene: S.SceneConfig, k: int) -> list[float]:
  """Where the feeder puts object ``k`` for its task: resting on the table at S."""
  return [scene.source[0], scene.objects[k].half[1], scene.source[1]]


class BuildSite(SimRobot):
  """A ``SimRobot`` whose world persists from task to task (the structure is kept).

  The first ``reset`` lays the objects out as ``start``.  Every later one
  re-homes the crane above S with the magnet off and feeds the task's brick
  (``feeds``, one entry per task in order; None: no brick) to S, at rest and
  upright; every other object keeps its position, orientation and velocity
  from the end of the previous task.  The ``positions`` a mission passes
  (``Task.positions``: a perfectly built layout) are ignored.
  """

  def __init__(self, config, start, feeds):
    super().__init__(config)
    self.start = np.asarray(start, np.float64)
    self.feeds = list(feeds)
    self.resets = 0

  def reset(self, *, positions=None, background=None, yaw=None, look=None):
    import mujoco  # pylint: disable=g-import-not-at-top
    del positions
    k = self.feeds[self.resets] if self.resets < len(self.feeds) else None
    self.resets += 1
    before = self.state
    pos = self.start.copy() if before is None else self.world.object_poses(before)[:, :3].copy()
    if k is not None:
      pos[k] = feed_position(self.world.scene, k)
    obs = super().reset(positions=pos, background=background, yaw=yaw, look=look)
    if before is None:
      return obs
    sm, st = self.world.sm, self.state
    qpos, qvel = st.qpos.copy(), st.qvel.copy()
    for j in range(len(sm.object_qpos)):
      if j != k:
        q, v = sm.object_qpos[j], sm.object_qvel[j]
        qpos[q + 3:q + 7], qvel[v:v + 6] = before.qpos[q + 3:q + 7], before.qvel[v:v + 6]
    d = mujoco.MjData(sm.model)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos, st.mocap_pos, st.mocap_quat
    mujoco.mj_kinematics(sm.model, d)
    self._state = dataclasses.replace(st, qpos=qpos, qvel=qvel, geom_xpos=d.geom_xpos.copy(),
                                      geom_xmat=d.geom_xmat.reshape(-1, 3, 3).copy())
    self._obs = self._observe_state()
    return self._obs


# --- video ----------------------------------------------------------------------------------------

class _Film:
  """Mission events -> video frames (the model's view and a larger render), and per-task counts and checks."""

  def __init__(self, robot, title: str, n_tasks: int, scene: S.SceneConfig, record: bool = True):
    from sats_jax.assist import sim_robot as SR  # pylint: disable=g-import-not-at-top
    from sats_jax.world import camera as K  # pylint: disable=g-import-not-at-top
    self.robot, self.title, self.n_tasks, self.scene = robot, title, n_tasks, scene
    self.record = record
    # the jitted camera.render the robots share
    renderer = SR._renderer  # pylint: disable=protected-access
    self.render = renderer(robot.world.sm, K.CameraConfig(height=VIEW, width=VIEW))
    self.big = renderer(robot.world.sm, K.CameraConfig(height=2 * VIEW, width=2 * VIEW))
    self.texture = K.make_backgrounds()[K.background_index("a")]
    self.frames: list[np.ndarray] = []
    self.task, self.name = 0, ""
    self.counts: dict[str, np.ndarray] = {}
    self.at_task_end: dict[int, bool] = {}
    self.start_view = None

  def view(self, big: bool = False) -> np.ndarray:
    fn = self.big if big else self.render
    return np.asarray(fn(*self.robot.world.geom_poses(self.robot.state), np.float32(0.0), self.texture, None)["rgb"])

  def __call__(self, e: dict) -> None:
    kind = e["kind"]
    if kind == "task_start":
      self.task += 1
      self.name = e["task"]
      self.counts[self.name] = np.zeros((2, NUM_ACTIONS), np.int64)
      if self.start_view is None:
        self.start_view = self.view(big=True)
      self._frame(e["frame"], "start", "", (255, 255, 255))
    elif kind in ("manual", "autonomous"):
      self.counts[self.name][int(kind == "autonomous"), ACTIONS.index(e["action"])] += 1
      marker, colour = ("A", (80, 255, 80)) if kind == "autonomous" else ("M", (255, 255, 255))
      self._frame(e["frame"], f"step {e['step']}", f"{marker} {e['action']}", colour)
    elif kind == "task_done":
      k = placed_object(e["task"])
      poses = self.robot.world.object_poses(self.robot.state)
      check = placement(poses[k:k + 1, :3], np.asarray(self.scene.slots)[k:k + 1],
                        np.asarray(self.scene.objects[k].half)[None], poses[k:k + 1, 3:])
      self.at_task_end[k] = bool(check["ok"][0])

  def _frame(self, frame, what: str, big: str, colour) -> None:
    import cv2  # pylint: disable=g-import-not-at-top
    if not self.record:
      return
    small = cv2.resize(np.asarray(frame, np.uint8), (VIEW, VIEW), interpolation=cv2.INTER_NEAREST)
    body = np.concatenate([small, np.full((VIEW, 8, 3), 255, np.uint8), self.view()], axis=1)
    banner = np.zeros((40, body.shape[1], 3), np.uint8)
    cv2.putText(banner, f"{self.title} {self.task}/{self.n_tasks} {self.name} {what}", (6, 16),
                cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(banner, f"model view ({np.shape(frame)[1]}px) | render", (6, 34), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                (160, 160, 160), 1, cv2.LINE_AA)
    cv2.putText(banner, big, (body.shape[1] - 62, 34), cv2.FONT_HERSHEY_SIMPLEX, 0.8, colour, 2, cv2.LINE_AA)
    self.frames.append(np.concatenate([banner, body], axis=0))


def _caption(image: np.ndarray, text: str) -> np.ndarray:
  import cv2  # pylint: disable=g-import-not-at-top
  bar = np.full((28, image.shape[1], 3), 255, np.uint8)
  cv2.putText(bar, text, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
  return np.concatenate([bar, image], axis=0)


def write_mp4_atomic(path: Path, frames: list[np.ndarray], fps: int) -> None:
  """``demo.write_mp4`` to a temporary name beside ``path``, then renamed onto it (``fileio.replacing``)."""
  with fileio.replacing(path, suffix=".mp4") as tmp:
    demo.write_mp4(tmp, frames, fps)


# --- one mission ----------------------------------------------------------------------------------

def run_build(predictor, name: str, seed: int, operator: O.OperatorConfig, film: bool = True,
              log=print) -> tuple[dict, list, np.ndarray | None]:
  """Plays mission ``name`` (``MISSIONS``) once.

  Returns:
    (JSON-ready record, video frames, the start|final PNG); no frames and no
    PNG without ``film``.
  """
  from sats_jax.assist.assistant import Assistant  # pylint: disable=g-import-not-at-top
  dataset = MISSIONS[name]
  scene = S.make_scene(dataset)
  height, width = predictor.image_size
  if height != width:
    raise ValueError(f"the simulated camera renders square frames; the predictor wants {height}x{width}")
  if name == "pyramid_wrong_start":
    tasks = wrong_start_tasks(dataset, WRONG_START["built"], WRONG_START["misplaced"], seed)
  else:
    tasks = build_tasks(dataset, seed)
  fed = feeds(tasks)
  robot = BuildSite(SimRobotConfig(scene=dataset, image_size=height, background="a"), tasks[0].positions,
                    [fed[t.name] for t in tasks])
  assistant = Assistant([robot], predictor)
  recorder = _Film(robot, name, len(tasks), scene, record=film)
  t0 = time.perf_counter()
  result = M.run_mission(assistant, O.SimulatedOperator(operator, seed), [tasks], on_event=recorder)
  mission_s = time.perf_counter() - t0
  poses = robot.world.object_poses(robot.state)
  check = placement(poses[:, :3], scene.slots, [o.half for o in scene.objects], poses[:, 3:])
  out = result.to_dict()
  split = {}
  for label, names in (("correction_tasks", [t.name for t in tasks if fed[t.name] is None]),
                       ("build_tasks", [t.name for t in tasks if fed[t.name] is not None])):
    if names:
      counts = sum((recorder.counts[t] for t in names if t in recorder.counts), np.zeros((2, NUM_ACTIONS), np.int64))
      split[label] = {"tasks": len(names), "manual_commands": int(counts[0].sum()),
                      "autonomous_commands": int(counts[1].sum())}
  complete = bool(result.tasks_completed == len(tasks) and check["ok"].all())
  out.update({
      "mission": name, "dataset": dataset, "seed": seed, "tasks": [{"name": t.name, "plan": render.plan_text(t.letters, render.TIMES_SIGN)}
                                                                    for t in tasks],
      "n_tasks": len(tasks), "placed_correctly": check["share"],
      "placed_correctly_count": int(check["ok"].sum()), "bricks": len(scene.objects),
      "placed_correctly_at_task_end_count": int(sum(recorder.at_task_end.values())),
      "placed_by_tasks": len(recorder.at_task_end),
      "moved_after_placement": int(sum(v and not check["ok"][k] for k, v in recorder.at_task_end.items())),
      "settled_after_its_task": int(sum(not v and check["ok"][k] for k, v in recorder.at_task_end.items())),
      "completed": complete,
      "placement": {"error_mm": np.round(check["error"] * 1000, 2).tolist(),
                    "tilt_deg": np.round(check["tilt_deg"], 2).tolist(), "ok": check["ok"].tolist(),
                    "ok_at_task_end": [recorder.at_task_end.get(k) for k in range(len(scene.objects))]},
      "predict_calls": assistant.predict_calls, "mission_wall_s": mission_s, **split,
  })
  if name == "pyramid_wrong_start":
    out["wrong_start"] = {"built": WRONG_START["built"],
                          "misplaced": {str(k): list(v) for k, v in WRONG_START["misplaced"].items()}}
  log(f"{name} seed {seed}: CAR {out['car']:.3f} ({out['autonomous_commands']} autonomous of "
      f"{out['autonomous_commands'] + out['manual_commands']}), placed correctly {out['placed_correctly_count']}/"
      f"{out['bricks']}, tasks {out['tasks_completed']}/{len(tasks)}, completed {complete} ({mission_s:.0f} s)")
  if not film:
    return out, [], None
  final = recorder.view(big=True)
  png = np.concatenate([_caption(recorder.start_view, f"{name}: start"), np.full((2 * VIEW + 28, 8, 3), 255, np.uint8),
                        _caption(final, f"end: {out['placed_correctly_count']}/{out['bricks']} placed correctly")],
                       axis=1)
  return out, recorder.frames, png


def pool(builds: list[dict]) -> dict:
  """One mission's builds together: CAR of all their commands (overall, per action, per task kind), shares."""
  manual = np.array([[b["manual_per_action"][a] for a in ACTIONS] for b in builds]).sum(0)
  autonomous = np.array([[b["autonomous_per_action"][a] for a in ACTIONS] for b in builds]).sum(0)
  cars = [b["car"] for b in builds]
  out = {"builds": len(builds), "seeds": [b["seed"] for b in builds], "car": metrics.car(manual, autonomous),
         "car_per_action": metrics.car_per_action(manual, autonomous),
         "car_per_build": cars, "car_min": min(cars), "car_max": max(cars),
         "manual_commands": int(manual.sum()), "autonomous_commands": int(autonomous.sum()),
         "manual_per_action": dict(zip(ACTIONS, manual.tolist())),
         "autonomous_per_action": dict(zip(ACTIONS, autonomous.tolist())),
         "tasks_completed": sum(b["tasks_completed"] for b in builds), "tasks": sum(b["n_tasks"] for b in builds),
         "placed_correctly_count": sum(b["placed_correctly_count"] for b in builds),
         "bricks": sum(b["bricks"] for b in builds), "completed_builds": sum(b["completed"] for b in builds),
         "placed_correctly_at_task_end_count": sum(b["placed_correctly_at_task_end_count"] for b in builds),
         "placed_by_tasks": sum(b["placed_by_tasks"] for b in builds),
         "moved_after_placement": sum(b["moved_after_placement"] for b in builds),
         "settled_after_its_task": sum(b["settled_after_its_task"] for b in builds),
         "max_abs_error_mm_xyz": np.abs([b["placement"]["error_mm"] for b in builds]).max(axis=(0, 1)).tolist(),
         "wrong_autonomous": sum(b["wrong_autonomous"] for b in builds),
         "undo_commands": sum(b["undo_commands"] for b in builds)}
  out["placed_correctly"] = out["placed_correctly_count"] / out["bricks"]
  out["placed_correctly_at_task_end"] = out["placed_correctly_at_task_end_count"] / max(out["placed_by_tasks"], 1)
  out["completed"] = out["completed_builds"] == len(builds)
  for kind in ("correction_tasks", "build_tasks"):
    if kind in builds[0]:
      m = sum(b[kind]["manual_commands"] for b in builds)
      a = sum(b[kind]["autonomous_commands"] for b in builds)
      out[kind] = {"tasks": sum(b[kind]["tasks"] for b in builds), "manual_commands": m, "autonomous_commands": a,
                   "car": metrics.car(m, a)}
  return out


# --- the report -----------------------------------------------------------------------------------

def markdown(record: dict) -> str:
  runs = record["runs"]
  n = record["repeats"]
  lines = ["# Wall Builder and Pyramid Builder (paper IV-F, IV-G), simulated operator", "",
           f"Operator: {record['operator']['name']} (simulated; assumptions in builders.json). {n} builds of each "
           f"mission, seeds {record['seed']}..{record['seed'] + n - 1}; CAR and shares pool their commands and bricks. "
           f"Models: wb `{record['models']['wb']['checkpoint']}`, pb `{record['models']['pb']['checkpoint']}`.", "",
           "| mission | tasks done | CAR (ours) | CAR per build (min-max) | CAR (paper) | placed correctly (end of "
           "build) | placed correctly (end of its task) | builds completed |", "|---|---|---|---|---|---|---|---|"]
  for name, r in runs.items():
    paper = PAPER_CAR.get(name)
    lines.append(f"| {name} | {r['tasks_completed']}/{r['tasks']} | {common.fmt(r['car'])} | "
                 f"{common.fmt(r['car_min'])}-{common.fmt(r['car_max'])} | "
                 f"{common.fmt(paper, 4) if paper else 'n/a'} | {r['placed_correctly_count']}/{r['bricks']} "
                 f"({common.fmt(r['placed_correctly'])}) | {r['placed_correctly_at_task_end_count']}/"
                 f"{r['placed_by_tasks']} | {r['completed_builds']}/{r['builds']} |")
  lines += ["", "CAR per action (pooled):", "", "| mission | " + " | ".join(ACTIONS) + " |",
            "|---|" + "---|" * len(ACTIONS)]
  for name, r in runs.items():
    lines.append(f"| {name} | " + " | ".join(common.fmt(r["car_per_action"][a]) for a in ACTIONS) + " |")
  ws = runs.get("pyramid_wrong_start")
  if ws:
    c, b = ws["correction_tasks"], ws["build_tasks"]
    spec = record["wrong_start"]
    lines += ["", f"Wrong start: slots 0..{spec['built'] - 1} laid, with "
              + ", ".join(f"block {k} at (x, z) = ({v[0]:.3f}, {v[1]:.3f})" for k, v in spec["misplaced"].items())
              + f" instead of in its slot. CAR of the {c['tasks']} correction tasks {common.fmt(c['car'])} "
              f"({c['autonomous_commands']} of {c['autonomous_commands'] + c['manual_commands']} commands), of the "
              f"{b['tasks']} build tasks {common.fmt(b['car'])}."]
  moved = sum(r["moved_after_placement"] for r in runs.values())
  lines += ["", "Largest placement error of any brick at the end of a build, mm (X, Y, Z): " + "; ".join(
      f"{name} " + ", ".join(f"{v:.1f}" for v in r["max_abs_error_mm_xyz"]) for name, r in runs.items()) + "."]
  if moved:
    lines[-1] += (f" {moved} brick(s) were within tolerance when their task ended but not at the end of the build: "
                  "they moved while later bricks were built (resting bricks drift slowly in the simulated contacts; "
                  "no autonomous action was wrong)." if not any(r["wrong_autonomous"] for r in runs.values()) else
                  f" {moved} brick(s) were within tolerance when their task ended but not at the end of the build.")
  settled = sum(r["settled_after_its_task"] for r in runs.values())
  if settled:
    lines[-1] += (f" {settled} brick(s) were not yet at rest in their slot when their task ended (the check runs "
                  "right after the drop) and were by the end of the build.")
  tol = record["placement_rule"]
  lines += ["", "Assumptions:", "",
            "- The operator is simulated (`sats_jax/assist/operators.py`), not the paper's five volunteers: it "
            "follows its plan exactly, so with the `visual` operator an accepted suggestion runs only planned "
            "actions and placement can only fail through the physics. Wrong autonomous actions (all builds): "
            f"{sum(r['wrong_autonomous'] for r in runs.values())}.",
            "- One task per brick slot in build order; the structure persists from task to task "
            "(the robot's reset re-homes the crane and feeds the next brick to S from the pile, at no command "
            "cost, and leaves every other object as it was: `BuildSite`).",
            f"- Placed correctly: the centre within {tol['tolerance_of_half_size']} of the brick's half-size of its "
            f"slot along X, Y and Z, tilt under {tol['max_tilt_deg']} degrees, at the end of the build; "
            "completed: every task ended and every brick placed correctly.",
            "- Where the manual commands went (all builds): " + ", ".join(
                f"{a} {m} manual of {m + k}" for a, m, k in _manual_share(runs) if m) + ". Each task's window "
            "starts empty (a cold start: the model suggests from the task's first frame when it was trained with "
            "min_context 0); the operator accepts only a suggestion that agrees for >= 3 steps or for the exact "
            "rest of the plan, and a suggestion ends at its first drop (the assistant's stop_at_drop).",
            f"- Videos and PNGs: the first build of each mission (seed {record['seed']}).",
            f"- Wall time {record['wall_s']:.0f} s on {record['device_kind']}."]
  return "\n".join(lines)


def _manual_share(runs: dict):
  """(letter, manual, autonomous) summed over the missions."""
  for a in ACTIONS:
    yield (a, sum(r["manual_per_action"][a] for r in runs.values()),
           sum(r["autonomous_per_action"][a] for r in runs.values()))


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--checkpoint-wb", default=None,
                      help="a `sats train` workdir (or bundle) of a wb model (default: the bundled sats_jax/assets/wb)")
  parser.add_argument("--checkpoint-pb", default=None,
                      help="a `sats train` workdir (or bundle) of a pb model (default: the bundled sats_jax/assets/pb)")
  parser.add_argument("--seed", type=int, default=0, help="the first build's seed (build i: seed + i)")
  parser.add_argument("--repeats", type=positive_int, default=20, help="builds of each mission (quick: 1)")
  parser.add_argument("--operator", default="visual", choices=("visual", "text-only"))
  parser.add_argument("--quick", action="store_true", help="untrained tiny models, one build each (plumbing only)")
  parser.add_argument("--out-dir", default=None, help="default: experiments/results (quick: out/experiments)")
  args = parser.parse_args(argv)
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  if args.seed < 0:
    parser.error(f"--seed must be >= 0, got {args.seed}")
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  given = {"wb": args.checkpoint_wb, "pb": args.checkpoint_pb}
  for key, path in given.items():
    if path is None and not args.quick:
      shipped = bundle.bundled_for(key)
      if shipped is None:
        parser.error(f"--checkpoint-{key} is required (no bundled {key} model; or --quick)")
      given[key] = path = str(shipped)
    if path is not None and not Path(path).exists():
      parser.error(f"--checkpoint-{key} {path}: no such folder")
  repeats = 1 if args.quick else args.repeats
  t_start = time.perf_counter()
  operator = O.operator_config(args.operator)
  with tempfile.TemporaryDirectory() as scratch:
    models, predictors = {}, {}
    for key, path in given.items():
      untrained = path is None
      if untrained:
        print(f"!!! --quick without --checkpoint-{key}: an UNTRAINED tiny model; the numbers check the plumbing "
              "and mean nothing !!!", file=sys.stderr)
        path = str(common.untrained_checkpoint(Path(scratch) / "untrained"))
      try:
        predictors[key] = P.load_predictor(path)
      except (FileNotFoundError, ValueError) as err:
        parser.error(f"--checkpoint-{key} {path}: {err}")
      models[key] = common.model_record(path, untrained, predictors[key])
    runs, videos, pngs = {}, {}, {}
    for name, dataset in MISSIONS.items():
      builds = []
      for i in range(repeats):
        build, frames, png = run_build(predictors[dataset], name, args.seed + i, operator, film=(i == 0))
        builds.append(build)
        if i == 0:
          videos[name], pngs[name] = frames, png
      runs[name] = {**pool(builds), "per_build": builds}
      print(f"{name}: pooled CAR {runs[name]['car']:.3f} over {repeats} builds, placed correctly "
            f"{runs[name]['placed_correctly_count']}/{runs[name]['bricks']}, completed "
            f"{runs[name]['completed_builds']}/{repeats}")
  quick = args.quick or any(m["untrained"] for m in models.values())
  folder = Path(args.out_dir) if args.out_dir else (common.QUICK_RESULTS if quick else common.RESULTS)
  folder.mkdir(parents=True, exist_ok=True)
  media = {}
  for name in MISSIONS:
    write_mp4_atomic(folder / f"{NAME}_{name}.mp4", videos[name], FPS)
    fileio.write_png(folder / f"{NAME}_{name}.png", pngs[name])
    media[name] = {"mp4": f"{NAME}_{name}.mp4", "frames": len(videos[name]), "fps": FPS, "seed": args.seed,
                   "mp4_bytes": (folder / f"{NAME}_{name}.mp4").stat().st_size, "png": f"{NAME}_{name}.png"}
  record = {**common.header(quick), **E.operator_record(operator), "seed": args.seed, "repeats": repeats,
            "models": models,
            "car_wb": runs["wall"]["car"], "car_pb": runs["pyramid"]["car"],
            "car_pyramid_wrong_start": runs["pyramid_wrong_start"]["car"],
            "car_per_action": {n: r["car_per_action"] for n, r in runs.items()},
            "placed_correctly": {n: r["placed_correctly"] for n, r in runs.items()},
            "completed": {n: r["completed"] for n, r in runs.items()},
            "paper": {"car_wb": PAPER_CAR["wall"], "car_pb": PAPER_CAR["pyramid"],
                      "source": "paper IV-F, IV-G, V and Table 1: five volunteers"},
            "placement_rule": {"tolerance_of_half_size": TOLERANCE, "max_tilt_deg": MAX_TILT_DEG,
                               "when": "end of the build (also at the end of the task that placed each brick)"},
            "wrong_start": {"built": WRONG_START["built"],
                            "misplaced": {str(k): list(v) for k, v in WRONG_START["misplaced"].items()}},
            "slots": {d: [list(x) for x in S.make_scene(d).slots] for d in ("wb", "pb")},
            "halves": {d: [list(o.half) for o in S.make_scene(d).objects] for d in ("wb", "pb")},
            "runs": runs, "media": media, "wall_s": time.perf_counter() - t_start}
  common.write(NAME, record, markdown(record), quick, str(folder))
  return 0


if __name__ == "__main__":
  sys.exit(main())
