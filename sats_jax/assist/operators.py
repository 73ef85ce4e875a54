"""Simulated operators: what a person at the console would do, written down as assumptions.

These are NOT people.  The paper measured five volunteers (section IV-E); we
have none, so every number a simulated operator produces depends on the
assumptions below, which are parameters (``OperatorConfig``) with defaults
that are our guesses, not measurements.  Results that use them say
``"operators": "simulated"`` and carry the config.

The mission.  An operator has a mission: a list of tasks, each one sequence
instance of the dataset's sequence types (``mission_tasks``: types drawn
uniformly, fresh noisy instances from a seed that no training set uses).  Its
intended plan for a task is that instance's action sequence; it issues the
plan's next action manually, one tau at a time (the instance's noisy tau).

Looking and accepting (``choose``, the decision rule):

1. Once SATS shows suggestions, the operator looks at the list before every
   manual command (``perception_s`` per look).
2. A row agrees with the plan for ``n`` steps when its executable actions
   (``assistant.executable_actions``: up to its first D) and the plan's
   remaining actions share a prefix of length ``n``.
3. The operator accepts the row with the longest agreement among those with
   ``n >= min(match_steps, len(plan))``, the higher-ranked row on a tie; none
   qualifies: it issues the next command by hand.  ``match_steps`` = m = 3 by
   default: a suggestion is worth a click when it saves at least three
   commands or finishes the task.
4. It lets SATS run exactly the agreeing prefix (``steps = n``) and stops it
   there (an interrupt planned when it accepts: the operator saw where the
   suggestion leaves its plan).  A ``count_error_prob`` is the chance that it
   misjudges that point by one step (equally likely early or late; never
   below one step nor past the suggestion's last action): early
   leaves one planned action to do by hand; late lets one wrong action run,
   which it then undoes by hand with the inverse action (F<->B, L<->R,
   P<->N, G<->D), unless the wrong action was a no-op.

The two kinds of operator (paper IV-E-3):

* ``visual`` sees the suggestion images (the predicted object path with the
  action icons, Fig. 9): perception 0.8 s per look, no counting errors.
* ``text-only`` sees only the action letters ("RRRRRRRFFFFD"): perception
  2.5 s per look, and it miscounts where a run ends with probability 0.2.
  Both use the same rule on the actions; the images are not modelled beyond
  these two parameters (the simulated operator reads its own plan, not pixels).
* ``manual`` never looks at suggestions (the no-SATS baseline).
* ``trusting`` (beyond the paper) acts on the number alone (``trust``): each
  row says how many of its steps can be handed over, n*(theta), the largest
  m whose shown (calibrated, ``assist.calibration``) P(first m actions right)
  is at least ``trust_theta`` (theta).  It accepts the row with the largest
  n* of at least ``match_steps`` (or the whole row), the higher rank on a
  tie, and lets it run n* steps without checking them against its plan.  An
  action that was not the plan's is undone by hand afterwards (the mission's
  undo: the inverse action, a manual command), and while it corrects it does
  not accept.  Its timings are ``visual``'s.  It answers: how much can an
  operator hand over on the number alone?

Time (used by the throughput experiment, ``mission.run_mission``): a manual
command costs ``command_latency_s`` (0.3 s) of reaction before the robot moves
for tau; the look at the suggestions made after a command may overlap that
command's motion (they exist as soon as it is issued); accepting costs one
``command_latency_s`` click; switching attention to another robot costs
``context_switch_s`` (1.5 s).  Prediction time is not charged (the paper: 250
ms per prediction, under tau = 1 s).

``ScriptedOperator`` replays a fixed script of choices (tests).
"""

from __future__ import annotations

import collections
import dataclasses
from typing import Mapping, Sequence

import numpy as np

from sats_jax.actions import ACTION_INDEX, ACTIONS
from sats_jax.assist import calibration as CAL

INVERSE = {ACTION_INDEX[a]: ACTION_INDEX[b] for a, b in
           (("F", "B"), ("B", "F"), ("L", "R"), ("R", "L"), ("P", "N"), ("N", "P"), ("G", "D"), ("D", "G"))}
MISSION_SEED_OFFSET = 1_000_003  # missions never reuse a training dataset's instance seeds


