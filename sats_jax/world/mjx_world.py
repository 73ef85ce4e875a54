"""The MJX crane world: pure ``reset(key)`` / ``step(state, action, tau)`` for ONE world.

Batch it with ``jax.vmap`` (see ``batched``); everything is jittable end to
end.  Static things (the compiled model, index tables, sizes) live on the
``MjxWorld`` object; the changing state is the ``WorldState`` pytree.  The
physics substeps of one action run in a ``lax.scan``.  The action rules are
``sats_jax.world.crane`` (shared with the MuJoCo C backend).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from sats_jax.world._mjx import mjx

from sats_jax.world import crane as C
from sats_jax.world import scene as S


@struct.dataclass
class WorldState:
  data: mjx.Data       # physics; geom poses are those after the last action
  crane: jax.Array     # [4] float32: x, z, magnet height, yaw
  held: jax.Array      # [] int32: index of the gripped object, -1 for none
  steps: jax.Array     # [] int32: actions taken since reset


@struct.dataclass
class StepInfo:
  clamped: jax.Array   # [] bool: a move or turn hit a rail end / yaw limit
  noop: jax.Array      # [] bool: the action was impossible and did nothing
  gripped: jax.Array   # [] int32: object gripped by this action, or -1
  released: jax.Array  # [] int32: object released by this action, or -1


def strip_weak_types(tree):
  """Makes every leaf strongly typed, so step's output matches reset's (no recompiles)."""
  return jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.asarray(x).dtype), tree)


def initial_qpos(sm: S.SceneModel, jitter: float, key) -> jax.Array:
  """qpos at reset: the model's, plus +-``jitter`` m of xz noise on the waiting objects.

  Object 0 stays exactly at S, under the magnet.  Shared by both backends, so
  one key gives one initial state everywhere.
  """
  qpos = jnp.asarray(sm.model.qpos0, jnp.float32)
  n = len(sm.scene.objects)
  if jitter > 0 and n > 1:
    noise = jax.random.uniform(key, (n - 1, 2), minval=-1, maxval=1) * jitter
    adr = sm.object_qpos[1:]
    qpos = qpos.at[adr].add(noise[:, 0]).at[adr + 2].add(noise[:, 1])
  return qpos


def place_objects(sm: S.SceneModel, qpos, positions):
  """qpos with the objects' positions [n_obj, 3] replaced (orientations kept); xp-agnostic."""
  adr = sm.object_qpos[:, None] + np.arange(3)
  if isinstance(qpos, np.ndarray):
    qpos = qpos.copy()
    qpos[adr] = positions
    return qpos
  return qpos.at[adr].set(positions)


