"""The assistant: SATS in the teleoperation loop (paper Fig. 1 right, Fig. 9, section IV-D).

Every command to a robot goes through the ``Assistant``, so it sees every
(action, frame) pair of every robot:

1. Manual control (Fig. 9a).  ``command(i, action)`` executes an operator's
   action on robot ``i`` and records it in the robot's observation window
   (the last ``c`` pairs; ``frames[j]`` is the frame shown when ``actions[j]``
   was issued, the convention of ``sats_jax.data.windows``).
2. Suggestions (Fig. 9b).  Once the window holds the predictor's
   ``min_context`` pairs (``ready``; 0 for a model trained with cold-start
   windows: suggestions from the task's first frame on; 1 with warm-start
   windows, c for one trained on full windows only; a shorter window is padded
   as in training, ``predictor.pad_window``), and after every new step, the
   robot's suggestions are stale; ``refresh()`` recomputes the
   stale ones of ALL robots in one call of the assistant's inference object
   (``open_inference``: for a ``ModelPredictor`` ``streaming.StreamInference``,
   which encodes each frame once, on device; for any other ``Predictor``
   ``WindowInference``, one batched ``predict_and_decode`` on the windows; the
   batch is always the number of robots, so the jitted functions trace once).  With ``eager=True`` that happens
   after every step (always in the loop); otherwise on the first
   ``suggestions(i)`` after a step (the same result, computed later).
3. Choice (Fig. 9c).  ``accept(i, index)`` queues the suggestion's actions for
   autonomous execution.  A suggestion's executable actions are its actions up
   to and including its first D (a drop ends a task: every sequence type ends
   with its only D), or all ``L``; they stop before the first action the robot
   cannot do (P/N on 3 DoF).  ``steps`` keeps only the first ``steps``.
3b. Probabilities (beyond the paper).  With a ``calibration``
   (``assist.calibration``: fitted on training-seed missions, stored with the
   model) ``ShownSuggestions.probs`` is the calibrated probability that a
   row's executable actions are what the operator intends next, and
   ``prefix_probs`` that its first min(3, len) are; the decoder's numbers stay
   in ``probs_raw`` and ``prefix_probs_raw``.  Without one they are the raw
   numbers (``calibrated`` False).  With ``coverage`` (say 0.9) the list
   shows only the fewest rows whose set holds the intended sequence with
   that probability (the calibration's split-conformal threshold); ``k`` is
   the cap.
4. Autonomous execution (Fig. 9d).  ``advance(i)`` executes the next queued
   action (nominal tau) and keeps observing, as in manual control.  When the
   queue is empty, or on ``interrupt(i)``, or when the operator issues a
   ``command(i, ...)`` (taking over interrupts), control returns to the
   operator and fresh suggestions follow from the window.

``counts()`` tallies manual and autonomous commands per action letter (the
CAR's numerator and denominator, ``metrics.car``).  ``reset(i)`` starts a new
task on robot ``i``: the window restarts, because the model was trained on
windows inside one episode (the datasets do not record the return to S), so
the first ``min_context`` commands of every task are manual (none with
cold-start training, ``min_context = 0``: the first list of a task is
predicted from its first frame; only the first, the grip, with ``1``).

The assistant talks to robots only through ``Robot`` and to the model only
through ``Predictor``.  The current ACSS state needs the segmentation of the
last observed frame: from ``observation.seg`` when the robot has it
(``SimRobot``), else from ``segment_fn(frame)``.
"""

from __future__ import annotations

import collections
import dataclasses
from typing import Callable, Sequence

import jax
import numpy as np

from sats_jax import decode as dec
from sats_jax.actions import ACTION_INDEX, ACTIONS, NUM_ACTIONS
from sats_jax.assist import calibration as CAL
from sats_jax.assist import streaming
from sats_jax.assist.predictor import ModelPredictor, pad_window
from sats_jax.assist.rules import DISTINCT_STEPS, DROP, LIST_EPS, RULES  # noqa: F401 (the assistant's rules)

