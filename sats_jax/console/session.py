"""One operator console session: the assistant, its robots, and what the operator has done.

A ``Session`` is the console's state on the server.  It lives as long as the
server, not as long as a browser: a browser that reconnects, or a second one,
sees the same robots, modes, suggestion lists and tally.  It is not thread
safe on purpose: the server calls it from one worker thread only, so commands
from several browsers and the autonomous steps are serialised there.

What it adds to the ``Assistant``:

* the protocol (``protocol.handle``) in front of it: a bad message changes
  nothing and is answered with an error;
* pacing of autonomous execution: an accepted suggestion runs one action per
  ``pace_s`` seconds of wall time (``tick``), so the operator can watch it and
  interrupt it between any two actions;
* attention: a robot under manual control that the operator is not driving
  (it finished its suggestion, or the operator turned to another robot) "needs
  attention"; the one that has waited longest is marked first (paper Fig. 10);
* tasks: a D that puts down the held object ends a task; the robot is then
  homed for the next one (``Assistant.reset``, as the missions do: the return
  to S is not part of the recorded sequences);
* the tally (manual and autonomous commands, CAR, tasks done, suggestions
  accepted, interruptions, time) and a short log;
* accepting: a row runs its first ``steps`` actions (the page sends its
  accept length n*, or nothing: to its drop), then control comes back and a
  fresh list follows; the log says it as ``ShownSuggestions.handover_text``
  ("accept #1 for 7 steps: P 0.93 that all 7 are yours");
* ``snapshot()``, the JSON state the page draws (``views`` makes the images);
  while an accepted suggestion runs, its list stays there (``executing``: the
  list, the accepted row, the rows as they were shown, the steps it runs) so
  the page can frame the row that is running;
* ``close()``: halts every autonomous execution and closes the robots;
* recording (``recorder``, a ``data.recording.TaskRecorder``): every task that
  ends with its drop is appended to a dataset, manual and accepted-suggestion
  steps marked as such; a task cut short (new task, shutdown) is not saved.
  A failed write is logged and the session goes on.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time
from typing import Callable, Sequence

import numpy as np

from sats_jax.actions import ACTIONS
from sats_jax.assist import metrics
from sats_jax.console import protocol as PR
from sats_jax.console import views
from sats_jax.data.recording import ends_task
from sats_jax.robot import interface as I

NEEDS_ATTENTION = "needs attention"


@dataclasses.dataclass
class _Robot:
  """The console's bookkeeping of one robot (the assistant keeps the rest)."""
  name: str
  link: str
  tasks_done: int = 0
  waiting_since: float | None = None   # when it started waiting for the operator (None: attended or busy)
  frame_key: int = 0                   # bumped when the frame changes
  frame_url: tuple[int, str | None] = (-1, None)
  list_id: int = -1                    # id of the shown suggestion list (-1: none)
  rows: list = dataclasses.field(default_factory=list)
  progress_total: int = 0              # actions of the accepted suggestion
  executing: dict | None = None        # the accepted list while it runs: {"list", "row", "rows"}
  next_due: float = 0.0                # when its next autonomous action may run
  error: str | None = None


@dataclasses.dataclass(frozen=True)
class Handled:
  """What ``Session.handle`` did with one message."""
  replies: tuple           # dicts for the sender
  changed: bool            # the state changed: send it to every browser
  wants_state: bool        # the sender asked for the whole state


