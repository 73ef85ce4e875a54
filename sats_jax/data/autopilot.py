"""The autopilot tool: sequence instances rolled out and filmed, in batches on device.

An episode is one sequence instance from the world's reset state (object 0
waiting at S under the magnet) to the drop at its target.  The return to S is
not recorded: the world is reset between sequences, so every episode starts
from the same place, and the return (a homing move in the paper) carries no
information about the operator's intent.

``rollout_batch`` runs two jitted programs of the MJX world (``Rollout``):
the physics (``vmap`` over episodes, ``lax.scan`` over the padded steps plus
one, the last one's action padding) records the poses of every frame, a frame
before each action and one after the last; the renderer then films them.
Both compile at once on the first call.  Steps past an episode's length hold the state
(padding).  ``rollout_cpu`` is the MuJoCo C fallback with the same output.
"""

from __future__ import annotations

from concurrent import futures
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from sats_jax.data import sequences as Q
from sats_jax.world import camera as K

TRAIN_YAWS = (0.0, 10.0, 20.0)
UNSEEN_YAWS = tuple(float(y) for y in range(-5, 26) if y not in (0, 10, 20))


@dataclasses.dataclass(frozen=True)
class Instance:
  """What one episode will be: its script, look and seed."""
  dataset: str
  sequence_type: str
  instance: int
  seed: int
  actions: np.ndarray      # int8 [T]
  tau: np.ndarray          # float32 [T]
  subseq_start: np.ndarray  # int16 [n_sub]
  background: str
  yaw: float
  positions: np.ndarray | None = None   # [n_obj, 3] initial layout (builders), None: the scene's
  look: dict | None = None              # the real stand-in's camera look (see camera.real_look)

  @property
  def key(self) -> str:
    return f"{self.sequence_type}/{self.instance}"

  def meta(self) -> dict:
    meta = {"dataset": self.dataset, "sequence_type": self.sequence_type, "instance": self.instance,
            "seed": self.seed, "background": self.background, "yaw": self.yaw}
    if self.look is not None:
      meta["look"] = self.look
    return meta


SCENE_OF = {"real": "real", "gm": "gm", "wb": "wb", "pb": "pb"}


def builder_layout(scene, slot: int) -> np.ndarray:
  """Object positions [n_obj, 3] before placing ``slot``: earlier slots built, this one at S."""
  pos = np.array([[o.pos[0], o.half[1], o.pos[1]] for o in scene.objects], np.float64)
  if slot:
    pos[:slot] = np.asarray(scene.slots[:slot])
  pos[slot] = [scene.source[0], scene.objects[slot].half[1], scene.source[1]]
  return pos


def plan_instances(dataset: str, instances: int, seed: int = 0, unseen: bool = False,
                   yaws=(0.0,), fixed_yaw: float | None = None) -> list[Instance]:
  """All instances of ``dataset``: ``instances`` per sequence type, each seeded on its own.

  With ``unseen`` the look is one training never has: a yaw from -5..25 other
  than 0/10/20 and a background from ``camera.UNSEEN_BACKGROUNDS``.  The
  ``real`` stand-in always gets the real look (shadows, moving cables, a
  camera off by a few percent), drawn per episode from its seed.

  ``fixed_yaw`` puts every episode at that yaw instead of the drawn one (the
  draw is still made, so scripts, backgrounds and looks are those of the same
  seed without it): with ``unseen``, one viewport with the unseen backgrounds.
  """
  if instances <= 0:
    raise ValueError(f"--instances must be positive, got {instances}")
  if fixed_yaw is not None and not np.isfinite(fixed_yaw):
    raise ValueError(f"--fixed-yaw must be a finite number of degrees, got {fixed_yaw}")
  if dataset not in SCENE_OF:
    raise ValueError(f"unknown dataset {dataset!r}; choose one of {', '.join(SCENE_OF)}")
  from sats_jax.world import scene as S  # pylint: disable=g-import-not-at-top
  scene = S.make_scene(SCENE_OF[dataset])
  out = []
  for ti, seq in enumerate(Q.SEQUENCE_TYPES[dataset]):
    for i in range(instances):
      inst_seed = int(np.random.SeedSequence([seed, ti, i]).generate_state(1)[0])
      rng = np.random.default_rng(inst_seed)
      actions, tau, starts = Q.sample_instance(seq, rng)
      if unseen:
        yaw = float(rng.choice(UNSEEN_YAWS))
        background = str(rng.choice(K.UNSEEN_BACKGROUNDS))
      else:
        yaw = float(rng.choice(np.asarray(yaws, float)))
        background = seq.background
      if fixed_yaw is not None:
        yaw = float(fixed_yaw)
      positions = builder_layout(scene, seq.slot) if seq.slot >= 0 else None
      look = None
      if dataset == "real":
        lk = K.real_look(rng)
        look = {"fov_scale": float(lk.fov_scale), "distance_scale": float(lk.distance_scale),
                "elevation_offset": float(lk.elevation_offset),
                "target_offset": [float(v) for v in lk.target_offset]}
      out.append(Instance(dataset, seq.name, i, inst_seed, actions, tau, starts, background, yaw,
                          positions, look))
  return out