MANUAL, AUTONOMOUS = "manual", "autonomous"
TURNS = (ACTION_INDEX["P"], ACTION_INDEX["N"])


def predict_and_decode(predictor, frames, actions, segs, rules: dec.DecodeConfig = RULES):
  """The assistant's call: one batched prediction of B windows, then its decode (``Assistant.refresh``).

  Args:
    predictor: a ``predictor.Predictor``.
    frames: [B, c, H, W, 3] uint8 windows.
    actions: [B, c] int32.
    segs: [B, H, W] uint8, the segmentation of each window's last frame.
    rules: the decoder's options (default ``RULES``, the assistant's).

  Returns:
    ``(Suggestions`` with a leading [B]``, the Prediction)``.
  """
  prediction = predictor.predict(frames, actions, segs)
  return dec.decode_batch(prediction.transitions, prediction.init_states, rules), prediction


class WindowInference:
  """The assistant's predictions for B robots from any ``Predictor``: each robot's window, re-read.

  ``Assistant`` predicts through one inference object (``open_inference``): for a ``ModelPredictor``
  ``streaming.StreamInference``, each frame encoded once, else this one,
  which keeps each robot's last ``c`` (frame, action) pairs on the host and calls ``predict_and_decode`` on
  the padded windows (``pad_window``; a cold start: the current frame in every slot).  Both have
  ``reset(i)``, ``push(i, frame, action)`` and ``suggest(rows, frames, segs) -> (Suggestions,
  action_probs)`` with a leading axis of ``len(rows)`` (``StreamInference``'s docstring); the batch is
  padded to B robots, so the jitted functions trace once.
  """

  def __init__(self, predictor, robots: int, decode: dec.DecodeConfig = RULES):
    self.predictor, self.robots, self.decode = predictor, int(robots), decode
    context = int(predictor.context)
    self._frames = [collections.deque(maxlen=context) for _ in range(self.robots)]
    self._actions = [collections.deque(maxlen=context) for _ in range(self.robots)]

  def reset(self, i: int) -> None:
    self._frames[i].clear()
    self._actions[i].clear()

  def push(self, i: int, frame, action: int) -> None:
    self._frames[i].append(np.asarray(frame, np.uint8))
    self._actions[i].append(int(action))

  def suggest(self, rows, frames, segs):
    rows = [int(i) for i in rows]
    windows = [self._window(i, frame) for i, frame in zip(rows, frames)]
    windows += windows[:1] * (self.robots - len(rows))        # padding: a fixed batch (one trace)
    segs = list(segs) + list(segs[:1]) * (self.robots - len(rows))
    decoded, prediction = predict_and_decode(self.predictor, np.stack([w[0] for w in windows]),
                                             np.stack([w[1] for w in windows]),
                                             np.stack(segs).astype(np.uint8), self.decode)
    n = len(rows)
    return jax.tree.map(lambda x: x[:n], decoded), prediction.action_probs[:n]

  def warm_up(self) -> None:
    """Compiles the prediction and the decoder for this batch (on blank windows; nothing is kept)."""
    n, c, (h, w) = self.robots, self.predictor.context, self.predictor.image_size
    jax.block_until_ready(predict_and_decode(self.predictor, np.zeros((n, c, h, w, 3), np.uint8),
                                             np.zeros((n, c), np.int32), np.zeros((n, h, w), np.uint8),
                                             self.decode)[0])

  def _window(self, i: int, frame):
    if self._actions[i]:
      return pad_window(np.stack(self._frames[i]), list(self._actions[i]), self.predictor.context)
    return pad_window(None, [], self.predictor.context, first_frame=frame)


def open_inference(predictor, robots: int, decode: dec.DecodeConfig = RULES):
  """The object the assistant predicts through for ``robots`` robots: ``streaming.StreamInference`` on a
  ``ModelPredictor``'s network (each frame encoded once, on device), else ``WindowInference``."""
  if isinstance(predictor, ModelPredictor):
    return streaming.StreamInference(predictor.params, predictor.model_config, robots, decode,
                                     min_context=predictor.min_context)
  return WindowInference(predictor, robots, decode)


