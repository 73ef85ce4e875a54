"""The MuJoCo C crane world: the same interface as ``MjxWorld``, on the CPU.

For interactive use, the real-time loop and CPU fallbacks.  The state is a
small dataclass of NumPy arrays that ``step`` copies into a scratch ``MjData``
and back, so the calls stay functional (state in, state out) like the MJX
world's, and the same rules (``sats_jax.world.crane``) drive both.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from sats_jax.world import crane as C
from sats_jax.world import scene as S


@dataclasses.dataclass(frozen=True)
class CState:
  qpos: np.ndarray             # [nq] float64
  qvel: np.ndarray             # [nv] float64
  qacc_warmstart: np.ndarray   # [nv] float64
  mocap_pos: np.ndarray        # [3, 3]
  mocap_quat: np.ndarray       # [3, 4]
  eq_active: np.ndarray        # [neq] uint8
  geom_xpos: np.ndarray        # [G, 3] after the last action
  geom_xmat: np.ndarray        # [G, 3, 3]
  crane: np.ndarray            # [4] x, z, magnet height, yaw
  held: np.ndarray             # [] int32
  steps: np.ndarray            # [] int32
  time: float = 0.0


@dataclasses.dataclass(frozen=True)
class CStepInfo:
  clamped: np.ndarray
  noop: np.ndarray
  gripped: np.ndarray
  released: np.ndarray


class CWorld:
  """One crane world on the MuJoCo C backend."""

  def __init__(self, scene: S.SceneConfig | str = "gm", reset_jitter: float = 0.0):
    self.scene = S.make_scene(scene) if isinstance(scene, str) else scene
    self.sm = S.compile_scene(self.scene)
    self.model = self.sm.model
    self._d = mujoco.MjData(self.model)
    self.reset_jitter = reset_jitter
    self._pos_idx = self.sm.object_qpos[:, None] + np.arange(3)
    self._quat_idx = self.sm.object_qpos[:, None] + 3 + np.arange(4)
    self._weld_owner = np.full(self.model.neq, -1, np.int32)
    for i, row in enumerate(self.sm.weld_ids):
      self._weld_owner[row] = i

  @property
  def num_objects(self) -> int:
    return len(self.scene.objects)

  def _load(self, st: CState):
    d = self._d
    d.qpos[:], d.qvel[:], d.qacc_warmstart[:] = st.qpos, st.qvel, st.qacc_warmstart
    d.mocap_pos[:], d.mocap_quat[:], d.eq_active[:] = st.mocap_pos, st.mocap_quat, st.eq_active
    d.time = st.time

  def _save(self, crane, held, steps) -> CState:
    d = self._d
    mujoco.mj_kinematics(self.model, d)
    return CState(qpos=d.qpos.copy(), qvel=d.qvel.copy(), qacc_warmstart=d.qacc_warmstart.copy(),
                  mocap_pos=d.mocap_pos.copy(), mocap_quat=d.mocap_quat.copy(),
                  eq_active=d.eq_active.copy(), geom_xpos=d.geom_xpos.copy(),
                  geom_xmat=d.geom_xmat.reshape(-1, 3, 3).copy(), crane=np.asarray(crane, np.float64),
                  held=np.asarray(held, np.int32), steps=np.asarray(steps, np.int32), time=float(d.time))

  def reset(self, key=None, positions=None) -> CState:
    """Resets; ``key`` is a JAX PRNG key as for ``MjxWorld`` (same jitter), or None;
    ``positions`` [n_obj, 3] optionally lays the objects out."""
    from sats_jax.world import mjx_world  # pylint: disable=g-import-not-at-top
    mujoco.mj_resetData(self.model, self._d)
    if self.reset_jitter > 0 and key is not None:
      self._d.qpos[:] = np.asarray(mjx_world.initial_qpos(self.sm, self.reset_jitter, key), np.float64)
    if positions is not None:
      self._d.qpos[:] = mjx_world.place_objects(self.sm, self._d.qpos.copy(), np.asarray(positions))
    crane = C.reset_crane(np, self.scene)
    self._d.mocap_pos[:], self._d.mocap_quat[:] = C.mocap_poses(np, crane)
    return self._save(crane, -1, 0)

  def object_poses(self, st: CState) -> np.ndarray:
    return np.concatenate([st.qpos[self._pos_idx], st.qpos[self._quat_idx]], axis=-1)

  def geom_poses(self, st: CState):
    return st.geom_xpos, st.geom_xmat

  def step(self, st: CState, action, tau=1.0):
    """Executes one action lasting ``tau`` seconds.  Returns (new CState, CStepInfo)."""
    action, tau = int(action), float(tau)
    self._load(st)
    d, dt = self._d, self.scene.timestep
    plan = C.plan_action(np, self.scene, self.sm.object_half, st.crane, int(st.held),
                         st.qpos[self._pos_idx], action)
    target = int(np.clip(plan.target, 0, self.num_objects - 1))
    held = int(st.held)
    for i in range(self.scene.substeps):
      s_prev, s_now = i * dt / tau, (i + 1) * dt / tau
      crane = C.crane_at(np, plan, s_now)
      if s_prev < C.ENGAGE <= s_now:
        if plan.kind == C.GRIP:
          k = int(C.grip_weld(np, self.scene, crane[3], d.qpos[self._quat_idx][target]))
          d.eq_active[self.sm.weld_ids[target, k]] = 1
          held = target
        elif plan.kind == C.DROP:
          d.eq_active[self._weld_owner == held] = 0
          held = -1
      d.mocap_pos[:], d.mocap_quat[:] = C.mocap_poses(np, crane)
      mujoco.mj_step(self.model, d)
    info = CStepInfo(clamped=np.asarray(plan.clamped), noop=np.asarray(plan.kind == C.NOOP),
                     gripped=np.asarray(plan.target if plan.kind == C.GRIP else -1, np.int32),
                     released=np.asarray(st.held if plan.kind == C.DROP else -1, np.int32))
    return self._save(plan.end, held, int(st.steps) + 1), info
