"""``SimRobot``: the ``Robot`` interface on the MuJoCo C crane world and the ray-cast camera (CPU).

The assistant drives robots only through ``sats_jax.robot.interface.Robot``;
this is the simulated crane behind that interface, so a mission on it runs the
same assistant code as one on the emulator or the real crane.  It adds what
only a simulator knows: every observation is a ``SimObservation`` that also
carries the ground-truth segmentation (``seg``, BG=0 RA=1 FG=2), which the
assistant needs for the current ACSS state (the paper uses the synthetic
environment's GT segmentations, section III-E).

Options: the scene (``gm``, ``real``, ``wb``, ``pb``), the image size, the
camera yaw, the backdrop (``a``..``f``), the real stand-in's camera look, and
the object layout; ``reset`` may change the look and layout per task (a
wall-builder task starts from the half-built wall).  Frames are rendered with
the same ``camera.render`` as the datasets, jitted once per robot.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from sats_jax import actions as A
from sats_jax.robot import interface as I
from sats_jax.world import camera as K
from sats_jax.world import make_world
from sats_jax.world import scene as S

TAU_RANGE = (0.5, 1.1)  # seconds: the physics budget of one action (world.crane)


@dataclasses.dataclass(frozen=True)
class SimObservation(I.Observation):
  """An ``Observation`` with the simulator's ground truth.

  Attributes:
    seg: [H, W] uint8 segmentation labels of ``frame`` (BG=0, RA=1, FG=2).
  """
  seg: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class SimRobotConfig:
  """Static options of a ``SimRobot``.

  Attributes:
    scene: scene name (``gm``, ``real``, ``wb``, ``pb``).
    image_size: frames are ``image_size x image_size``.
    yaw: camera yaw, degrees (training views: 0, 10, 20).
    background: backdrop name, ``a``/``b`` (training) or ``c``..``f`` (unseen).
  """
  scene: str = "gm"
  image_size: int = 32
  yaw: float = 0.0
  background: str = "a"


def look_from_dict(look: dict) -> K.Look:
  """The real stand-in's camera look from its JSON form (``autopilot.Instance.look``)."""
  return K.Look(fov_scale=np.float32(look["fov_scale"]), distance_scale=np.float32(look["distance_scale"]),
                elevation_offset=np.float32(look["elevation_offset"]),
                target_offset=np.asarray(look["target_offset"], np.float32), clutter=np.float32(1.0),
                time=np.float32(0.0), shadows=True)


_RENDERERS: dict = {}


def _renderer(sm, cam: K.CameraConfig):
  """The jitted ``camera.render`` of a compiled scene and camera, shared by all robots (one compile)."""
  key = (sm.scene, cam)
  if key not in _RENDERERS:
    tables = K.geom_tables(sm)
    _RENDERERS[key] = jax.jit(lambda xpos, xmat, yaw, texture, look: K.render(tables, xpos, xmat, cam, yaw, texture, look))
  return _RENDERERS[key]


