"""The MuJoCo crane behind the emulator: the controller's ``Backend`` on the C world + camera.

With it, ``sats robot emulate --world mujoco`` answers FRAME with what the
simulated camera sees, and a crane driven over TCP moves real (simulated)
blocks, so the assistant can run a mission through the robot link exactly as
it would on the real crane.
"""

from __future__ import annotations

import jax
import numpy as np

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
