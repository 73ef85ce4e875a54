"""The robot interface: the few calls through which the assistant drives a crane.

The simulated crane (world code), the TCP client to the emulator and the TCP
client to the real crane all implement ``Robot``, so SATS runs each of them
through the same calls::

    obs = robot.reset()                 # home, magnet off
    step = robot.act(ACTION_INDEX["R"])  # one action of tau seconds
    step.observation.frame               # [H, W, 3] uint8, or None (no camera)
    step.clamped, step.noop              # what the action did
    robot.close()

``Robot`` is a structural ``typing.Protocol``: an implementation needs the
methods, not an import of this module (world code sits upstream of the robot
package and must not import it).  Units are the simulated crane's: metres for
the carriage and hoist, degrees for the gripper.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np


class RobotError(Exception):
  """Base of every error a robot raises (the TCP client's are in ``errors.py``)."""


class UnsupportedActionError(RobotError):
  """The robot cannot do this action (P/N on a 3-DoF crane)."""


@dataclasses.dataclass(frozen=True)
class CraneState:
  """Where the crane is.

  Attributes:
    x: carriage position along the rails, metres in [-0.45, 0.45]; R is +x.
    z: carriage position across, metres in [-0.30, 0.30]; B (toward the
      camera) is +z.
    hoist: how far the magnet is lowered, metres (0 = raised).
    yaw: gripper turn, degrees in [-180, 180] (always 0 on 3-DoF).
    magnet: whether the electromagnet is on.
    held: whether an object hangs on the magnet (a controller without a
      sensor reports ``magnet``).
  """
  x: float
  z: float
  hoist: float
  yaw: float
  magnet: bool
  held: bool


@dataclasses.dataclass(frozen=True)
class Observation:
  """What the robot sees and knows after an action.

  Attributes:
    frame: [H, W, 3] uint8 camera image, or None when the robot has no camera.
    state: the crane's positions, magnet and held flags.
  """
  frame: np.ndarray | None
  state: CraneState


@dataclasses.dataclass(frozen=True)
class StepResult:
  """The outcome of one ``act``.

  Attributes:
    observation: the observation after the action.
    action: index into ``actions.ACTIONS`` of the action done.
    clamped: the move or turn hit a rail end or limit.
    noop: nothing changed (e.g. at a rail end, G while holding).
    info: robot-specific details (the TCP client: ``seq``, ``reply``).
  """
  observation: Observation
  action: int
  clamped: bool
  noop: bool
  info: Mapping[str, Any] = dataclasses.field(default_factory=dict)

  @property
  def frame(self) -> np.ndarray | None:
    """Shorthand for ``observation.frame``."""
    return self.observation.frame


@runtime_checkable
class Robot(Protocol):
  """A crane the assistant can drive.

  Attributes:
    dof: 3 (x, z, hoist: P/N unsupported) or 4 (with the gripper turn).
  """
  dof: int

  def reset(self) -> Observation:
    """Homes the crane (magnet off) and returns the first observation."""
    ...

  def act(self, action: int, tau: float = 1.0) -> StepResult:
    """Does one action over ``tau`` seconds and returns when it has finished.

    Args:
      action: index into ``actions.ACTIONS`` (G F B L R D P N).
      tau: the action's duration in seconds (nominal 1.0).

    Returns:
      The ``StepResult``.

    Raises:
      ValueError: for an action index or tau out of range.
      UnsupportedActionError: for P/N on a 3-DoF robot.
      RobotError: when the robot fails (subclasses say how).
    """
    ...

  def observe(self) -> Observation:
    """The current observation, without moving."""
    ...

  def close(self) -> None:
    """Releases the robot (sockets, renderers); idempotent."""
    ...