class SimRobot:
  """A simulated crane that implements ``Robot`` (reset / act / observe / close).

  Attributes:
    dof: 4 on scenes with the gripper turn, else 3 (P/N raise
      ``UnsupportedActionError``).
    config: the ``SimRobotConfig``.
  """

  def __init__(self, config: SimRobotConfig = SimRobotConfig(), world=None):
    """Builds the world and the renderer.

    Args:
      config: scene, image size, yaw, background.
      world: an existing ``CWorld`` of ``config.scene`` to share (worlds are
        stateless between calls: the state lives here), or None.

    Raises:
      ValueError: an unknown scene or background, or an image size below 8.
    """
    if config.image_size < 8:
      raise ValueError(f"image_size must be at least 8, got {config.image_size}")
    K.background_index(config.background)
    self.config = config
    self.world = world if world is not None else make_world(config.scene, "cpu")
    self.dof = self.world.scene.dof
    self._cam = K.CameraConfig(height=config.image_size, width=config.image_size)
    self._textures = K.make_backgrounds()
    self._render = _renderer(self.world.sm, self._cam)
    self._yaw = float(config.yaw)
    self._background = config.background
    self._look = None
    self._positions = None
    self._clock = 0.0
    self._state = None
    self._obs: SimObservation | None = None
    self._closed = False

  # --- the Robot protocol ---------------------------------------------------------------

  def reset(self, *, positions=None, background: str | None = None, yaw: float | None = None,
            look: K.Look | None = None) -> SimObservation:
    """Homes the crane above S, magnet off; optionally a new layout and look for the next task.

    Args:
      positions: [n_obj, 3] object positions (e.g. ``Instance.positions`` of
        a builder task), or None for the scene's layout.
      background: a new backdrop name, or None to keep the current one.
      yaw: a new camera yaw in degrees, or None to keep it.
      look: the real stand-in's camera look (``autopilot.look_of``), or None
        for the synthetic look.

    Returns:
      The first ``SimObservation``.
    """
    self._check_open()
    if background is not None:
      K.background_index(background)
      self._background = background
    if yaw is not None:
      self._yaw = float(yaw)
    self._look = look
    self._positions = None if positions is None else np.asarray(positions, np.float64)
    self._clock = 0.0
    self._state = self.world.reset(None, self._positions)
    self._obs = self._observe_state()
    return self._obs

  def act(self, action: int, tau: float = 1.0) -> I.StepResult:
    """Does one action over ``tau`` seconds of simulated time.

    Raises:
      ValueError: an action index outside 0..7 or tau outside [0.5, 1.1] s.
      UnsupportedActionError: P or N on a 3-DoF scene.
      RobotError: the robot was closed or never reset.
    """
    self._check_open()
    if self._state is None:
      raise I.RobotError("SimRobot.act before reset(): call reset() first")
    if isinstance(action, bool) or not isinstance(action, (int, np.integer)) or not 0 <= int(action) < A.NUM_ACTIONS:
      raise ValueError(f"action must be an index 0..{A.NUM_ACTIONS - 1} into {' '.join(A.ACTIONS)}, got {action!r}")
    tau = float(tau)
    if not TAU_RANGE[0] <= tau <= TAU_RANGE[1]:
      raise ValueError(f"tau must be within [{TAU_RANGE[0]}, {TAU_RANGE[1]}] s, got {tau}")
    action = int(action)
    if self.dof == 3 and A.ACTIONS[action] in "PN":
      raise I.UnsupportedActionError(f"{A.ACTIONS[action]} needs the gripper turn; scene {self.world.scene.name} has 3 DoF")
    self._state, info = self.world.step(self._state, action, tau)
    self._clock += tau
    self._obs = self._observe_state()
    return I.StepResult(observation=self._obs, action=action, clamped=bool(info.clamped), noop=bool(info.noop),
                        info={"gripped": int(info.gripped), "released": int(info.released), "time": self._clock})

  def observe(self) -> SimObservation:
    """The current observation (no motion)."""
    self._check_open()
    if self._obs is None:
      raise I.RobotError("SimRobot.observe before reset(): call reset() first")
    return self._obs

  def close(self) -> None:
    """Marks the robot closed (idempotent); later calls raise ``RobotError``."""
    self._closed = True

  # --- helpers ------------------------------------------------------------------------------

  @property
  def image_size(self) -> tuple[int, int]:
    return (self._cam.height, self._cam.width)

  @property
  def state(self):
    """The world's ``CState`` (for tests and overlays)."""
    return self._state

  def _check_open(self):
    if self._closed:
      raise I.RobotError("the SimRobot is closed")

  def _observe_state(self) -> SimObservation:
    texture = self._textures[K.background_index(self._background)]
    look = None if self._look is None else self._look.replace(time=np.float32(self._clock))
    img = jax.device_get(self._render(*self.world.geom_poses(self._state), np.float32(self._yaw), texture, look))
    crane = np.asarray(self._state.crane, np.float64)
    held = int(self._state.held) >= 0
    state = I.CraneState(x=float(crane[0]), z=float(crane[1]), hoist=float(S.HOIST_UP - crane[2]),
                         yaw=float(np.degrees(crane[3])), magnet=held, held=held)
    return SimObservation(frame=np.asarray(img["rgb"]), state=state, seg=np.asarray(img["seg"]))
