"""A candidate formulation of the camera's ray caster, to compare on the GPU (world_throughput --render-impl).

``sats_jax.world.camera._intersect`` works on [N, 3] arrays with small matmuls;
this one on three [N] component arrays, elementwise only.  On the CPU it is
slower (XLA duplicates work when fusing it); whether it is faster on a GPU is
what ``benchmarks/world_throughput.py --render-impl aos,soa`` measures.  Same
images: checked equal in the benchmark before timing.  Whichever wins on the
GPU becomes the library's, and this file goes.
"""

from __future__ import annotations

import contextlib

import jax.numpy as jnp
import numpy as np

from sats_jax.world import camera as K


@contextlib.contextmanager
def installed():
  """Renders with this formulation inside the block (patched at trace time)."""
  saved = K._intersect
  K._intersect = intersect
  try:
    yield
  finally:
    K._intersect = saved


# The ray tests work on components: a direction is three [N] arrays (x, y, z), never an
# [N, 3] array.  Everything below is then elementwise on [N] (no dot, no reduction over a
# size-3 axis), which XLA fuses across the whole unrolled loop over geoms into a few
# kernels; with [N, 3] arrays and matmuls each step was its own GPU kernel writing its
# result to memory, and the renderer was bound by that traffic (11.7 MB per 64x64 frame).

def _hit_box(size, p, v):
  """Slab test in the box frame: distance [N], inf on a miss (``v`` three [N] components)."""
  near, far = None, None
  for k in range(3):
    t1 = (-size[k] - p[k]) / v[k]
    t2 = (size[k] - p[k]) / v[k]
    lo, hi = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
    near = lo if near is None else jnp.maximum(near, lo)
    far = hi if far is None else jnp.minimum(far, hi)
  return jnp.where((near <= far) & (near > 0), near, jnp.inf)


def _hit_cylinder(size, p, v):
  """Cylinder along local z: side by the quadratic, the near cap by a plane."""
  r, h = size[0], size[1]
  a = v[0] ** 2 + v[1] ** 2
  b = p[0] * v[0] + p[1] * v[1]
  c = p[0] ** 2 + p[1] ** 2 - r ** 2
  disc = b * b - a * c
  t_side = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / a
  side_ok = (disc >= 0) & (t_side > 0) & (jnp.abs(p[2] + t_side * v[2]) <= h)
  cap_sign = jnp.where(p[2] > 0, 1.0, -1.0)
  t_cap = (cap_sign * h - p[2]) / v[2]
  cap_ok = (t_cap > 0) & ((p[0] + t_cap * v[0]) ** 2 + (p[1] + t_cap * v[1]) ** 2 <= r ** 2)
  return jnp.minimum(jnp.where(side_ok, t_side, jnp.inf), jnp.where(cap_ok, t_cap, jnp.inf))


def _hit_plane(size, p, v):
  """Finite plane (normal local z), hit from the front only."""
  t = -p[2] / v[2]
  ok = ((v[2] < 0) & (t > 0) & (jnp.abs(p[0] + t * v[0]) <= size[0])
        & (jnp.abs(p[1] + t * v[1]) <= size[1]))
  return jnp.where(ok, t, jnp.inf)


_HIT = {K.BOX: _hit_box, K.CYLINDER: _hit_cylinder, K.PLANE: _hit_plane}


def _to_local(rot, vec):
  """``rot.T @ vec`` on components: rot [3, 3] (or per ray [N, 3, 3]), vec three arrays."""
  return tuple(vec[0] * rot[..., 0, i] + vec[1] * rot[..., 1, i] + vec[2] * rot[..., 2, i] for i in range(3))


def _to_world(rot, vec):
  """``rot @ vec`` on components."""
  return tuple(vec[0] * rot[..., i, 0] + vec[1] * rot[..., i, 1] + vec[2] * rot[..., i, 2] for i in range(3))


def _local_normal(kind, size, hit_local):
  """Outward normal (three [N]) at hit points (three [N]) in the geom frame, for per-ray kinds [N]."""
  x, y, z = hit_local
  sx, sy, sz = (jnp.maximum(size[:, k], 1e-9) for k in range(3))
  ax, ay, az = jnp.abs(x) / sx, jnp.abs(y) / sy, jnp.abs(z) / sz
  pick_x = (ax >= ay) & (ax >= az)          # argmax's tie rule: the first axis wins
  pick_y = ~pick_x & (ay >= az)
  pick_z = ~pick_x & ~pick_y
  box = (jnp.where(pick_x, jnp.sign(x), 0.0), jnp.where(pick_y, jnp.sign(y), 0.0), jnp.where(pick_z, jnp.sign(z), 0.0))
  r, h = jnp.maximum(size[:, 0], 1e-9), size[:, 1]
  on_cap = jnp.abs(z) >= h - 1e-5
  cyl = (jnp.where(on_cap, 0.0, x / r), jnp.where(on_cap, 0.0, y / r), jnp.where(on_cap, jnp.sign(z), 0.0))
  plane = (0.0 * x, 0.0 * x, 0.0 * x + 1.0)
  return tuple(jnp.where(kind == K.BOX, bn, jnp.where(kind == K.CYLINDER, cn, pn))
               for bn, cn, pn in zip(box, cyl, plane))


def intersect(tables: K.GeomTables, geom_xpos, geom_xmat, origin, dirs):
  """Nearest hit per ray: (t [N], geom [N], world normal [N, 3]); t = inf on a miss.

  The loop over geoms is unrolled at trace time with each geom's own test
  (its kind is static), keeping only a running nearest distance and geom:
  memory stays O(rays), never O(rays x geoms), and the normal is computed once,
  for the winning geom, from the hit point in its frame.
  """
  n = dirs.shape[0]
  d = (dirs[:, 0], dirs[:, 1], dirs[:, 2])
  best_t = jnp.full((n,), jnp.inf)
  best_g = jnp.zeros((n,), jnp.int32)
  for g, kind in enumerate(tables.kind):
    if kind < 0:     # masked out (shadow rays skip the table)
      continue
    rot = geom_xmat[g]
    p = _to_local(rot, origin - geom_xpos[g])    # ray origin in the geom frame (3 scalars)
    v = tuple(jnp.where(jnp.abs(c) < 1e-9, 1e-9, c) for c in _to_local(rot, d))   # directions, 3 x [N]
    t = _HIT[int(kind)](np.asarray(tables.size[g]), p, v)
    closer = t < best_t
    best_t = jnp.where(closer, t, best_t)
    best_g = jnp.where(closer, g, best_g)
  rot = geom_xmat[best_g]                                            # [N, 3, 3]
  t_hit = jnp.where(jnp.isfinite(best_t), best_t, 0.0)
  pos = geom_xpos[best_g]
  rel = tuple(origin[k] + t_hit * d[k] - pos[:, k] for k in range(3))
  n_local = _local_normal(jnp.asarray(tables.kind)[best_g], jnp.asarray(tables.size)[best_g], _to_local(rot, rel))
  return best_t, best_g, jnp.stack(_to_world(rot, n_local), axis=-1)
