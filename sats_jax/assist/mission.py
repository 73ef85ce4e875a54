"""Missions: one operator, one or more robots, the assistant between them, on a simulated clock.

``run_mission`` plays a mission to its end (every task of every robot) or to
a time limit, and returns a ``MissionResult``: commands per source and action
(the CAR), tasks completed (the operator throughput, OT, in a time window),
looks, acceptances, wrong autonomous actions and their undos.

The clock (seconds, simulated; the assumptions are the operator's, see
``operators``):

* The operator attends one robot at a time.  While that robot is under manual
  control it stays with it (paper Fig. 10: it drives robot 1 until SATS offers
  a usable suggestion); when the robot goes autonomous, or its mission is
  over, it moves to the robot that has waited longest for attention (ready
  the earliest), paying ``context_switch_s`` if that is another robot, or
  waits for one.
* On its robot, once suggestions exist, it looks at them (``perception_s``,
  which may overlap the motion of the command just issued), then either
  accepts one (a ``command_latency_s`` click; the robot runs the accepted
  actions, tau = ``assistant.autonomous_tau`` each, on its own) or issues the
  plan's next action (``command_latency_s``, then the robot moves for the
  plan's tau).
* A task starts when its robot is attended after the previous one ended: the
  robot is reset to S (the return to S costs no time: it is not part of the
  recorded sequences).  A task counts as completed at the end of its last action.

Robots are independent, so a robot's accepted actions are executed on it as
soon as they are accepted (the clock says when each ends); only the
operator's attention is shared.  The assistant still batches the suggestions
of all robots whose windows changed into one prediction call.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import numpy as np

from sats_jax.actions import ACTIONS, NUM_ACTIONS
from sats_jax.assist import metrics
from sats_jax.assist import operators as O
from sats_jax.assist.assistant import AUTONOMOUS

MAX_STEPS_PER_ACTION = 10  # a task gives up after 10x its planned length (a stuck plan)


@dataclasses.dataclass
class MissionResult:
  """What a mission did (counts over all robots)."""
  manual: np.ndarray                  # [8] int64 manual commands per action
  autonomous: np.ndarray              # [8] int64 autonomous commands per action
  wrong_autonomous: int = 0           # autonomous actions that were not the plan's
  undo_commands: int = 0              # manual commands that undid a wrong action
  tasks_completed: int = 0
  tasks_abandoned: int = 0
  tasks_per_robot: list = dataclasses.field(default_factory=list)
  looks: int = 0                      # suggestion lists the operator looked at
  accepted: int = 0                   # suggestions accepted
  accepted_probs: list = dataclasses.field(default_factory=list)
  sim_time_s: float = 0.0             # when the last counted event ended
  operator_busy_s: float = 0.0        # perceiving, reacting, switching
  time_limit_s: float | None = None

  @property
  def car(self) -> float:
    return metrics.car(self.manual, self.autonomous)

  def to_dict(self) -> dict:
    return {
        "car": self.car,
        "car_per_action": metrics.car_per_action(self.manual, self.autonomous),
        "manual_commands": int(self.manual.sum()),
        "autonomous_commands": int(self.autonomous.sum()),
        "manual_per_action": {a: int(n) for a, n in zip(ACTIONS, self.manual)},
        "autonomous_per_action": {a: int(n) for a, n in zip(ACTIONS, self.autonomous)},
        "wrong_autonomous": self.wrong_autonomous,
        "undo_commands": self.undo_commands,
        "tasks_completed": self.tasks_completed,
        "tasks_abandoned": self.tasks_abandoned,
        "tasks_per_robot": list(self.tasks_per_robot),
        "looks": self.looks,
        "accepted": self.accepted,
        "mean_accepted_prob": float(np.mean(self.accepted_probs)) if self.accepted_probs else None,
        "sim_time_s": float(self.sim_time_s),
        "operator_busy_s": float(self.operator_busy_s),
        "time_limit_s": self.time_limit_s,
    }


def _reset_kwargs(robot, task: O.Task) -> dict:
  """What ``reset`` takes for a task: the layout and look on a ``SimRobot``, nothing otherwise."""
  from sats_jax.assist.sim_robot import SimRobot, look_from_dict  # pylint: disable=g-import-not-at-top
  if not isinstance(robot, SimRobot):
    return {}
  look = None if task.look is None else look_from_dict(task.look)
  return {"positions": task.positions, "background": task.background, "yaw": task.yaw, "look": look}


def run_mission(assistant, operator, missions: Sequence[Sequence[O.Task]], *, time_limit_s: float | None = None,
                on_event: Callable[[dict], None] | None = None) -> MissionResult:
  """Plays ``missions`` (one task list per robot of ``assistant``) with ``operator``.

  Args:
    assistant: the ``Assistant`` (its robots run the tasks).
    operator: a ``SimulatedOperator`` or ``ScriptedOperator`` (``decide`` and ``config``).
    missions: per robot, its tasks in order.
    time_limit_s: stop at this simulated time (only tasks finished by then
      count); None plays every task.
    on_event: called with a dict for every task start and end, look,
      acceptance and command (for printing and video).

  Returns:
    The ``MissionResult``.
  """
  n = assistant.num_robots
  if len(missions) != n:
    raise ValueError(f"{n} robots but {len(missions)} missions")
  cfg = operator.config
  emit = on_event or (lambda event: None)
  intents = [O.Intent(tasks) for tasks in missions]
  ready = np.zeros(n)                # when each robot's current action ends
  issued = np.zeros(n)               # when its last action was issued (its suggestions exist from then)
  running = np.zeros(n, bool)        # executing accepted actions (until ``ready``)
  finished = np.zeros(n, bool)       # mission over
  active = np.zeros(n, bool)         # a task is under way
  task_steps = np.zeros(n, np.int64)
  result = MissionResult(manual=np.zeros(NUM_ACTIONS, np.int64), autonomous=np.zeros(NUM_ACTIONS, np.int64),
                         tasks_per_robot=[0] * n, time_limit_s=time_limit_s)
  limit = np.inf if time_limit_s is None else float(time_limit_s)
  clock, current = 0.0, None   # when the operator is free, and whom it attended last

  def executed(r: int, step, source: str, t_end: float, choice: int = -1, tau: float = 1.0) -> None:
    intent = intents[r]
    planned = intent.executed(step.action, step.noop)
    counted = t_end <= limit
    if counted:
      (result.autonomous if source == "autonomous" else result.manual)[step.action] += 1
      result.wrong_autonomous += int(source == "autonomous" and not planned)
      result.sim_time_s = max(result.sim_time_s, t_end)
    task_steps[r] += 1
    emit({"kind": source, "robot": r, "action": ACTIONS[step.action], "tau": tau, "time": t_end, "planned": planned,
          "suggestion": choice, "step": assistant.steps(r) - 1, "clamped": step.clamped, "noop": step.noop,
          "frame": step.observation.frame, "seg": getattr(step.observation, "seg", None)})
    if intent.task_done:
      active[r] = False
      if counted:
        result.tasks_completed += 1
        result.tasks_per_robot[r] += 1
      emit({"kind": "task_done", "robot": r, "time": t_end, "task": intent.task.name})

  while True:
    # Whom to attend: stay on a robot under manual control mid-task; else the one ready the earliest.
    if current is not None and active[current] and not running[current] and not finished[current]:
      r = current
    else:
      pending = [q for q in range(n) if not finished[q]]
      if not pending:
        break
      r = min(pending, key=lambda q: (ready[q], q))
    arrive = clock
    if current is not None and r != current:
      arrive += cfg.context_switch_s
      result.operator_busy_s += cfg.context_switch_s
    current, running[r] = r, False
    t = max(arrive, ready[r])
    if t >= limit:
      break

    if not active[r]:
      task = intents[r].start_next()
      if task is None:
        finished[r] = True
        clock = arrive
        continue
      assistant.reset(r, **_reset_kwargs(assistant.robots[r], task))
      active[r], task_steps[r], issued[r], ready[r] = True, 0, t, t
      emit({"kind": "task_start", "robot": r, "time": t, "task": task.name, "plan": task.letters,
            "frame": assistant.observation(r).frame})
      clock = t
      continue
    if task_steps[r] > MAX_STEPS_PER_ACTION * len(intents[r].task.actions):
      result.tasks_abandoned += 1
      active[r] = False
      emit({"kind": "task_abandoned", "robot": r, "time": t, "task": intents[r].task.name})
      clock = t
      continue

    shown = assistant.suggestions(r) if cfg.uses_suggestions else None
    choice = None
    if shown is not None:
      # The list exists from the last action's issue; the look may overlap that action's motion.
      t = max(ready[r], max(arrive, issued[r]) + cfg.perception_s)
      result.operator_busy_s += cfg.perception_s
      result.looks += 1
      choice = operator.decide(r, shown, intents[r])
      emit({"kind": "look", "robot": r, "time": t, "suggestions": shown, "choice": choice,
            "plan": intents[r].remaining, "task": intents[r].task})
    t += cfg.command_latency_s
    result.operator_busy_s += cfg.command_latency_s
    if choice is not None:
      queued = assistant.accept(r, choice.index, choice.steps)
      result.accepted += 1
      result.accepted_probs.append(float(shown.probs[choice.index]))
      emit({"kind": "accept", "robot": r, "time": t, "index": choice.index, "prob": float(shown.probs[choice.index]),
            "actions": "".join(ACTIONS[a] for a in queued), "agreement": choice.agreement, "suggestions": shown})
      t_end = t
      while assistant.mode(r) == AUTONOMOUS:
        step = assistant.advance(r)
        t_end += assistant.autonomous_tau
        executed(r, step, "autonomous", t_end, choice.index, assistant.autonomous_tau)
      issued[r], ready[r], running[r] = t_end - assistant.autonomous_tau, t_end, True
    else:
      action, tau, undo = intents[r].next_manual()
      step = assistant.command(r, action, tau)
      if t + tau <= limit:
        result.undo_commands += int(undo)
      issued[r], ready[r] = t, t + tau
      executed(r, step, "manual", t + tau, tau=tau)
    clock = t
  return result
