"""The MuJoCo crane behind a controller: the emulator's ``Backend``, and the camera of a board without one.

With ``WorldBackend``, ``sats robot emulate --world mujoco`` answers FRAME with
what the simulated camera sees, and a crane driven over TCP moves real
(simulated) blocks, so the assistant can run a mission through the robot link
exactly as it would on the real crane.

``WorldCamera`` is the other way round: the crane is a controller of its own
(the firmware on a board, or the board simulated), which has no camera, and the
MuJoCo world plays the host's camera looking at it.  Each action the board
completes is done in the world too, and the world's carriage must then stand
where the board reports it (its DONE and STATUS replies, counted from where
each stood after homing): the frames show the
board's poses, and a board that moved otherwise than the world stops the run.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from sats_jax.robot import interface as I
from sats_jax.world import camera as K
from sats_jax.world.c_world import CWorld


class WorldBackend:
  """``Backend`` for ``robot.emulator.Emulator``: one MuJoCo C world and its camera."""

  def __init__(self, scene: str = "gm", image_size: int = 64, yaw: float = 0.0, background: str = "a"):
    self.world = CWorld(scene)
    tables = K.geom_tables(self.world.sm)
    cam = K.CameraConfig(height=image_size, width=image_size)
    texture = K.make_backgrounds()[K.background_index(background)]
    self._render = jax.jit(lambda x, m: K.render(tables, x, m, cam, yaw, texture))
    self.state = self.world.reset()

  def _info(self, clamped: bool = False) -> dict:
    held = int(self.state.held) >= 0
    x, z, _, yaw = (float(v) for v in self.state.crane)
    return {"x": x, "z": z, "yaw": yaw, "magnet": held, "held": held, "clamped": clamped}

  def reset(self) -> dict:
    self.state = self.world.reset()
    return self._info()

  def step(self, action_index: int) -> dict:
    self.state, info = self.world.step(self.state, int(action_index), 1.0)
    return self._info(bool(info.clamped))

  def frame(self) -> np.ndarray:
    return np.asarray(jax.device_get(self._render(*self.world.geom_poses(self.state))["rgb"]))

  def segmentation(self) -> np.ndarray:
    """Ground truth labels of the current frame (for tests; the wire carries RGB only)."""
    return np.asarray(jax.device_get(self._render(*self.world.geom_poses(self.state))["seg"]))


class WorldCamera:
  """``interface.Robot``: a robot without a camera, seen through a ``WorldBackend``'s simulated camera.

  Args:
    robot: the robot that moves (e.g. ``client.CraneClient`` to a board, with
      ``fetch_frames=False``).
    backend: the world that follows it and renders the frames.
    tolerance_m: how far the world's carriage may stand from the pose the
      robot reports (x and z, metres) before ``RobotError``.
  """

  def __init__(self, robot, backend: WorldBackend, tolerance_m: float = 1e-3):
    self.robot, self.backend, self.tolerance_m = robot, backend, float(tolerance_m)
    self._origin = (0.0, 0.0)  # the world's carriage where the robot's reads zero (set by reset)

  @property
  def dof(self) -> int:
    return self.robot.dof

  def _seen(self, obs: I.Observation, what: str) -> I.Observation:
    x, z = (float(v) - o for v, o in zip(self.backend.state.crane[:2], self._origin))
    if abs(x - obs.state.x) > self.tolerance_m or abs(z - obs.state.z) > self.tolerance_m:
      raise I.RobotError(f"the robot reports x={obs.state.x:.3f} z={obs.state.z:.3f} m {what}, but the simulated "
                         f"camera's crane stands at x={x:.3f} z={z:.3f} m: the robot moved otherwise than the "
                         f"actions say (a limit or a stuck servo); home both and start again")
    return I.Observation(frame=self.backend.frame(), state=obs.state)

  def reset(self) -> I.Observation:
    obs = self.robot.reset()
    self.backend.reset()
    # The board homes to its own zero; the world's crane starts above the source S.
    self._origin = tuple(float(v) - b for v, b in zip(self.backend.state.crane[:2], (obs.state.x, obs.state.z)))
    return self._seen(obs, "after homing")

  def act(self, action: int, tau: float = 1.0) -> I.StepResult:
    step = self.robot.act(action, tau)
    self.backend.step(action)
    return dataclasses.replace(step, observation=self._seen(step.observation, "after the action"))

  def observe(self) -> I.Observation:
    return self._seen(self.robot.observe(), "in STATUS")

  def close(self) -> None:
    self.robot.close()