def steady_call(predictor, frames, actions, segs, decode: dec.DecodeConfig = RULES) -> Callable:
  """The assistant's call after a step, for timing: what ``Assistant.refresh`` runs for B robots.

  Opens the assistant's inference (``open_inference``) for B robots, pushes each robot's first
  n - 1 (frame, action) pairs, and returns ``call()``: every robot pushes its last pair again and
  the B robots' suggestions come back (``(Suggestions, action_probs)``, device arrays), the steady
  state of a task once ``c`` steps are in.

  Args:
    predictor: any ``Predictor``.
    frames: [B, n, H, W, 3] uint8, n >= 1.
    actions: [B, n] int.
    segs: [B, H, W] uint8, the segmentation of each robot's last frame.
    decode: the decoder's options (default the assistant's ``RULES``).
  """
  frames, actions = np.asarray(frames, np.uint8), np.asarray(actions, np.int32)
  if frames.ndim != 5 or actions.shape != frames.shape[:2] or frames.shape[1] < 1:
    raise ValueError(f"frames must be [B, n, H, W, 3] and actions [B, n] with n >= 1, got {frames.shape} "
                     f"and {actions.shape}")
  robots = frames.shape[0]
  inference = open_inference(predictor, robots, decode)
  for i in range(robots):
    for frame, action in zip(frames[i, :-1], actions[i, :-1]):
      inference.push(i, frame, int(action))
  rows = list(range(robots))

  def call():
    for i in rows:
      inference.push(i, frames[i, -1], int(actions[i, -1]))
    return inference.suggest(rows, frames[:, -1], segs)

  return call


@dataclasses.dataclass(frozen=True)
class ShownSuggestions:
  """One robot's suggestion list, as the operator sees it (host arrays)."""
  robot: int
  step: int                       # actions done in the robot's task when it was made
  actions: np.ndarray             # [k, L] int32 (-1 in invalid rows)
  probs: np.ndarray               # [k] shown p: calibrated (whole event) if ``calibrated``, else raw; descending
  valid: np.ndarray               # [k] bool
  images: np.ndarray              # [k, L, H, W] float32 predicted P(FG)
  waypoints: np.ndarray           # [k, L, 2] float32 (row, col)
  action_probs: np.ndarray        # [L, 8] float32 the network's per-step action distribution
  executable: tuple[np.ndarray, ...]  # per row: the actions accept() would run (empty if invalid)
  frame: np.ndarray               # [H, W, 3] uint8 the current frame (to draw them on)
  probs_raw: np.ndarray | None = None         # [k] float32 the decoder's whole-sequence probabilities
  prefix_probs: np.ndarray | None = None      # [k] float64 P(first min(3, len) actions), calibrated if ``calibrated``
  prefix_probs_raw: np.ndarray | None = None  # [k] float32 the decoder's prefix probabilities
  calibrated: bool = False                    # probs / prefix_probs went through the model's calibration map
  coverage: float | None = None               # the conformal level that cut the list (None: the top k)
  step_probs: np.ndarray | None = None        # [k, L] P(first m executable actions right), m = 1..L; calibrated
  #                                             if ``calibrated``; nonincreasing; 0 past the executable actions
  step_probs_raw: np.ndarray | None = None    # [k, L] the decoder's step_probs (0 past the executable actions)
  accept_steps: np.ndarray | None = None      # [k] int n*: the largest m with step_probs >= confidence (0: none)
  confidence: float | None = None             # theta of accept_steps

  def accept_prob(self, row: int) -> float:
    """P(first n* actions right) of ``row`` (its headline number), 0 when n* is 0."""
    n = int(self.accept_steps[row]) if self.accept_steps is not None else 0
    return float(self.step_probs[row, n - 1]) if n > 0 else 0.0

  def handover_text(self, row: int) -> str:
    """``accept #1 for 7 steps: P 0.93 that all 7 are yours`` (rank from 1), or why a row cannot be handed over."""
    n = int(self.accept_steps[row]) if self.accept_steps is not None else 0
    if n < 1:
      return f"#{row + 1}: no step reaches P {self.confidence:g}"
    word = "step" if n == 1 else "steps"
    what = "it is" if n == 1 else f"all {n} are"
    return f"accept #{row + 1} for {n} {word}: P {self.accept_prob(row):.2f} that {what} yours"

  def as_decoder_output(self) -> dec.Suggestions:
    """The rows as ``decode.Suggestions`` (for ``render_suggestions`` / ``suggestions_to_json``), shown p."""
    return dec.Suggestions(actions=self.actions, probs=self.probs, images=self.images,
                           waypoints=self.waypoints, valid=self.valid, prefix_probs=self.prefix_probs,
                           step_probs=self.step_probs)

  def letters(self, row: int) -> str:
    """The executable actions of ``row`` as letters, e.g. ``"RRRFFD"``."""
    return "".join(ACTIONS[a] for a in self.executable[row])