@dataclasses.dataclass(frozen=True)
class OperatorConfig:
  """A simulated operator's assumptions (defaults are guesses, not measurements).

  Attributes:
    name: ``visual``, ``text-only``, ``manual`` or a custom label.
    uses_suggestions: False for the no-SATS baseline.
    sees_images: whether it sees the suggestion images (only a label here:
      the images act through ``perception_s`` and ``count_error_prob``).
    match_steps: m, the agreement a suggestion needs (or the whole rest of the plan).
    perception_s: seconds per look at a suggestion list.
    command_latency_s: reaction seconds before each manual command or click.
    context_switch_s: seconds to switch attention to another robot.
    count_error_prob: chance of stopping a suggestion one step early or late.
    trust_theta: None (the plan-checking rule, ``choose``) or theta of the
      ``trusting`` rule (``trust``): hand over the steps whose shown P(first m right) >= theta.
  """
  name: str = "visual"
  uses_suggestions: bool = True
  sees_images: bool = True
  match_steps: int = 3
  perception_s: float = 0.8
  command_latency_s: float = 0.3
  context_switch_s: float = 1.5
  count_error_prob: float = 0.0
  trust_theta: float | None = None

  def validate(self) -> "OperatorConfig":
    if self.match_steps < 1:
      raise ValueError(f"match_steps must be >= 1, got {self.match_steps}")
    for name in ("perception_s", "command_latency_s", "context_switch_s"):
      if getattr(self, name) < 0:
        raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
    if not 0.0 <= self.count_error_prob <= 1.0:
      raise ValueError(f"count_error_prob must be in [0, 1], got {self.count_error_prob}")
    if self.trust_theta is not None and not 0.0 <= self.trust_theta <= 1.0 + 1e-9:
      raise ValueError(f"theta must be in [0, 1], got {self.trust_theta}")
    return self


VISUAL = OperatorConfig()
TEXT_ONLY = OperatorConfig(name="text-only", sees_images=False, perception_s=2.5, count_error_prob=0.2)
MANUAL = OperatorConfig(name="manual", uses_suggestions=False, sees_images=False, perception_s=0.0)
TRUSTING = OperatorConfig(name="trusting", trust_theta=0.9)
OPERATORS = {"visual": VISUAL, "text-only": TEXT_ONLY, "manual": MANUAL, "trusting": TRUSTING}


def operator_config(name: str, **overrides) -> OperatorConfig:
  """The named operator (``visual``, ``text-only``, ``manual``, ``trusting``) with fields replaced."""
  if name not in OPERATORS:
    raise ValueError(f"unknown operator {name!r}; choose one of {', '.join(OPERATORS)}")
  return dataclasses.replace(OPERATORS[name], **overrides).validate()


# --- missions ------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Task:
  """One task of a mission: the operator's intended plan and the scene it starts from."""
  name: str                       # "<sequence type>/<instance>"
  actions: np.ndarray             # [T] int32 the plan
  tau: np.ndarray                 # [T] float32 seconds per manual command
  background: str
  yaw: float
  positions: np.ndarray | None = None   # [n_obj, 3] start layout (builders), None: the scene's
  look: dict | None = None              # the real stand-in's camera look

  @property
  def letters(self) -> str:
    return "".join(ACTIONS[a] for a in self.actions)


