"""The crane world: scene (MJCF), MJX and MuJoCo C backends, camera.

``make_world(scene, backend)`` returns a world with ``reset(key)``,
``step(state, action, tau) -> (state, info)``, ``object_poses(state)`` and
``geom_poses(state)``; ``camera.render`` turns geom poses into RGB,
segmentation and object ids.
"""

from sats_jax.world.scene import SceneConfig, make_scene, compile_scene  # noqa: F401
from sats_jax.world.camera import CameraConfig, render, geom_tables, make_backgrounds  # noqa: F401

BACKENDS = ("cpu", "mjx")


def make_world(scene="gm", backend: str = "cpu", **kwargs):
  """The world of ``scene`` on ``backend`` ("cpu": MuJoCo C, "mjx": JAX)."""
  if backend == "cpu":
    from sats_jax.world.c_world import CWorld  # pylint: disable=g-import-not-at-top
    return CWorld(scene, **kwargs)
  if backend == "mjx":
    from sats_jax.world.mjx_world import MjxWorld  # pylint: disable=g-import-not-at-top
    return MjxWorld(scene, **kwargs)
  raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