class Session:
  """The console session on one ``Assistant`` (see the module docstring)."""

  def __init__(self, assistant, *, names: Sequence[str] | None = None, links: Sequence[str] | None = None,
               pace_s: float = 0.5, clock: Callable[[], float] = time.monotonic,
               log: Callable[[str], None] | None = None, log_lines: int = 40, recorder=None):
    """Wraps ``assistant`` (its robots are the session's robots).

    Args:
      assistant: an ``assist.assistant.Assistant``.
      names: display names of the robots (default ``robot 1``, ``robot 2``, ...).
      links: what each robot is (``simulated gm``, ``127.0.0.1:5005``), shown on the page.
      pace_s: wall seconds between two autonomous actions of one robot.
      clock: seconds, monotonic (tests pass a fake one).
      log: called with every log line (the CLI prints them), or None.
      log_lines: how many recent lines the snapshot carries.
      recorder: a ``data.recording.TaskRecorder`` that saves every finished task, or None.
    """
    n = assistant.num_robots
    if pace_s < 0:
      raise ValueError(f"pace_s must be >= 0, got {pace_s}")
    self.assistant = assistant
    self.pace_s = float(pace_s)
    self.clock = clock
    self._log_fn = log
    self._log = collections.deque(maxlen=log_lines)
    names = list(names) if names is not None else [f"robot {i + 1}" for i in range(n)]
    links = list(links) if links is not None else ["simulated"] * n
    if len(names) != n or len(links) != n:
      raise ValueError(f"{n} robots but {len(names)} names and {len(links)} links")
    self._robots = [_Robot(name, link) for name, link in zip(names, links)]
    self.selected = 0
    self.version = 0
    self.accepted = 0
    self.interrupts = 0
    self._next_list = 0
    self.started = None
    self.closed = False
    self.recorder = recorder

  @property
  def num_robots(self) -> int:
    return len(self._robots)

  # --- lifecycle ---------------------------------------------------------------------------

  def start(self) -> None:
    """Homes every robot for its first task and computes what can be suggested; idempotent."""
    if self.started is not None:
      return
    self.started = self.clock()
    for i in range(self.num_robots):
      self._guarded(i, lambda i=i: self._new_task(i, note="ready"))
      self._robots[i].waiting_since = None if i == self.selected else self.started
    self.refresh()
    self.version += 1

  def warm_up(self) -> float:
    """Compiles the model's forward pass and the decoder for this batch, so the first list comes at once.

    Returns:
      The seconds it took.
    """
    t0 = time.perf_counter()
    self.assistant.warm_up()
    return time.perf_counter() - t0

  def close(self) -> list[int]:
    """Halts every autonomous execution and closes the robots (idempotent).

    Returns:
      The robots whose autonomous execution was halted.
    """
    if self.closed:
      return []
    self.closed = True
    halted = []
    for i in range(self.num_robots):
      if self.assistant.mode(i) == PR.AUTONOMOUS:
        left = self.assistant.interrupt(i)
        halted.append(i)
        self._say(f"{self._robots[i].name}: halted by shutdown, {len(left)} actions not run")
      if self.recorder is not None and self.recorder.discard(i):
        self._say(f"{self._robots[i].name}: the unfinished task was not recorded")
      try:
        self.assistant.robots[i].close()
      except Exception as e:  # pylint: disable=broad-except
        self._say(f"{self._robots[i].name}: close failed: {e}")
    self.version += 1
    return halted

  # --- messages ----------------------------------------------------------------------------

  def view(self) -> PR.ConsoleState:
    """The state ``protocol.handle`` decides on."""
    robots = []
    for i, r in enumerate(self._robots):
      robots.append(PR.RobotView(mode=self.assistant.mode(i), dof=int(getattr(self.assistant.robots[i], "dof", 4)),
                                 list_id=r.list_id, valid_rows=tuple(row["row"] for row in r.rows)))
    return PR.ConsoleState(robots=tuple(robots), selected=self.selected)

  def handle(self, message) -> Handled:
    """Decides (``protocol.handle``) and carries out one client message.

    Returns:
      The ``Handled`` replies and flags.  Suggestions that the message made
      stale are recomputed by the next ``refresh``.
    """
    if self.closed:
      return Handled((PR.error_reply("the console is stopping"),), False, False)
    outcome = PR.handle(self.view(), message)
    if outcome.wants_state or any(reply["type"] == "error" for reply in outcome.replies):
      return Handled(outcome.replies, False, outcome.wants_state)
    changed = self._select(outcome.state.selected)
    replies = list(outcome.replies)
    for command in outcome.commands:
      error = self._execute(command)
      changed = True
      if error is not None:
        replies = [PR.error_reply(error, replies[0].get("id") if replies else None)]
    if changed:
      self.version += 1
    return Handled(tuple(replies), changed, outcome.wants_state)

  def _select(self, robot: int) -> bool:
    if robot == self.selected:
      attended = self._robots[robot].waiting_since is not None
      self._robots[robot].waiting_since = None
      return attended
    previous = self.selected
    if self.assistant.mode(previous) == PR.MANUAL and self._robots[previous].waiting_since is None:
      self._robots[previous].waiting_since = self.clock()      # left mid-task: it waits now
    self.selected = robot
    self._robots[robot].waiting_since = None
    return True

  def _execute(self, command) -> str | None:
    """Runs one protocol command; returns an error text (the session is unchanged then) or None."""
    i = command.robot
    r = self._robots[i]
    r.waiting_since = None
    if isinstance(command, PR.Act):
      return self._guarded(i, lambda: self._step(i, manual=command.action))
    if isinstance(command, PR.Accept):
      if command.list_id != r.list_id:
        return f"suggestion list {command.list_id} of {r.name} is no longer shown"
      shown = self.assistant.suggestions(i)
      try:
        queued = self.assistant.accept(i, command.row, command.steps)
      except ValueError as e:
        return str(e)
      row = next(row for row in r.rows if row["row"] == command.row)
      r.progress_total, r.next_due = len(queued), self.clock()
      r.executing = {"list": r.list_id, "row": command.row, "rows": r.rows, "steps": len(queued)}
      self.accepted += 1
      self._say(f"{r.name}: {views.handover(shown, command.row, len(queued))} (whole p={row['prob']:.2f}) "
                f"{''.join(ACTIONS[a] for a in queued)}: autonomous")
      return None
    if isinstance(command, PR.Interrupt):
      left = self.assistant.interrupt(i)
      self.interrupts += 1
      self._say(f"{r.name}: interrupted, {len(left)} actions not run; manual control")
      return None
    return self._guarded(i, lambda: self._new_task(i, note="new task"))

  # --- autonomous execution -------------------------------------------------------------------

  def due(self, now: float | None = None) -> list[int]:
    """The robots whose next autonomous action may run now."""
    if self.closed:
      return []
    now = self.clock() if now is None else now
    return [i for i, r in enumerate(self._robots)
            if self.assistant.mode(i) == PR.AUTONOMOUS and r.next_due <= now]

  def tick(self, now: float | None = None) -> bool:
    """Runs one autonomous action on every robot that is due; returns whether anything ran."""
    todo = self.due(now)
    for i in todo:
      r = self._robots[i]
      r.next_due = (self.clock() if now is None else now) + self.pace_s
      self._guarded(i, lambda i=i: self._step(i, manual=None))
    if todo:
      self.version += 1
    return bool(todo)

  def refresh(self) -> bool:
    """Computes the suggestion lists that steps made stale (one batched prediction); whether any changed."""
    if self.closed:
      return False
    missing = [i for i, r in enumerate(self._robots) if r.list_id < 0]
    if not missing:
      return False
    try:
      self.assistant.refresh()
    except Exception as e:  # pylint: disable=broad-except
      self._say(f"suggestions failed: {type(e).__name__}: {e}")
      return False
    changed = False
    for i in missing:
      shown = self.assistant.suggestions(i)
      if shown is None:
        continue
      r = self._robots[i]
      r.rows, r.list_id = views.suggestion_rows(shown), self._next_list
      self._next_list += 1
      changed = True
    if changed:
      self.version += 1
    return changed

  # --- steps ---------------------------------------------------------------------------------

  def _guarded(self, i: int, fn) -> str | None:
    """Runs ``fn``; a robot failure interrupts robot ``i`` and is returned as text."""
    try:
      fn()
    except (I.RobotError, ValueError, OSError) as e:
      r = self._robots[i]
      if self.assistant.mode(i) == PR.AUTONOMOUS:
        self.assistant.interrupt(i)
      r.error = f"{type(e).__name__}: {e}"
      r.waiting_since = self.clock()
      self._say(f"{r.name}: {r.error}")
      if self.recorder is not None and self.recorder.discard(i):   # the recording would miss a step
        self._say(f"{r.name}: the task in progress is not recorded (start a new task to record again)")
      return f"{r.name}: {r.error}"
    self._robots[i].error = None
    return None

  def _new_task(self, i: int, note: str) -> None:
    r = self._robots[i]
    obs = self.assistant.reset(i)
    if self.recorder is not None:
      self.recorder.start(i, obs.frame, self.assistant.segmentation(obs), getattr(obs, "frame_time", None))
    r.frame_key += 1
    r.list_id, r.rows, r.progress_total, r.executing = -1, [], 0, None
    self._say(f"{r.name}: {note} (homed, task {r.tasks_done + 1})")

  def _step(self, i: int, manual: int | None) -> None:
    """One manual command (``manual`` = the action) or the next autonomous action of robot ``i``."""
    r = self._robots[i]
    before = getattr(self.assistant.observation(i), "state", None)
    issued_at = None if self.recorder is None else self.recorder.clock()
    if manual is None:
      done = r.progress_total - len(self.assistant.queued(i)) + 1
      result = self.assistant.advance(i)
      self._say(f"{r.name}: autonomous {ACTIONS[result.action]} ({done}/{r.progress_total})"
                + (" no-op" if result.noop else ""))
      if self.assistant.mode(i) == PR.MANUAL:
        r.waiting_since = self.clock()                         # finished: the operator's turn
        self._say(f"{r.name}: suggestion done; needs attention")
    else:
      result = self.assistant.command(i, manual)
      self._say(f"{r.name}: manual {ACTIONS[manual]}" + (" no-op" if result.noop else "")
                + (" (clamped)" if result.clamped else ""))
    r.frame_key += 1
    r.list_id, r.rows = -1, []
    obs = result.observation
    if self.recorder is not None and self.recorder.recording(i):
      self.recorder.step(i, result.action, 1.0 if manual is not None else self.assistant.autonomous_tau,
                         PR.MANUAL if manual is not None else PR.AUTONOMOUS, obs.frame,
                         self.assistant.segmentation(obs), issued_at=issued_at,
                         frame_time=getattr(obs, "frame_time", None))
    after = getattr(obs, "state", None)
    if ends_task(result.action, result.noop, getattr(before, "held", False), getattr(after, "held", True)):
      r.tasks_done += 1
      self._say(f"{r.name}: task {r.tasks_done} done")
      self._record(i)
      self._new_task(i, note="next task")

  def _record(self, i: int) -> None:
    """Appends robot ``i``'s finished task to the recording (a failed write is logged, not raised)."""
    if self.recorder is None:
      return
    try:
      key = self.recorder.finish(i)
    except (OSError, ValueError) as e:
      self._say(f"{self._robots[i].name}: recording the task failed: {type(e).__name__}: {e}")
      return
    if key is not None:
      self._say(f"{self._robots[i].name}: recorded as {key[0]} {key[1]} in {self.recorder.root}")

  def _say(self, text: str) -> None:
    elapsed = 0.0 if self.started is None else self.clock() - self.started
    line = f"{elapsed:7.1f} s  {text}"
    self._log.append(line)
    if self._log_fn is not None:
      self._log_fn(line)

  # --- what the page draws ----------------------------------------------------------------------

  def attention(self) -> int | None:
    """The robot that has waited longest for the operator, or None."""
    waiting = [(r.waiting_since, i) for i, r in enumerate(self._robots)
               if r.waiting_since is not None and self.assistant.mode(i) == PR.MANUAL]
    return min(waiting)[1] if waiting else None

  def _frame_url(self, i: int) -> str | None:
    r = self._robots[i]
    if r.frame_url[0] != r.frame_key:
      obs = self.assistant.observation(i)
      frame = None if obs is None else obs.frame
      r.frame_url = (r.frame_key, None if frame is None else views.png_data_url(frame))
    return r.frame_url[1]

  def robot_mode(self, i: int) -> str:
    """``autonomous``, ``needs attention`` or ``manual``."""
    if self.assistant.mode(i) == PR.AUTONOMOUS:
      return PR.AUTONOMOUS
    return NEEDS_ATTENTION if self._robots[i].waiting_since is not None else PR.MANUAL

  def snapshot(self, now: float | None = None) -> dict:
    """The whole state as the page draws it (JSON-able)."""
    now = self.clock() if now is None else now
    needed = int(getattr(self.assistant, "min_context", self.assistant.context))
    first = self.attention()
    robots = []
    for i, r in enumerate(self._robots):
      steps = self.assistant.steps(i)
      left = self.assistant.queued(i)
      autonomous = self.assistant.mode(i) == PR.AUTONOMOUS
      manual, auto = self.assistant.counts(i)
      robots.append({
          "id": i, "name": r.name, "link": r.link, "mode": self.robot_mode(i), "control": self.assistant.mode(i),
          "attention": first == i, "frame": self._frame_url(i), "steps": steps,
          "observed": min(steps, needed), "needed": needed, "tasks_done": r.tasks_done, "error": r.error,
          "dof": int(getattr(self.assistant.robots[i], "dof", 4)),
          "progress": ({"done": r.progress_total - len(left), "total": r.progress_total,
                        "left": "".join(ACTIONS[a] for a in left)} if autonomous else None),
          "suggestions": {"list": r.list_id, "rows": r.rows} if r.list_id >= 0 else None,
          "executing": r.executing if autonomous else None,
          "computing": r.list_id < 0 and steps >= needed,
          "manual": int(manual.sum()), "autonomous": int(auto.sum()),
      })
    manual, auto = self.assistant.counts()
    car = metrics.car(manual, auto)
    return {
        "type": "state", "version": self.version, "selected": self.selected, "attention": first,
        "closed": self.closed, "robots": robots,
        "tally": {"manual": int(manual.sum()), "autonomous": int(auto.sum()),
                  "car": None if math.isnan(car) else car,
                  "tasks_done": sum(r.tasks_done for r in self._robots), "accepted": self.accepted,
                  "interrupts": self.interrupts,
                  "elapsed_s": 0.0 if self.started is None else now - self.started,
                  "per_action": {a: [int(m), int(x)] for a, m, x in zip(ACTIONS, manual, auto)}},
        "log": list(self._log),
        "keys": {"ArrowUp": "F", "ArrowDown": "B", "ArrowLeft": "L", "ArrowRight": "R",
                 "g": "G", "d": "D", "p": "P", "n": "N"},
    }