class MjxWorld:
  """One crane world on the JAX backend."""

  def __init__(self, scene: S.SceneConfig | str = "gm", reset_jitter: float = 0.0):
    """Args: scene: a SceneConfig or a name; reset_jitter: +- metres of xz noise on
    the waiting objects (not object 0, which stays at S under the magnet)."""
    self.scene = S.make_scene(scene) if isinstance(scene, str) else scene
    self.sm = S.compile_scene(self.scene)
    self.mx = mjx.put_model(self.sm.model)
    self.reset_jitter = reset_jitter
    self._pos_idx = self.sm.object_qpos[:, None] + np.arange(3)        # [n_obj, 3]
    self._quat_idx = self.sm.object_qpos[:, None] + 3 + np.arange(4)   # [n_obj, 4]
    self._half = jnp.asarray(self.sm.object_half, jnp.float32)
    self._welds = jnp.asarray(self.sm.weld_ids, jnp.int32)
    self._weld_owner = np.full(self.sm.model.neq, -1, np.int32)
    for i, row in enumerate(self.sm.weld_ids):
      self._weld_owner[row] = i

  @property
  def num_objects(self) -> int:
    return len(self.scene.objects)

  def reset(self, key: jax.Array, positions=None) -> WorldState:
    """Resets; ``positions`` [n_obj, 3] optionally lays the objects out (a builder's
    half-built wall, say); the crane is always above S."""
    crane = C.reset_crane(jnp, self.scene).astype(jnp.float32)
    pos, quat = C.mocap_poses(jnp, crane)
    qpos = initial_qpos(self.sm, self.reset_jitter, key)
    if positions is not None:
      qpos = place_objects(self.sm, qpos, jnp.asarray(positions, jnp.float32))
    data = mjx.make_data(self.mx).replace(qpos=qpos, mocap_pos=pos, mocap_quat=quat)
    data = mjx.kinematics(self.mx, data)
    state = WorldState(data=data, crane=crane, held=jnp.array(-1, jnp.int32), steps=jnp.array(0, jnp.int32))
    return strip_weak_types(state)

  def object_poses(self, state: WorldState) -> jax.Array:
    """[n_obj, 7] positions (Y up) and quaternions (w, x, y, z) of the objects."""
    q = state.data.qpos
    return jnp.concatenate([q[self._pos_idx], q[self._quat_idx]], axis=-1)

  def geom_poses(self, state: WorldState):
    """World poses of all geoms after the last action: ([G, 3], [G, 3, 3])."""
    return state.data.geom_xpos, state.data.geom_xmat.reshape(-1, 3, 3)

  def step(self, state: WorldState, action, tau=1.0):
    """Executes one action (index into ``actions.ACTIONS``) lasting ``tau`` seconds.

    Returns:
      (new WorldState, StepInfo).
    """
    action = jnp.asarray(action, jnp.int32)
    tau = jnp.asarray(tau, jnp.float32)
    dt = self.scene.timestep
    q = state.data.qpos
    plan = C.plan_action(jnp, self.scene, self._half, state.crane, state.held, q[self._pos_idx], action)
    target = jnp.clip(plan.target, 0, self.num_objects - 1)
    owner = jnp.asarray(self._weld_owner)

    def substep(carry, i):
      data, held = carry
      s_prev, s_now = i * dt / tau, (i + 1) * dt / tau
      crane = C.crane_at(jnp, plan, s_now)
      engage = (s_prev < C.ENGAGE) & (s_now >= C.ENGAGE)
      grip_now = engage & (plan.kind == C.GRIP)
      drop_now = engage & (plan.kind == C.DROP)
      k = C.grip_weld(jnp, self.scene, crane[3], data.qpos[self._quat_idx][target])
      eq = data.eq_active
      eq = jnp.where(grip_now, eq.at[self._welds[target, k]].set(True), eq)
      eq = jnp.where(drop_now, eq & (owner != held), eq)
      held = jnp.where(grip_now, target, jnp.where(drop_now, -1, held))
      pos, quat = C.mocap_poses(jnp, crane)
      data = data.replace(mocap_pos=pos, mocap_quat=quat, eq_active=eq)
      return (mjx.step(self.mx, data), held), None

    (data, held), _ = jax.lax.scan(substep, (state.data, state.held), jnp.arange(self.scene.substeps))
    data = mjx.kinematics(self.mx, data)
    info = StepInfo(
        clamped=plan.clamped,
        noop=plan.kind == C.NOOP,
        gripped=jnp.where(plan.kind == C.GRIP, plan.target, -1).astype(jnp.int32),
        released=jnp.where(plan.kind == C.DROP, state.held, -1).astype(jnp.int32))
    new = WorldState(data=data, crane=plan.end.astype(jnp.float32), held=held.astype(jnp.int32),
                     steps=state.steps + 1)
    return new, info

  def rollout(self, state: WorldState, actions, taus):
    """Runs a script: actions int [T], taus float [T] -> (final state, per-step states' poses, infos)."""
    def body(st, x):
      st, info = self.step(st, x[0].astype(jnp.int32), x[1])
      return st, (self.object_poses(st), st.crane, st.held, info)
    xs = jnp.stack([jnp.asarray(actions, jnp.float32), jnp.asarray(taus, jnp.float32)], axis=-1)
    return jax.lax.scan(body, state, xs)


@functools.lru_cache(maxsize=None)
def batched(world: MjxWorld):
  """The one place that batches: jitted vmapped (reset, step) for ``world``."""
  reset = jax.jit(jax.vmap(world.reset))
  step = jax.jit(jax.vmap(world.step))
  return reset, step
