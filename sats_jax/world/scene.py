"""The crane scene: one MJCF builder for every variant (gm, real, wb, pb; 3- or 4-DoF).

Frame: the paper's. **Y is up** (gravity is -Y), X points to the right and Z
toward the camera at yaw 0, so the table is the X-Z plane at y = 0 and the
operator's F (forward) moves the carriage away from the camera (-Z), B toward
it (+Z), R to the right (+X) and L to the left (-X).

The crane is kinematic: three mocap bodies carry its visible parts (the robotic
arm, RA, in the segmentation): the *bridge* spans X and runs along Z on two
rails, the *trolley* runs along X on the bridge, and the *hoist* (a rod with
the electromagnet at its foot) hangs from the trolley, moves in Y and turns
about Y (the 4th DoF of the synthetic robot; 3-DoF variants keep it at 0).
Crane coordinates are ``crane = [x, z, y, yaw]``: carriage X, carriage Z, height
of the magnet's face above the table, yaw of the gripper in radians.  A
kinematic crane moves exactly as commanded, which is what a slow servo crane
does, and it costs the physics nothing (the only DoFs are the objects' free
joints).

The electromagnet grips through weld equalities from the hoist to each object,
all inactive in the model.  ``eq_data`` lives in the Model (shared by all MJX
worlds), so each weld has a fixed "under the magnet" relative pose and is
switched on (``Data.eq_active``) only when its object is there.  Scenes with
the rotation DoF get four welds per object, one per multiple of 90 degrees of
relative yaw, so an object that was rotated earlier is gripped in the nearest
of those poses instead of being yanked round.

Contacts: the table is a plane; blocks are boxes; cylinders collide with the
table only (MJX has no cylinder-box or cylinder-cylinder collision), so in the
scenes cylinders are never stacked on or pushed against blocks.  The crane's
geoms never collide.  Source (S) and target (T) areas are painted on the table
by the camera (they are background, not geoms).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

# Geometry of the crane and the table, metres.
TABLE_HALF = (0.60, 0.45)            # half extents of the table in X and Z
RAIL_X = 0.55                        # the two rails along Z sit at x = +-RAIL_X
RAIL_HALF_Z = 0.40
GANTRY_Y = 0.50                      # height of the rails, bridge and trolley
CARRIAGE_LIMITS = ((-0.45, 0.45), (-0.30, 0.30))  # reachable carriage x and z
STEP = 0.025                         # F/B/L/R travel per action
HOIST_UP = 0.30                      # magnet face height when raised
MAGNET_HALF = (0.030, 0.010, 0.020)  # box of the electromagnet (asymmetric to show yaw)
ROD_HALF = (0.006, 0.26, 0.006)
BLOCK_HALF = 0.035
CYLINDER = (0.032, 0.035)            # radius, half height

RA_RGB = (0.85, 0.55, 0.15)
TABLE_RGB = (0.62, 0.60, 0.56)
OBJECT_RGB = ((0.15, 0.35, 0.80), (0.20, 0.65, 0.30), (0.75, 0.20, 0.25),
              (0.55, 0.30, 0.65), (0.90, 0.80, 0.20), (0.20, 0.70, 0.75))
S_RGB = (0.80, 0.80, 0.85)
T_RGB = (0.45, 0.45, 0.48)


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
  """One foreground object: a block (box) or an upright cylinder."""
  name: str
  kind: str                               # "box" or "cylinder"
  half: tuple[float, float, float]        # half extents (x, y, z); cylinder: (r, h, r)
  pos: tuple[float, float]                # initial (x, z) on the table
  rgb: tuple[float, float, float]
  mass: float = 0.1


@dataclasses.dataclass(frozen=True)
class SceneConfig:
  """Static description of a scene variant.  Hashable, so it can key caches."""
  name: str
  objects: tuple[ObjectSpec, ...]
  source: tuple[float, float]             # S, (x, z): where the first object waits
  targets: tuple[tuple[float, float], ...]  # T areas, (x, z)
  rotation: bool = True                   # 4-DoF (P/N rotate the gripper) or 3-DoF
  timestep: float = 0.02
  iterations: int = 4
  ls_iterations: int = 4
  cone: str = "pyramidal"                 # friction cone: pyramidal (4 rows per contact) or elliptic (3)
  max_contact_points: int = -1            # MJX contact budget for crowded scenes (-1: all)
  max_geom_pairs: int = -1
  welds_per_object: int = 0               # 0: automatic (4 with the rotation DoF, else 1)
  slots: tuple[tuple[float, float, float], ...] = ()  # builders: rest pose (x, y, z) of object k
  paint_targets: bool = True              # paint T areas on the table (S is always painted)

  @property
  def dof(self) -> int:
    return 4 if self.rotation else 3

  @property
  def grip_yaws(self) -> int:
    """Welds per object: one per multiple of 90 degrees when the gripper turns.

    Only objects whose footprint is not 4-fold symmetric need them: a cube or an
    upright cylinder gripped at a relative yaw of 90 degrees and pulled to the
    weld's yaw 0 ends in the same place and shape (the welds' rows cost the
    solver even while inactive, so the gm scene of cubes and cylinders has one).
    """
    if self.welds_per_object:
      return self.welds_per_object
    symmetric = all(abs(o.half[0] - o.half[2]) < 1e-9 for o in self.objects)
    return 4 if self.rotation and not symmetric else 1

  @property
  def substeps(self) -> int:
    """Physics steps per action: room for the longest tau (1 s + 10%)."""
    return int(math.ceil(1.1 / self.timestep))


def _block(name, pos, rgb):
  return ObjectSpec(name, "box", (BLOCK_HALF,) * 3, pos, rgb)


def _cylinder(name, pos, rgb):
  r, h = CYLINDER
  return ObjectSpec(name, "cylinder", (r, h, r), pos, rgb)


def _gm(rotation: bool, name: str) -> SceneConfig:
  """General missions: two blocks and a cylinder; S at the front left, five T areas."""
  source = (-0.30, 0.10)
  objects = (
      _block("block0", source, OBJECT_RGB[0]),
      _cylinder("cylinder0", (-0.42, 0.25), OBJECT_RGB[1]),
      _block("block1", (-0.42, 0.05), OBJECT_RGB[2]),
  )
  # Ten steps (0.25 m) apart, so the dataset's ~10-step subsequences end on them.
  targets = ((-0.05, 0.10), (-0.05, -0.15), (0.20, -0.15), (0.20, 0.10), (-0.30, -0.15))
  # Two Newton and two line-search iterations: as close to a converged solve as the default 4/4 on the gm
  # dataset's scripts (benchmarks/results/solver_accuracy_cpu.json: MJX within 6.6 mm of the C backend at
  # most, 97 % of episodes within 5 mm; 4/4: 7.2 mm, 97 %; per step the 99th percentile is 2.6 mm against
  # 2.2 mm) and 1.04x its physics steps/s on an H100 at 65536 worlds (world_solvers_nvidia_h100_80gb_hbm3.json).
  # The builder scenes' stacks keep 4/4 (not studied).
  return SceneConfig(name, objects, source, targets, rotation=rotation, iterations=2, ls_iterations=2)


PILE = tuple((-0.42, 0.28 - 0.055 * k) for k in range(12))   # where builder bricks wait


def _builder(name: str, halves, slots, colors) -> SceneConfig:
  """A builder scene: object 0 waits at S, the others in a pile; ``slots`` are (x, y, z) rest poses."""
  source = (-0.30, 0.15)
  positions = [source] + list(PILE[:len(halves) - 1])
  objects = tuple(ObjectSpec(f"{name}{i}", "box", h, positions[i], c)
                  for i, (h, c) in enumerate(zip(halves, colors)))
  return SceneConfig(name, objects, source, tuple((x, z) for x, _, z in slots), rotation=False,
                     max_contact_points=96, max_geom_pairs=24, slots=tuple(slots), paint_targets=False)


def _wb() -> SceneConfig:
  """Wall Builder: three rows in running bond at z = -0.15, built bottom up, left to right.

  Full bricks are 10 x 4 x 5 cm; the middle row is shifted by half a brick and
  closed with half bricks at both ends (as masons do), so no brick overhangs.
  Every slot is on the 2.5 cm action grid from S.
  """
  full, half = (0.05, 0.02, 0.025), (0.025, 0.02, 0.025)
  rows = [[(full, -0.05), (full, 0.05), (full, 0.15)],
          [(half, -0.075), (full, 0.0), (full, 0.10), (half, 0.175)],
          [(full, -0.05), (full, 0.05), (full, 0.15)]]
  halves, slots = [], []
  for r, row in enumerate(rows):
    for h, x in row:
      halves.append(h)
      slots.append((x, h[1] + 2 * h[1] * r, -0.15))
  colors = [OBJECT_RGB[4] if h is full else OBJECT_RGB[2] for h in halves]
  return _builder("wb", halves, slots, colors)


def _pb() -> SceneConfig:
  """Pyramid Builder: four block types, one per layer (4 bases, 3, 2, 1 cap), at z = -0.10.

  Upper layers use narrower blocks, so each type has its own places and the
  order (bottom up) matters.
  """
  widths = (0.05, 0.045, 0.04, 0.035)      # half widths of the four types
  halves, slots, colors = [], [], []
  for layer, n in enumerate((4, 3, 2, 1)):
    for c in range(n):
      halves.append((widths[layer], 0.025, 0.025))
      slots.append((-0.05 + 0.05 * layer + 0.10 * c, 0.025 + 0.05 * layer, -0.10))
      colors.append(OBJECT_RGB[layer])
  return _builder("pb", halves, slots, colors)


def make_scene(name: str = "gm", dof: int | None = None) -> SceneConfig:
  """Returns the scene variant ``name`` (gm, real, wb, pb), optionally forcing 3 or 4 DoF."""
  builders = {"gm": lambda: _gm(True, "gm"), "real": lambda: _gm(False, "real"), "wb": _wb, "pb": _pb}
  if name not in builders:
    raise ValueError(f"unknown scene {name!r}; choose one of {sorted(builders)}")
  scene = builders[name]()
  if dof is not None:
    if dof not in (3, 4):
      raise ValueError(f"dof must be 3 or 4, got {dof}")
    scene = dataclasses.replace(scene, rotation=(dof == 4))
  return scene


def yaw_quat(yaw: float) -> np.ndarray:
  """MuJoCo quaternion (w, x, y, z) of a rotation by ``yaw`` radians about +Y."""
  return np.array([math.cos(yaw / 2), 0.0, math.sin(yaw / 2), 0.0])


def _fmt(v) -> str:
  return " ".join(f"{float(x):.6g}" for x in v)


def build_mjcf(scene: SceneConfig) -> str:
  """The scene's MJCF text."""
  ra = f'rgba="{_fmt(RA_RGB)} 1" contype="0" conaffinity="0"'
  posts = "\n".join(
      f'<geom name="post{i}" type="box" size="0.015 {GANTRY_Y / 2} 0.015" '
      f'pos="{sx * RAIL_X} {GANTRY_Y / 2} {sz * RAIL_HALF_Z}" {ra}/>'
      for i, (sx, sz) in enumerate([(-1, -1), (1, -1), (-1, 1), (1, 1)]))
  rails = "\n".join(
      f'<geom name="rail{i}" type="box" size="0.015 0.015 {RAIL_HALF_Z}" '
      f'pos="{sx * RAIL_X} {GANTRY_Y} 0" {ra}/>' for i, sx in enumerate([-1, 1]))
  x0, z0 = scene.source
  objects = []
  for obj in scene.objects:
    x, z = obj.pos
    if obj.kind == "box":
      geom = f'type="box" size="{_fmt(obj.half)}"'
    else:
      # Upright cylinder; collides with the table (bit 2 of the plane) only.
      geom = f'type="cylinder" size="{obj.half[0]} {obj.half[1]}" zaxis="0 1 0" contype="2" conaffinity="0"'
    objects.append(
        f'<body name="{obj.name}" pos="{x} {obj.half[1]} {z}"><freejoint/>'
        f'<geom name="{obj.name}" {geom} mass="{obj.mass}" rgba="{_fmt(obj.rgb)} 1"/></body>')
  welds = []
  for obj in scene.objects:
    for k in range(scene.grip_yaws):
      q = yaw_quat(k * math.pi / 2)
      welds.append(
          f'<weld name="grip_{obj.name}_{k}" body1="hoist" body2="{obj.name}" '
          f'relpose="0 {-(MAGNET_HALF[1] + obj.half[1])} 0 {_fmt(q)}" active="false" solref="0.04 1"/>')
  custom = []
  if scene.max_contact_points > 0:
    custom.append(f'<numeric name="max_contact_points" data="{scene.max_contact_points}"/>')
  if scene.max_geom_pairs > 0:
    custom.append(f'<numeric name="max_geom_pairs" data="{scene.max_geom_pairs}"/>')
  hoist_y = HOIST_UP + MAGNET_HALF[1]
  return f"""<mujoco model="sats_crane_{scene.name}">
  <compiler angle="radian"/>
  <option timestep="{scene.timestep}" iterations="{scene.iterations}" ls_iterations="{scene.ls_iterations}"
          gravity="0 -9.81 0" cone="{scene.cone}" solver="Newton">
    <flag eulerdamp="disable"/>
  </option>
  <custom>{"".join(custom)}</custom>
  <worldbody>
    <geom name="table" type="plane" size="{TABLE_HALF[0]} {TABLE_HALF[1]} 0.05" zaxis="0 1 0"
          rgba="{_fmt(TABLE_RGB)} 1" contype="3" conaffinity="3"/>
    {posts}
    {rails}
    <body name="bridge" mocap="true" pos="0 {GANTRY_Y} {z0}">
      <geom name="bridge" type="box" size="{RAIL_X} 0.012 0.015" {ra}/>
    </body>
    <body name="trolley" mocap="true" pos="{x0} {GANTRY_Y} {z0}">
      <geom name="trolley" type="box" size="0.035 0.02 0.035" {ra}/>
    </body>
    <body name="hoist" mocap="true" pos="{x0} {hoist_y} {z0}">
      <geom name="magnet" type="box" size="{_fmt(MAGNET_HALF)}" {ra}/>
      <geom name="rod" type="box" size="{_fmt(ROD_HALF)}" pos="0 {MAGNET_HALF[1] + ROD_HALF[1]} 0" {ra}/>
    </body>
    {"".join(objects)}
  </worldbody>
  <equality>
    {"".join(welds)}
  </equality>
</mujoco>
"""