def look_of(inst: Instance) -> K.Look | None:
  if inst.look is None:
    return None
  return K.Look(fov_scale=jnp.float32(inst.look["fov_scale"]), distance_scale=jnp.float32(inst.look["distance_scale"]),
                elevation_offset=jnp.float32(inst.look["elevation_offset"]),
                target_offset=jnp.asarray(inst.look["target_offset"], jnp.float32),
                clutter=jnp.float32(1.0), time=jnp.float32(0.0), shadows=True)


def pad_batch(batch: list[Instance], length: int, default_positions: np.ndarray):
  """Stacks scripts padded to ``length``.

  Returns:
    dict: actions [B, T] int32, tau [B, T], length [B], yaw [B], bg [B] int32,
    positions [B, n_obj, 3], and the look fields (real stand-in) stacked.
  """
  b = len(batch)
  actions = np.zeros((b, length), np.int32)
  tau = np.ones((b, length), np.float32)
  for k, inst in enumerate(batch):
    actions[k, :len(inst.actions)] = inst.actions
    tau[k, :len(inst.tau)] = inst.tau
  lengths = np.array([len(i.actions) for i in batch], np.int32)
  yaw = np.array([i.yaw for i in batch], np.float32)
  bg = np.array([K.background_index(i.background) for i in batch], np.int32)
  positions = np.stack([default_positions if i.positions is None else i.positions for i in batch]).astype(np.float32)
  out = {"actions": actions, "tau": tau, "length": lengths, "yaw": yaw, "bg": bg, "positions": positions}
  if batch[0].look is not None:
    looks = [look_of(i) for i in batch]
    out["look"] = jax.tree.map(lambda *x: np.stack(x), *looks)
  return out


def scene_positions(sm) -> np.ndarray:
  """The scene's initial object positions [n_obj, 3]."""
  return np.asarray(sm.model.qpos0[sm.object_qpos[:, None] + np.arange(3)], np.float32)


class Rollout:
  """The batched rollout of an ``MjxWorld`` and camera: two jitted programs, compiled at once.

  ``physics(ep)`` scans the (padded) script and returns, per episode and
  frame, the geom poses, the object poses and the clock (the frame's time
  since the episode started); ``film(...)`` renders those frames, one time
  step of the whole batch at a time (``lax.map`` over time, ``vmap`` over
  episodes: the memory of one frame per episode in flight, as before).

  Why two programs: on the first call both are compiled, the physics on a
  worker thread while this one lowers and compiles the renderer (XLA's compile
  runs outside the GIL), so a fresh process waits for the longer of the two
  compiles, not their sum.  The frames are the same as one program's.
  """

  def __init__(self, world, cam: K.CameraConfig):
    self.world, self.cam = world, cam
    self._tables = K.geom_tables(world.sm)
    self._textures = jnp.asarray(K.make_backgrounds())
    self._compiled: dict = {}

  def _physics(self, ep):
    world = self.world

    def one(ep):
      state = world.reset(jax.random.key(0), ep["positions"])

      def body(carry, x):
        # The state after i actions (frame i), then action i; the last step's action is padding.
        st, clock = carry
        a, t, i = x
        frame = (*world.geom_poses(st), world.object_poses(st), clock)
        new, _ = world.step(st, a, t)
        keep = i < ep["length"]
        st = jax.tree.map(lambda n, o: jnp.where(keep, n, o), new, st)
        return (st, clock + jnp.where(keep, t, 0.0)), frame

      actions = jnp.concatenate([ep["actions"], jnp.zeros((1,), ep["actions"].dtype)])
      taus = jnp.concatenate([ep["tau"], jnp.ones((1,), ep["tau"].dtype)])
      xs = (actions, taus, jnp.arange(actions.shape[0]))
      _, frames = jax.lax.scan(body, (state, jnp.float32(0.0)), xs)
      return frames

    return jax.vmap(one)({key: ep[key] for key in ("positions", "actions", "tau", "length")})

  def _film(self, xpos, xmat, clock, yaw, bg, look):
    """Frames [B, T+1] of poses -> (rgb [B, T+1, H, W, 3], seg [B, T+1, H, W])."""

    def one(xpos, xmat, clock, yaw, bg, look):
      frame_look = None if look is None else look.replace(time=clock)
      img = K.render(self._tables, xpos, xmat, self.cam, yaw, self._textures[bg], frame_look)
      return img["rgb"], img["seg"]

    def at_time(x):   # one time step of every episode
      xpos_t, xmat_t, clock_t = x
      return jax.vmap(one)(xpos_t, xmat_t, clock_t, yaw, bg, look)

    time_major = jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), (xpos, xmat, clock))
    rgb, seg = jax.lax.map(at_time, time_major)
    return jnp.swapaxes(rgb, 0, 1), jnp.swapaxes(seg, 0, 1)

  def _compile(self, ep):
    """Both programs for ``ep``'s shapes, compiled concurrently (cached per shapes)."""
    key = (str(jax.tree_util.tree_structure(ep)),
           tuple((np.shape(x), np.dtype(x.dtype).str, str(getattr(x, "sharding", None)))
                 for x in jax.tree.leaves(ep)))
    if key not in self._compiled:
      traced = jax.jit(self._physics).trace(ep)
      with futures.ThreadPoolExecutor(1) as pool:
        physics = pool.submit(lambda: traced.lower().compile())
        xpos, xmat, _, clock = traced.out_info
        film = jax.jit(self._film).lower(xpos, xmat, clock, ep["yaw"], ep["bg"], ep.get("look")).compile()
        self._compiled[key] = (physics.result(), film)
    return self._compiled[key]

  def __call__(self, ep):
    """ep (``pad_batch``'s dict) -> (rgb [B, T+1, H, W, 3], seg [B, T+1, H, W], poses [B, T+1, n_obj, 7])."""
    physics, film = self._compile(ep)
    xpos, xmat, poses, clock = physics(ep)
    rgb, seg = film(xpos, xmat, clock, ep["yaw"], ep["bg"], ep.get("look"))
    return rgb, seg, poses