@dataclasses.dataclass(frozen=True)
class Event:
  """One executed command."""
  robot: int
  step: int             # index of the action in the robot's task
  action: int
  source: str           # MANUAL or AUTONOMOUS
  suggestion: int       # row of the accepted suggestion (-1 for manual)
  clamped: bool
  noop: bool


def executable_actions(actions: np.ndarray, dof: int = 4) -> np.ndarray:
  """The actions ``accept`` runs for one suggestion row.

  Args:
    actions: [L] int action indices (-1 marks an invalid row).
    dof: the robot's degrees of freedom (3: P and N cannot be executed).

  Returns:
    int32 [n]: the prefix up to and including the first D, cut before the
    first -1, and (3 DoF) before the first P or N.
  """
  out = []
  for a in np.asarray(actions).tolist():
    if a < 0 or (dof == 3 and a in TURNS):
      break
    out.append(int(a))
    if a == DROP:
      break
  return np.asarray(out, np.int32)


class _Slot:
  """One robot's runtime state on the host (it holds the robot, so it is not a pytree)."""

  def __init__(self, robot):
    self.robot = robot
    self.last_seg = None       # [H, W] labels of the frame of the last action
    self.obs = None            # the latest Observation
    self.steps = 0             # actions done in the current task
    self.mode = MANUAL
    self.queue: collections.deque = collections.deque()
    self.accepted = -1         # row of the suggestion being executed
    self.stale = True
    self.shown: ShownSuggestions | None = None
    self.manual = np.zeros(NUM_ACTIONS, np.int64)
    self.autonomous = np.zeros(NUM_ACTIONS, np.int64)


@dataclasses.dataclass(frozen=True)
class AssistConfig:
  """How the assistant suggests and executes: one frozen value (``Assistant(robots, predictor, config)``).

  Attributes:
    k: suggestions per list (the paper shows 5).
    eps: the decoder's fork threshold (default ``LIST_EPS``; paper: 0.1).
    beam_per_state: the decoder's beam per FG state (None: k).
    fork_at: where the decoder reads a branch's fork row (``decode.decode``):
      ``"segment"`` (default; beyond the paper: the mean row over the FG
      segment, robust when several objects are FG and the centroid falls
      between them) or ``"centroid"`` (the paper's rule).
    stop_at_drop: decode with ``stop_at=D`` (default; beyond the paper): a
      suggestion runs up to its first drop, so a branch ends there and is
      ranked by the probability of what it would run, not by that times the
      forks of the next task; False: the paper's ranking of whole L-step
      sequences (a drop then rarely makes the top 5 when the next task is
      uncertain).
    eager: recompute suggestions after every step (else lazily, on demand).
    autonomous_tau: seconds per autonomous action (the paper's tau = 1 s).
    coverage: show the fewest rows that hold the operator's next intended
      sequence with this probability (needs a calibration); None: all k.
    confidence: theta of each row's accept length n* (``ShownSuggestions.accept_steps``):
      the largest m whose shown P(first m actions right) >= theta.
  """
  k: int = 5
  eps: float = LIST_EPS
  beam_per_state: int | None = None
  fork_at: str = "segment"
  stop_at_drop: bool = True
  eager: bool = False
  autonomous_tau: float = 1.0
  coverage: float | None = None
  confidence: float = CAL.CONFIDENCE

  @classmethod
  def of(cls, config: "AssistConfig | None" = None, **options) -> "AssistConfig":
    """``config`` (default ``AssistConfig()``) with ``options`` replacing its fields; a ValueError names an
    unknown one."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(options) - names)
    if unknown:
      raise ValueError(f"unknown assistant option(s) {', '.join(unknown)}; AssistConfig has {', '.join(sorted(names))}")
    return dataclasses.replace(cls() if config is None else config, **options)

  def decode_config(self) -> dec.DecodeConfig:
    """The decoder's options of these lists (``RULES`` with k, eps, the beam, fork_at and stop_at)."""
    return dec.DecodeConfig.of(RULES, k=int(self.k), eps=float(self.eps), beam_per_state=self.beam_per_state,
                               fork_at=self.fork_at, stop_at=DROP if self.stop_at_drop else None)