@dataclasses.dataclass(frozen=True)
class SceneModel:
  """A compiled scene and the index tables both backends and the camera need."""
  scene: SceneConfig
  model: mujoco.MjModel
  object_body: np.ndarray       # [n_obj] int: body id of each object
  object_qpos: np.ndarray       # [n_obj] int: qpos address of each free joint
  object_qvel: np.ndarray       # [n_obj] int: qvel address of each free joint
  object_half: np.ndarray       # [n_obj, 3] float: half extents (x, y, z)
  weld_ids: np.ndarray          # [n_obj, grip_yaws] int: equality id per object and yaw
  geom_label: np.ndarray        # [n_geom] uint8: BG / RA / FG
  geom_object: np.ndarray       # [n_geom] int8: object index or -1
  mocap: dict[str, int]         # body name -> mocap index


def compile_scene(scene: SceneConfig) -> SceneModel:
  """Compiles ``scene`` and derives its index tables."""
  model = mujoco.MjModel.from_xml_string(build_mjcf(scene))
  names = [o.name for o in scene.objects]
  body = np.array([model.body(n).id for n in names])
  jnt = model.body_jntadr[body]
  weld = np.array([[model.equality(f"grip_{n}_{k}").id for k in range(scene.grip_yaws)] for n in names])
  label = np.zeros(model.ngeom, np.uint8)
  geom_obj = np.full(model.ngeom, -1, np.int8)
  for g in range(model.ngeom):
    b = model.geom_bodyid[g]
    if b in body:
      label[g] = 2
      geom_obj[g] = int(np.nonzero(body == b)[0][0])
    elif model.geom(g).name != "table":
      label[g] = 1
  mocap = {n: int(model.body_mocapid[model.body(n).id]) for n in ("bridge", "trolley", "hoist")}
  # crane.mocap_poses returns bridge, trolley, hoist in this order.
  assert list(mocap.values()) == [0, 1, 2], mocap
  return SceneModel(
      scene=scene, model=model, object_body=body, object_qpos=model.jnt_qposadr[jnt],
      object_qvel=model.jnt_dofadr[jnt], object_half=np.array([o.half for o in scene.objects]),
      weld_ids=weld, geom_label=label, geom_object=geom_obj, mocap=mocap)