def mission_tasks(dataset: str, n: int, seed: int = 0, yaw: float | None = None,
                  background: str | None = None) -> list[Task]:
  """``n`` tasks: sequence types drawn uniformly, each a fresh noisy instance.

  Args:
    dataset: ``gm``, ``real``, ``wb`` or ``pb``.
    n: number of tasks.
    seed: the mission's seed (offset by ``MISSION_SEED_OFFSET``, so mission
      instances are not those of a dataset generated with a small seed).
    yaw: camera yaw for every task (default: the dataset's, 0).
    background: backdrop for every task, ``a``..``f`` (default: each sequence
      type's own); the tasks are otherwise those of the same seed without it.

  Returns:
    The tasks, in mission order.

  Raises:
    ValueError: no task asked for, or an unknown background.
  """
  from sats_jax.data import autopilot as AP  # pylint: disable=g-import-not-at-top
  from sats_jax.data import sequences as Q  # pylint: disable=g-import-not-at-top
  from sats_jax.world import camera as K  # pylint: disable=g-import-not-at-top
  if n < 1:
    raise ValueError(f"a mission needs at least one task, got {n}")
  if background is not None:
    K.background_index(background)
  types = Q.SEQUENCE_TYPES[dataset]
  per_type = -(-n // len(types))
  pool = AP.plan_instances(dataset, per_type, seed=MISSION_SEED_OFFSET + seed)
  rng = np.random.default_rng([seed, n])
  by_type: dict[str, list] = collections.defaultdict(list)
  for inst in pool:
    by_type[inst.sequence_type].append(inst)
  names = [t.name for t in types]
  chosen, used = [], collections.Counter()
  for _ in range(n):
    free = [t for t in names if used[t] < len(by_type[t])]
    t = free[int(rng.integers(len(free)))]
    chosen.append(by_type[t][used[t]])
    used[t] += 1
  return [Task(name=inst.key, actions=np.asarray(inst.actions, np.int32), tau=np.asarray(inst.tau, np.float32),
               background=inst.background if background is None else background,
               yaw=float(inst.yaw if yaw is None else yaw), positions=inst.positions,
               look=inst.look) for inst in chosen]


class Intent:
  """One robot's side of the operator's mind: the tasks and what is left of the current plan."""

  def __init__(self, tasks: Sequence[Task]):
    self.tasks = list(tasks)
    self.task_index = -1
    self.plan: collections.deque = collections.deque()   # action indices still to do
    self.taus: collections.deque = collections.deque()   # seconds of each, for manual commands
    self.undos: collections.deque = collections.deque()  # whether each is an undo of a wrong action
    self.completed = 0

  @property
  def task(self) -> Task | None:
    return self.tasks[self.task_index] if 0 <= self.task_index < len(self.tasks) else None

  @property
  def remaining(self) -> np.ndarray:
    return np.asarray(list(self.plan), np.int32)

  @property
  def task_done(self) -> bool:
    return not self.plan

  @property
  def correcting(self) -> bool:
    """Whether the plan's next action undoes a wrong one."""
    return bool(self.undos) and bool(self.undos[0])

  def start_next(self) -> Task | None:
    """Moves to the next task; None when the mission is over."""
    self.task_index += 1
    task = self.task
    if task is not None:
      self.plan = collections.deque(int(a) for a in task.actions)
      self.taus = collections.deque(float(t) for t in task.tau)
      self.undos = collections.deque(False for _ in task.actions)
    return task

  def next_manual(self) -> tuple[int, float, bool]:
    """The plan's next action, its tau, and whether it undoes a wrong action."""
    return self.plan[0], self.taus[0], self.undos[0]

  def executed(self, action: int, noop: bool = False) -> bool:
    """Updates the plan after ``action`` ran; returns whether it was the planned one.

    A planned action is crossed off (the task is complete when the plan is
    empty).  Any other action that did something is undone next, by its
    inverse at nominal tau.
    """
    if self.plan and action == self.plan[0]:
      self.plan.popleft()
      self.taus.popleft()
      self.undos.popleft()
      if not self.plan:
        self.completed += 1
      return True
    if not noop:
      self.plan.appendleft(INVERSE[int(action)])
      self.taus.appendleft(1.0)
      self.undos.appendleft(True)
    return False


# --- the decision rule -------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Choice:
  """An accepted suggestion: its row and how many of its actions to run."""
  index: int
  steps: int
  agreement: int


def agreement(executable, plan) -> int:
  """Length of the common prefix of a suggestion's executable actions and the plan."""
  executable, plan = np.asarray(executable).reshape(-1), np.asarray(plan).reshape(-1)
  n = min(len(executable), len(plan))
  differ = np.flatnonzero(executable[:n] != plan[:n])
  return int(differ[0]) if differ.size else n


def choose(executable: Sequence[np.ndarray], valid, plan, config: OperatorConfig,
           rng: np.random.Generator | None = None) -> Choice | None:
  """The decision rule of the module docstring (steps 2-4).

  Args:
    executable: per row (best first), the actions accepting it would run.
    valid: [k] bool rows to consider.
    plan: the remaining planned actions.
    config: the operator.
    rng: draws the counting error (needed when ``count_error_prob > 0``).

  Returns:
    The ``Choice``, or None to go on manually.
  """
  plan = np.asarray(plan).reshape(-1)
  if not len(plan):
    return None
  need = min(config.match_steps, len(plan))
  best = None
  for row, (ex, ok) in enumerate(zip(executable, np.asarray(valid, bool))):
    if not ok:
      continue
    n = agreement(ex, plan)
    if n >= need and (best is None or n > best.agreement):
      best = Choice(row, n, n)
  if best is None:
    return None
  steps = best.agreement
  if config.count_error_prob > 0 and rng is not None and rng.uniform() < config.count_error_prob:
    steps += 1 if rng.uniform() < 0.5 else -1
  steps = int(np.clip(steps, 1, len(executable[best.index])))
  return dataclasses.replace(best, steps=steps)


def trust(executable: Sequence[np.ndarray], accept_steps, valid, plan, match_steps: int,
          correcting: bool = False) -> Choice | None:
  """The ``trusting`` rule: the row with the longest accept length n*, run for n* steps unchecked.

  Args:
    executable: per row (best first), the actions accepting it would run.
    accept_steps: [k] each row's n*(theta) (``ShownSuggestions.accept_steps``: the largest m whose shown
      P(first m right) >= theta).
    valid: [k] bool rows to consider.
    plan: the remaining planned actions (only to record the agreement; not checked).
    match_steps: the hand-over a click must buy: n* >= match_steps, or n* covers the whole row.
    correcting: the operator is undoing a wrong action by hand (it accepts nothing then).

  Returns:
    The ``Choice`` (the largest n*, the higher-ranked row on a tie), or None to go on manually.
  """
  plan = np.asarray(plan).reshape(-1)
  if correcting or not len(plan):
    return None
  best = None
  for row, (ex, ok) in enumerate(zip(executable, np.asarray(valid, bool))):
    n = int(np.asarray(accept_steps)[row])
    if not ok or n < 1 or not (n >= match_steps or n >= len(ex)):
      continue
    if best is None or n > best.steps:
      best = Choice(row, n, agreement(np.asarray(ex)[:n], plan))
  return best


class SimulatedOperator:
  """An operator that follows ``choose`` (or ``trust``) with its config (and its own random stream)."""

  def __init__(self, config: OperatorConfig = VISUAL, seed: int = 0):
    self.config = config.validate()
    self.rng = np.random.default_rng([seed, 7])

  def decide(self, robot: int, shown, intent: Intent) -> Choice | None:
    """A choice among robot ``robot``'s shown suggestions (or None: manual)."""
    del robot
    if shown is None or not self.config.uses_suggestions:
      return None
    if self.config.trust_theta is not None:
      accept = shown.accept_steps
      if shown.confidence != self.config.trust_theta:   # the list's n* was made for another theta
        accept = CAL.accept_steps(shown.step_probs, self.config.trust_theta)
      return trust(shown.executable, accept, shown.valid, intent.remaining, self.config.match_steps,
                   intent.correcting)
    return choose(shown.executable, shown.valid, intent.remaining, self.config, self.rng)


class ScriptedOperator:
  """Replays a script: at (robot, step) accept (row, steps); otherwise the plan's next action by hand.

  ``script`` maps ``(robot, task_step)`` (or just ``task_step`` for robot 0)
  to ``(row, steps)``; ``steps`` None runs the whole suggestion.  Times come
  from ``config`` as for a simulated operator.
  """

  def __init__(self, script: Mapping, config: OperatorConfig = VISUAL):
    self.config = config.validate()
    self.script = {(k if isinstance(k, tuple) else (0, k)): v for k, v in script.items()}

  def decide(self, robot: int, shown, intent: Intent) -> Choice | None:
    if shown is None:
      return None
    entry = self.script.get((robot, shown.step))
    if entry is None:
      return None
    row, steps = entry
    ex = shown.executable[row]
    n = agreement(ex, intent.remaining)
    return Choice(row, len(ex) if steps is None else int(steps), n)
