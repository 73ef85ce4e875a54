"""Action semantics of the crane, in one place, for both backends.

Each primitive lasts one time step ``tau`` (1 s nominal; the dataset tool passes
a per-step tau with +-10% noise).  The physics always runs ``scene.substeps``
steps per action (room for 1.1 s); the motion takes ``tau`` and the crane then
holds still, so shapes stay static under jit while tau varies.

* ``F``/``B``/``L``/``R`` move the carriage ``STEP`` metres at constant speed:
  F = -Z (away from the camera at yaw 0), B = +Z, L = -X, R = +X.  A move past
  a rail end is clamped to the end (``clamped`` in the step info).
* ``G`` lowers the magnet onto the highest object under it, switches the
  magnet on at the bottom of the stroke (a weld to that object) and lifts.
  G with nothing under the magnet, or while already holding, is a no-op.
* ``D`` lowers the held object onto whatever is below it (the table or the
  top of another object), switches the magnet off and lifts.  D holding
  nothing is a no-op.
* ``P``/``N`` turn the gripper +90 / -90 degrees about +Y (counter-clockwise
  seen from above).  On a 3-DoF scene they are no-ops; yaw is limited to
  [-pi, pi] (clamped).

Stroke of G and D, as a fraction ``s = t / tau`` of the step: down over
[0, 0.45], dwell over [0.45, 0.55] with the magnet switched at s = 0.5, up over
[0.55, 1].  No-ops hold the crane still for the whole step.

Everything here is written against an array module ``xp`` (``numpy`` or
``jax.numpy``), so the MJX world (traced, batched by vmap) and the MuJoCo C
world (eager NumPy) run literally the same rules.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from sats_jax import actions as A
from sats_jax.world import scene as S

GRIP_RADIUS = 0.02       # horizontal distance from the magnet axis that still grips
GRIP_GAP = 0.001         # magnet face stops this far above the object's top
DROP_GAP = 0.002         # a dropped object is released this far above its support
DOWN_END, ENGAGE, UP_START = 0.45, 0.5, 0.55
YAW_LIMIT = math.pi

# Kinds of motion.
MOVE, GRIP, DROP, NOOP = 0, 1, 2, 3


class Plan(NamedTuple):
  """What one action will do, fixed at its start (all arrays)."""
  start: Any      # [4] crane (x, z, y, yaw) at the start
  end: Any        # [4] crane at the end of the motion
  low: Any        # [] magnet face height at the bottom of a G/D stroke
  kind: Any       # [] int32: MOVE, GRIP, DROP or NOOP
  target: Any     # [] int32: object G will grip (-1 if none)
  clamped: Any    # [] bool: a move or turn hit a limit


def object_yaw(xp, quat):
  """Yaw about +Y of MuJoCo quaternions (w, x, y, z), [..., 4] -> [...]."""
  w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
  return xp.arctan2(2 * (w * y - x * z), 1 - 2 * (y * y + z * z))


def plan_action(xp, scene: S.SceneConfig, half, crane, held, obj_pos, action):
  """Plans ``action`` from the current crane and objects.

  Args:
    xp: numpy or jax.numpy.
    scene: the static scene.
    half: [n_obj, 3] object half extents.
    crane: [4] crane coordinates (x, z, y, yaw).
    held: [] int, index of the held object or -1.
    obj_pos: [n_obj, 3] object positions (Y up).
    action: [] int, index into ``actions.ACTIONS``.

  Returns:
    A ``Plan``.
  """
  (x_lo, x_hi), (z_lo, z_hi) = S.CARRIAGE_LIMITS
  a = action
  dx = xp.where(a == A.ACTION_INDEX["R"], S.STEP, xp.where(a == A.ACTION_INDEX["L"], -S.STEP, 0.0))
  dz = xp.where(a == A.ACTION_INDEX["B"], S.STEP, xp.where(a == A.ACTION_INDEX["F"], -S.STEP, 0.0))
  turn = xp.where(a == A.ACTION_INDEX["P"], math.pi / 2, xp.where(a == A.ACTION_INDEX["N"], -math.pi / 2, 0.0))
  if not scene.rotation:
    turn = turn * 0.0
  want = crane + xp.stack([dx, dz, 0.0 * dx, turn])
  lo = xp.array([x_lo, z_lo, -1.0, -YAW_LIMIT])
  hi = xp.array([x_hi, z_hi, 1.0, YAW_LIMIT])
  end = xp.clip(want, lo, hi)
  clamped = xp.any(xp.abs(end - want) > 1e-6)

  # Tops of the objects and the footprint tests that G and D need.
  top = obj_pos[:, 1] + half[:, 1]
  n_obj = obj_pos.shape[0]
  index = xp.arange(n_obj)
  horiz = xp.sqrt((obj_pos[:, 0] - crane[0]) ** 2 + (obj_pos[:, 2] - crane[1]) ** 2)
  under = (horiz < GRIP_RADIUS) & (index != held)
  target = xp.where(xp.any(under), xp.argmax(xp.where(under, top, -1.0)), -1)
  grip_low = xp.max(xp.where(under, top, 0.0)) + GRIP_GAP

  held_c = xp.clip(held, 0, n_obj - 1)
  held_half = half[held_c]
  overlap = ((xp.abs(obj_pos[:, 0] - crane[0]) < 0.9 * (half[:, 0] + held_half[0]))
             & (xp.abs(obj_pos[:, 2] - crane[1]) < 0.9 * (half[:, 2] + held_half[2]))
             & (index != held))
  support = xp.max(xp.where(overlap, top, 0.0))
  drop_low = support + 2 * held_half[1] + DROP_GAP

  is_g = a == A.ACTION_INDEX["G"]
  is_d = a == A.ACTION_INDEX["D"]
  is_turn = (a == A.ACTION_INDEX["P"]) | (a == A.ACTION_INDEX["N"])
  kind = xp.where(is_g, xp.where((held < 0) & (target >= 0), GRIP, NOOP),
                  xp.where(is_d, xp.where(held >= 0, DROP, NOOP),
                           xp.where(is_turn & (not scene.rotation), NOOP, MOVE)))
  kind = xp.asarray(kind).astype(xp.int32)
  low = xp.where(kind == GRIP, grip_low, xp.where(kind == DROP, drop_low, crane[2]))
  end = xp.where(kind == MOVE, end, crane)
  return Plan(start=crane, end=end, low=low, kind=kind,
              target=xp.where(kind == GRIP, target, -1).astype(xp.int32),
              clamped=clamped & (kind == MOVE))


def crane_at(xp, plan: Plan, s):
  """Crane coordinates at phase ``s`` = t / tau of the step (clipped to [0, 1])."""
  s = xp.clip(s, 0.0, 1.0)
  moved = plan.start + (plan.end - plan.start) * s
  up = plan.start[2]
  down = xp.clip(s / DOWN_END, 0.0, 1.0)
  rise = xp.clip((s - UP_START) / (1.0 - UP_START), 0.0, 1.0)
  y = up + (plan.low - up) * down + (up - plan.low) * rise
  stroke = xp.stack([plan.start[0], plan.start[1], y, plan.start[3]])
  is_stroke = (plan.kind == GRIP) | (plan.kind == DROP)
  return xp.where(is_stroke, stroke, xp.where(plan.kind == MOVE, moved, plan.start))


def grip_weld(xp, scene: S.SceneConfig, crane_yaw, obj_quat):
  """Which of an object's welds to switch on: the nearest multiple of 90 degrees."""
  if scene.grip_yaws == 1:
    return xp.zeros_like(crane_yaw).astype(xp.int32)
  rel = object_yaw(xp, obj_quat) - crane_yaw
  return (xp.round(rel / (math.pi / 2)).astype(xp.int32)) % scene.grip_yaws


def mocap_poses(xp, crane):
  """Mocap (pos [3, 3], quat [3, 4]) of bridge, trolley and hoist for a crane pose."""
  x, z, y, yaw = crane[0], crane[1], crane[2], crane[3]
  g = S.GANTRY_Y + 0.0 * x
  pos = xp.stack([xp.stack([0.0 * x, g, z]), xp.stack([x, g, z]),
                  xp.stack([x, y + S.MAGNET_HALF[1], z])])
  one, zero = 1.0 + 0.0 * x, 0.0 * x
  ident = xp.stack([one, zero, zero, zero])
  quat = xp.stack([ident, ident, xp.stack([xp.cos(yaw / 2), zero, xp.sin(yaw / 2), zero])])
  return pos, quat


def reset_crane(xp, scene: S.SceneConfig):
  """Crane coordinates at reset: raised, above the first object waiting at S."""
  x0, z0 = scene.source
  return xp.array([x0, z0, S.HOIST_UP, 0.0])