@functools.lru_cache(maxsize=None)
def make_rollout(world, cam: K.CameraConfig) -> Rollout:
  """The batched rollout for an ``MjxWorld`` and camera (cached per pair; with the real look or
  without, its programs are compiled per ``ep`` structure)."""
  return Rollout(world, cam)


def dispatch_batch(world, cam, batch: list[Instance], length: int):
  """Starts rolling out and filming ``batch`` on the MJX world; returns its device arrays at once
  (``collect_batch`` waits for them), so the host can store the previous batch meanwhile."""
  return make_rollout(world, cam)(pad_batch(batch, length, scene_positions(world.sm)))


def collect_batch(batch: list[Instance], outputs) -> list[dict]:
  """The episode dicts of a ``dispatch_batch``'s ``outputs`` (copied to the host)."""
  rgb, seg, poses = jax.device_get(outputs)
  return [_episode(inst, rgb[k], seg[k], poses[k]) for k, inst in enumerate(batch)]


def rollout_batch(world, cam, batch: list[Instance], length: int):
  """Rolls out and films ``batch`` on the MJX world.  Returns a list of episode dicts."""
  return collect_batch(batch, dispatch_batch(world, cam, batch, length))


def rollout_cpu(world, cam, inst: Instance):
  """The MuJoCo C fallback: one instance, the same output as ``rollout_batch``."""
  texture = K.make_backgrounds()[K.background_index(inst.background)]
  render = _cpu_render(world, cam, inst.look is not None)
  look = look_of(inst)
  st = world.reset(None, inst.positions)
  frames = []

  def film(st, clock):
    lk = None if look is None else look.replace(time=jnp.float32(clock))
    img = jax.device_get(render(*world.geom_poses(st), inst.yaw, texture, lk))
    frames.append((img["rgb"], img["seg"], world.object_poses(st).astype(np.float32)))

  film(st, 0.0)
  clock = 0.0
  for a, t in zip(inst.actions, inst.tau):
    st, _ = world.step(st, int(a), float(t))
    clock += float(t)
    film(st, clock)
  rgb, seg, poses = (np.stack(x) for x in zip(*frames))
  return _episode(inst, rgb, seg, poses, full=True)


_CPU_RENDER: dict = {}


def _cpu_render(world, cam, real_look: bool):
  key = (id(world.sm), cam, real_look)
  if key not in _CPU_RENDER:
    tables = K.geom_tables(world.sm)
    _CPU_RENDER[key] = jax.jit(lambda x, m, y, t, lk: K.render(tables, x, m, cam, y, t, lk))
  return _CPU_RENDER[key]


def _episode(inst: Instance, rgb, seg, poses, full: bool = False) -> dict:
  n = len(inst.actions) + 1
  return {"actions": inst.actions.astype(np.int8), "tau": inst.tau.astype(np.float32),
          "rgb": np.asarray(rgb[:n]), "seg": np.asarray(seg[:n]),
          "obj_pose": np.asarray(poses[:n], np.float32), "subseq_start": inst.subseq_start.astype(np.int16)}