class Assistant:
  """SATS for several robots at once (see the module docstring)."""

  def __init__(self, robots: Sequence, predictor, config: "AssistConfig | None" = None, *,
               segment_fn: Callable[[np.ndarray], np.ndarray] | None = None, calibration=None, **options):
    """Puts the assistant between an operator and ``robots``.

    Args:
      robots: the ``Robot`` implementations, one slot each (index = robot id).
      predictor: a ``predictor.Predictor``.
      config: how it suggests and executes (``AssistConfig``; default ``AssistConfig()``).
      segment_fn: frame [H, W, 3] -> labels [H, W], for robots whose
        observations carry no ``seg``.
      calibration: an ``assist.calibration.Calibration`` (or None: the raw
        probabilities are shown).
      **options: ``AssistConfig`` fields that replace ``config``'s (``k=3``, ``stop_at_drop=False``, ...).

    Raises:
      ValueError: no robot, a bad option, or ``coverage`` without a calibration.
    """
    self.config = config = AssistConfig.of(config, **options)
    if not robots:
      raise ValueError("the assistant needs at least one robot")
    self.robots = list(robots)
    self.predictor = predictor
    self.context = int(predictor.context)
    self.min_context = int(getattr(predictor, "min_context", self.context))
    self.horizon = int(predictor.horizon)
    self.k, self.eps, self.beam_per_state = int(config.k), float(config.eps), config.beam_per_state
    self.fork_at = config.fork_at
    self.stop_at_drop = bool(config.stop_at_drop)
    # The decoder's options, checked here rather than at the first list.
    self.decode_config = config.decode_config()
    self.confidence = CAL.check_confidence(config.confidence)
    self.eager = config.eager
    self.autonomous_tau = float(config.autonomous_tau)
    self.segment_fn = segment_fn
    self.calibration = calibration
    if calibration is not None:
      calibration.check_k(self.k)
    self.coverage = None if config.coverage is None else float(config.coverage)
    if self.coverage is not None:
      if calibration is None:
        raise ValueError("coverage needs a calibration (fit one with `sats evaluate calibration --fit`)")
      calibration.threshold(self.coverage)   # a level outside (0, 1) is refused here, not at the first list
    self._slots = [_Slot(r) for r in self.robots]
    self.inference = open_inference(predictor, len(self._slots), self.decode_config)
    self.events: list[Event] = []
    self.predict_calls = 0

  @property
  def num_robots(self) -> int:
    return len(self._slots)

  # --- commands ---------------------------------------------------------------------------

  def reset(self, i: int, **reset_kwargs):
    """Starts a new task on robot ``i``: homes it, empties its window, returns control.

    Args:
      i: robot id.
      **reset_kwargs: passed to the robot's ``reset`` (``SimRobot``: positions,
        background, yaw, look).

    Returns:
      The robot's first observation.
    """
    slot = self._slots[i]
    obs = slot.robot.reset(**reset_kwargs)
    self.inference.reset(i)
    slot.last_seg, slot.obs, slot.steps = None, obs, 0
    self._to_manual(slot)
    slot.stale, slot.shown = True, None
    return obs

  def command(self, i: int, action: int, tau: float = 1.0):
    """A manual command; it interrupts an autonomous execution of robot ``i`` first.

    Returns:
      The robot's ``StepResult``.
    """
    slot = self._slots[i]
    if slot.mode == AUTONOMOUS:
      self.interrupt(i)
    return self._execute(i, int(action), float(tau), MANUAL, -1)

  def accept(self, i: int, index: int, steps: int | None = None) -> np.ndarray:
    """Chooses row ``index`` of robot ``i``'s current suggestions for autonomous execution.

    Args:
      i: robot id.
      index: row of ``suggestions(i)`` (must be valid).
      steps: run only the first ``steps`` executable actions (the operator's
        planned stop), or None for all of them.

    Returns:
      int32 [n] the queued actions.

    Raises:
      ValueError: no current suggestions, an invalid row, or nothing to run.
    """
    slot = self._slots[i]
    if slot.stale or slot.shown is None:
      raise ValueError(f"robot {i} has no current suggestions: call suggestions({i}) after its last step")
    shown = slot.shown
    if not 0 <= index < len(shown.valid) or not shown.valid[index]:
      raise ValueError(f"suggestion {index} of robot {i} is not a valid row")
    queue = shown.executable[index]
    if steps is not None:
      if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
      queue = queue[:steps]
    if not len(queue):
      raise ValueError(f"suggestion {index} of robot {i} has no executable action")
    slot.mode, slot.queue, slot.accepted = AUTONOMOUS, collections.deque(int(a) for a in queue), int(index)
    return np.asarray(queue, np.int32)

  def advance(self, i: int):
    """Executes robot ``i``'s next queued action autonomously.

    Returns:
      The ``StepResult``.  After the last queued action the robot is back in
      manual mode.

    Raises:
      ValueError: robot ``i`` is not executing a suggestion.
    """
    slot = self._slots[i]
    if slot.mode != AUTONOMOUS or not slot.queue:
      raise ValueError(f"robot {i} is not executing a suggestion")
    action = slot.queue.popleft()
    result = self._execute(i, action, self.autonomous_tau, AUTONOMOUS, slot.accepted)
    if not slot.queue:
      self._to_manual(slot)
    return result

  def run_autonomous(self, i: int) -> list:
    """``advance(i)`` until robot ``i`` returns to manual control; the ``StepResult`` list."""
    out = []
    while self._slots[i].mode == AUTONOMOUS:
      out.append(self.advance(i))
    return out

  def interrupt(self, i: int) -> np.ndarray:
    """Stops robot ``i``'s autonomous execution; returns the actions left unexecuted (int32 [n])."""
    slot = self._slots[i]
    left = np.asarray(list(slot.queue), np.int32)
    self._to_manual(slot)
    return left

  # --- what the operator sees -----------------------------------------------------------------

  def mode(self, i: int) -> str:
    return self._slots[i].mode

  def queued(self, i: int) -> np.ndarray:
    """The actions robot ``i`` still has to execute autonomously (int32 [n])."""
    return np.asarray(list(self._slots[i].queue), np.int32)

  def steps(self, i: int) -> int:
    """Actions done in robot ``i``'s current task."""
    return self._slots[i].steps

  def observation(self, i: int):
    return self._slots[i].obs

  def window_full(self, i: int) -> bool:
    return self._slots[i].steps >= self.context

  def ready(self, i: int) -> bool:
    """Whether robot ``i`` has seen enough steps of its task for suggestions (the predictor's ``min_context``)."""
    slot = self._slots[i]
    return slot.obs is not None and slot.steps >= self.min_context

  def suggestions(self, i: int) -> ShownSuggestions | None:
    """Robot ``i``'s current suggestions (recomputed if stale), or None before ``min_context`` steps."""
    slot = self._slots[i]
    if not self.ready(i):
      return None
    if slot.stale:
      self.refresh()
    return slot.shown

  def refresh(self) -> list[int]:
    """Recomputes the stale suggestions of every ready robot (``ready``), in one batched call.

    Returns:
      The robot ids whose suggestions were recomputed.
    """
    todo = [i for i, s in enumerate(self._slots) if s.stale and self.ready(i)]
    if not todo:
      return []
    segs = [self._slots[i].last_seg if self._slots[i].steps else self._segmentation(self._slots[i].obs)
            for i in todo]
    decoded, action_probs = self.inference.suggest(todo, [self._slots[i].obs.frame for i in todo], segs)
    self.predict_calls += 1
    decoded, action_probs = jax.device_get((decoded, action_probs))
    for n, i in enumerate(todo):
      slot = self._slots[i]
      row = jax.tree.map(lambda x: np.asarray(x[n]), decoded)
      dof = int(getattr(slot.robot, "dof", 4))
      probs, prefix_probs, valid = CAL.shown_probabilities(self.calibration, row.probs, row.prefix_probs, row.valid,
                                                           self.coverage)
      executable = tuple(executable_actions(a, dof) if v else np.zeros(0, np.int32)
                         for a, v in zip(row.actions, valid))
      steps_raw = CAL.executable_steps(row.step_probs, executable)
      steps = CAL.shown_step_probs(self.calibration, steps_raw, valid)
      slot.shown = ShownSuggestions(
          robot=i, step=slot.steps, actions=row.actions, probs=probs, valid=valid, images=row.images,
          waypoints=row.waypoints, action_probs=np.asarray(action_probs[n]), executable=executable,
          frame=np.asarray(slot.obs.frame), probs_raw=row.probs, prefix_probs=prefix_probs,
          prefix_probs_raw=row.prefix_probs, calibrated=self.calibration is not None, coverage=self.coverage,
          step_probs=steps, step_probs_raw=steps_raw, accept_steps=CAL.accept_steps(steps, self.confidence),
          confidence=self.confidence)
      slot.stale = False
    return todo

  def counts(self, i: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(manual [8], autonomous [8]) int64 command counts per action, of robot ``i`` or of all."""
    slots = self._slots if i is None else [self._slots[i]]
    return (np.sum([s.manual for s in slots], axis=0), np.sum([s.autonomous for s in slots], axis=0))

  # --- internals --------------------------------------------------------------------------------

  def _to_manual(self, slot: _Slot) -> None:
    slot.mode, slot.queue, slot.accepted = MANUAL, collections.deque(), -1

  def warm_up(self) -> None:
    """Compiles the inference's programs for this batch, so the first list comes at once (no state changes)."""
    self.inference.warm_up()

  def segmentation(self, obs) -> np.ndarray:
    """[H, W] uint8 labels of an observation's frame: its ``seg``, else ``segment_fn(frame)``."""
    return self._segmentation(obs)

  def _segmentation(self, obs) -> np.ndarray:
    seg = getattr(obs, "seg", None)
    if seg is not None:
      return np.asarray(seg)
    if self.segment_fn is None:
      raise ValueError("the robot's observations carry no segmentation: pass segment_fn to the Assistant")
    return np.asarray(self.segment_fn(obs.frame))

  def _execute(self, i: int, action: int, tau: float, source: str, suggestion: int):
    slot = self._slots[i]
    if slot.obs is None:
      raise ValueError(f"robot {i} was never reset: call reset({i}) first")
    frame, seg = slot.obs.frame, self._segmentation(slot.obs)
    result = slot.robot.act(action, tau)
    self.inference.push(i, frame, action)
    slot.last_seg = seg
    slot.obs = result.observation
    (slot.manual if source == MANUAL else slot.autonomous)[action] += 1
    self.events.append(Event(i, slot.steps, action, source, suggestion, bool(result.clamped), bool(result.noop)))
    slot.steps += 1
    slot.stale, slot.shown = True, None
    if self.eager:
      self.refresh()
    return result
