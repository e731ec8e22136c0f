"""MJCF -> MjModel -> mjx.Model; names resolved to index arrays once; a case written into the model as data.

One scene holds the hand and all three object shapes on a single free body. ``apply_case`` gives the active shape
its size, shrinks the other two to a millimetre inside it, sets mass and inertia, and lowers the sphere mount under
the ground unless the object is a sphere. All of that is array data, so a new batch of cases never recompiles.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.resources
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_grasp import _mjx_compat, c_physics, hand
from mjx_grasp.c_physics import CPhysics
from mjx_grasp.config import SimConfig, check_contact_physics
from mjx_grasp.types import OBJECT_TYPES, GraspCase, ObjectType, object_type_index

#: Size of a shape that is not the active object (m); it sits at the object centre, inside the active shape.
INACTIVE_SIZE = 1e-3
#: How far the sphere mount moves below the ground for boxes and cylinders (m).
MOUNT_PARK_DEPTH = 1.0
#: Physically plausible bounds for any object dimension (m) and mass (kg); tighter sampling ranges live in cases.
SIZE_BOUNDS = (0.005, 0.5)
MASS_BOUNDS = (0.001, 10.0)


def scene_xml() -> str:
  """The packaged scene MJCF as text."""
  return importlib.resources.files("mjx_grasp.assets").joinpath("scene.xml").read_text()


def _apply_sim_options(root: ET.Element, sim: SimConfig) -> None:
  opt = root.find("option")
  opt.set("timestep", repr(float(sim.timestep)))
  opt.set("iterations", str(int(sim.iterations)))
  opt.set("ls_iterations", str(int(sim.ls_iterations)))
  opt.set("integrator", sim.integrator)
  opt.set("cone", sim.cone)
  opt.set("impratio", repr(float(sim.impratio)))
  opt.set("noslip_iterations", str(int(sim.noslip_iterations)))
  opt.find("flag").set("multiccd", "enable" if sim.multiccd else "disable")
  for cls in root.iter("default"):
    if cls.get("class") in ("preshape", "finger_prox", "finger_flex"):
      cls.find("joint").set("armature", repr(float(sim.finger_armature)))
  for pair in root.iter("pair"):
    ground = "ground" in pair.get("geom2")
    mu = sim.friction_ground if ground else sim.friction_hand_object
    pair.set("friction", f"{mu} {mu} 0.005 0.0001 0.0001")
    pair.set("solref", " ".join(repr(float(v)) for v in sim.solref))
    pair.set("solimp", " ".join(repr(float(v)) for v in sim.solimp))


def validate_object(object_type: str, size, mass) -> np.ndarray:
  """Check an object description; returns size as a (3,) array. Raises ValueError naming the field."""
  if object_type not in OBJECT_TYPES:
    raise ValueError(f"object_type must be one of {OBJECT_TYPES}, got {object_type!r}")
  size = np.asarray(size, dtype=float).reshape(-1)
  if size.shape != (3,):
    raise ValueError(f"size must have 3 entries (dimension_1..3), got shape {size.shape}")
  used = {"box": 3, "cylinder": 2, "sphere": 1}[object_type]
  lo, hi = SIZE_BOUNDS
  for k in range(used):
    if not (np.isfinite(size[k]) and lo <= size[k] <= hi):
      raise ValueError(f"size[{k}] (dimension_{k + 1}) of a {object_type} must be in [{lo}, {hi}] m, got {size[k]}")
  mass = float(mass)
  if not (np.isfinite(mass) and MASS_BOUNDS[0] <= mass <= MASS_BOUNDS[1]):
    raise ValueError(f"mass must be in {list(MASS_BOUNDS)} kg, got {mass}")
  return size


def object_inertia(object_type: int, size: jax.Array, mass: jax.Array, inertia_scaling: float) -> jax.Array:
  """Principal inertia (3,) of the object about its centre. Boxes and cylinders are scaled x10 (OI §1.9)."""
  x, y, z = size[0], size[1], size[2]
  box = mass / 12.0 * jnp.stack([y * y + z * z, x * x + z * z, x * x + y * y]) * inertia_scaling
  r, length = size[0], size[1]
  ixx = mass * (3 * r * r + length * length) / 12.0
  cyl = jnp.stack([ixx, ixx, 0.5 * mass * r * r]) * inertia_scaling
  sph = jnp.full((3,), 0.4 * mass * size[0] ** 2)
  return jnp.select([object_type == ObjectType.BOX, object_type == ObjectType.CYLINDER], [box, cyl], sph)


def object_half_height(object_type: jax.Array, size: jax.Array) -> jax.Array:
  """Half of the object's vertical extent (box z/2, cylinder length/2, sphere r)."""
  return jnp.select([object_type == ObjectType.BOX, object_type == ObjectType.CYLINDER], [size[2] / 2, size[1] / 2],
                    size[0])


def object_rest_height(object_type: jax.Array, size: jax.Array) -> jax.Array:
  """Height of the object centre at rest: on the ground, or a sphere in the 5-degree mount."""
  sphere_z = hand.MOUNT_CENTER_HEIGHT + size[0] / np.cos(hand.MOUNT_SLOPE_RAD)
  return jnp.where(object_type == ObjectType.SPHERE, sphere_z, object_half_height(object_type, size))


#: ``pairs`` choices of load_mj_model.
PAIR_SETS = ("all", "object")


def inactive_geoms(object_type: str) -> frozenset[str]:
  """Geoms that can never touch anything when ``object_type`` is the object: the other two shapes, shrunk inside
  it, and the sphere mount unless the object is a sphere (it is parked below the ground)."""
  shapes = dict(zip(OBJECT_TYPES, hand.OBJECT_GEOMS))
  out = {g for t, g in shapes.items() if t != object_type}
  if object_type != "sphere":
    out |= set(hand.MOUNT_GEOMS)
  return frozenset(out)


def load_mj_model(object_type: str = "box", size=None, mass: float = 0.25, sim: SimConfig | None = None,
                  pairs: str = "all", impl: str = "jax") -> mujoco.MjModel:
  """The MuJoCo C model of the scene for one object (its shape active, the other two shrunk, mount placed).

  Args:
    object_type: "box", "cylinder" or "sphere".
    size: (3,) dimensions as in the test-case CSV (box x, y, z | cylinder r, length | sphere r); a mid-range
      default when None.
    mass: kg.
    sim: timestep, solver and friction settings.
    pairs: "all" keeps every ``<pair>`` of the scene (the model the batched MJX scene is built from); "object" keeps
      only the pairs that can touch for this object type (no pair with a geom of ``inactive_geoms``), which gives
      the same motion with fewer colliders.
    impl: the scene as implementation ``impl`` ("jax" or "warp") collides it: MJX-JAX collides the cylinder as a
      16-sided convex mesh prism, MuJoCo Warp as a primitive cylinder (see ``build``).
  """
  if pairs not in PAIR_SETS:
    raise ValueError(f"pairs must be one of {PAIR_SETS}, got {pairs!r}")
  if impl not in PHYSICS_IMPLS:
    raise ValueError(f"impl must be one of {PHYSICS_IMPLS}, got {impl!r}")
  return _load(object_type, size, mass, sim, pairs_of=object_type if pairs == "object" else None, impl=impl)


#: The implementations a scene can be built for: MJX-JAX, MuJoCo Warp and MuJoCo C (``c_physics``, CPU only).
PHYSICS_IMPLS = ("jax", "warp", "c")
#: The ones "auto" in SimConfig.impl chooses from on a GPU (by agreement with MuJoCo C, then by the measured table).
AUTO_IMPLS = ("jax", "warp")
#: Hold-outcome agreement (%) of each GPU implementation with MuJoCo C, the reference, per object type: the scripted
#: grasp on the authors' 240 cases, paper rule, dt 1/240, the default contact physics (``benchmarks.agreement``,
#: 2026-12-24; docs/performance.md, "Against MuJoCo C").
AGREEMENT_WITH_C: dict[str, dict[str, float]] = {
    "warp": {"box": 96.2, "cylinder": 100.0, "sphere": 98.8},
    "jax": {"box": 91.2, "cylinder": 88.8, "sphere": 98.8},
}
#: The least agreement with MuJoCo C at which "auto" chooses an implementation for an object type.
AGREEMENT_BOUND = 95.0


def _load(object_type: str, size, mass: float, sim: SimConfig | None, pairs_of: str | None,
          impl: str = "jax") -> mujoco.MjModel:
  """load_mj_model, keeping only the pairs that can touch for object type ``pairs_of`` (None: every pair)."""
  sim = sim or SimConfig()
  if size is None:
    size = {"box": (0.07, 0.07, 0.18), "cylinder": (0.04, 0.18, 0.0), "sphere": (0.0725, 0.0, 0.0)}.get(
        object_type, (0.07, 0.07, 0.18))
  size = validate_object(object_type, size, mass)
  t = object_type_index(object_type)
  root = ET.fromstring(scene_xml())
  _apply_sim_options(root, sim)
  if pairs_of is not None:
    _keep_pairs_of(root, pairs_of)
  geoms = {g.get("name"): g for g in root.iter("geom")}
  tiny = INACTIVE_SIZE
  box_half = size / 2 if t == ObjectType.BOX else np.full(3, tiny)
  geoms["object_box"].set("size", " ".join(map(repr, box_half.tolist())))
  geoms["object_sphere"].set("size", repr(float(size[0] if t == ObjectType.SPHERE else tiny)))
  mesh = next(m for m in root.iter("mesh") if m.get("name") == "unit_cylinder")
  if sim.cylinder_sides != len(mesh.get("vertex").split()) // 6:  # the scene's prism has 2 rings of 3-vectors
    mesh.set("vertex", " ".join(map(repr, prism_vertices(sim.cylinder_sides).ravel().tolist())))
  cyl_scale = (size[0], size[0], size[1]) if t == ObjectType.CYLINDER else (tiny, tiny, tiny)
  mesh.set("scale", " ".join(map(repr, map(float, cyl_scale))))
  if impl in ("warp", "c"):
    # MuJoCo C collides a primitive cylinder with every shape. A Warp model's mesh vertices are shared by every
    # world, so no case could give the mesh its size; a primitive cylinder's size is per-world data (geom_size:
    # radius, half-length).
    cyl = geoms["object_cylinder"]
    cyl.attrib.pop("mesh", None)
    cyl.set("type", "cylinder")
    cyl.set("size", f"{float(cyl_scale[0])!r} {float(cyl_scale[2]) / 2!r}")
  if t != 2:
    for name in hand.MOUNT_GEOMS:
      p = np.array(geoms[name].get("pos").split(), float)
      p[2] -= MOUNT_PARK_DEPTH
      geoms[name].set("pos", " ".join(map(repr, p.tolist())))
  body = next(b for b in root.iter("body") if b.get("name") == "object")
  inertia = np.asarray(object_inertia(t, jnp.asarray(size), jnp.asarray(mass), sim.inertia_scaling))
  body.find("inertial").set("mass", repr(float(mass)))
  body.find("inertial").set("diaginertia", " ".join(map(repr, inertia.tolist())))
  z = float(object_rest_height(t, jnp.asarray(size)))
  body.set("pos", f"{hand.OBJECT_XY[0]} {hand.OBJECT_XY[1]} {z}")
  return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def prism_vertices(sides: int) -> np.ndarray:
  """(2 * sides, 3) vertices of the unit prism (radius 1 at the corners, length 1 along z, centred) that stands for
  the cylinder under MJX-JAX; the scene's mesh is the one of 16 sides."""
  a = 2 * np.pi * np.arange(sides) / sides
  ring = np.stack([np.cos(a), np.sin(a)], axis=1)
  return np.concatenate([np.hstack([ring, np.full((sides, 1), z)]) for z in (-0.5, 0.5)])


def _keep_pairs_of(root: ET.Element, object_type: str) -> None:
  """Remove every ``<pair>`` with a geom that cannot touch anything when ``object_type`` is the object."""
  idle = inactive_geoms(object_type)
  for contact in root.iter("contact"):
    for p in [p for p in contact if p.tag == "pair" and {p.get("geom1"), p.get("geom2")} & idle]:
      contact.remove(p)


def _mount_positions() -> np.ndarray:
  """(4, 3) board positions at their true place, from the scene MJCF (a compiled model may have them lowered)."""
  geoms = {g.get("name"): g for g in ET.fromstring(scene_xml()).iter("geom")}
  return np.array([[float(v) for v in geoms[n].get("pos").split()] for n in hand.MOUNT_GEOMS])


def _unit_cylinder(vert: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Unit-radius, unit-length vertices and the axis mask (1 along the cylinder axis) of a scaled prism.

  The compiler may turn a mesh to its principal axes, and which axis comes first depends on the scale, so the
  cylinder axis is found from the vertices (half-length 0.5 against radius 1 in the unit mesh).
  """
  extent = np.abs(vert).max(axis=0)
  radius = extent.max()
  axis_mask = (extent < 0.75 * radius).astype(np.float64)
  # Divide the axis by its full length and the radial axes by the radius.
  return vert / np.where(axis_mask > 0, 2 * extent, radius), axis_mask


@dataclasses.dataclass(frozen=True)
class HandIndex:
  """Static index arrays resolved from names once (numpy, never traced)."""

  wrist_qpos: np.ndarray  # (6,)
  wrist_dof: np.ndarray  # (6,)
  finger_qpos: np.ndarray  # (3, 3) per finger: proximal, flex, distal
  preshape_qpos: np.ndarray  # (2,)
  object_qpos: int  # start of the free joint's 7 qpos
  object_dof: int  # start of its 6 dofs
  wrist_act: np.ndarray  # (6,)
  finger_act: np.ndarray  # (3, 3)
  preshape_act: np.ndarray  # (2,)
  pad_geoms: np.ndarray  # (7,)
  pad_frame_bodies: np.ndarray  # (7,)
  object_geoms: np.ndarray  # (3,) box, cylinder, sphere
  mount_geoms: np.ndarray  # (4,)
  object_body: int
  shell_body: int
  cylinder_mesh: int
  #: (7, 3) start address in sensordata of each pad-vs-object-shape contact sensor
  pad_sensor_adr: np.ndarray
  sensor_slots: int
  #: sensordata addresses of the "found" fields of object-ground and object-mount sensors
  support_found_adr: np.ndarray
  #: (nvert, 3) unit-cylinder vertices in the geom frame, and the per-axis role: 1 along the axis, 0 radial
  cyl_unit_vert: np.ndarray
  cyl_axis_mask: np.ndarray
  mount_pos: np.ndarray  # (4, 3) board positions as in the MJCF


def hand_index(m: mujoco.MjModel) -> HandIndex:
  def jid(name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

  def ids(kind, names):
    out = np.array([mujoco.mj_name2id(m, kind, n) for n in names])
    if (out < 0).any():
      raise ValueError(f"names missing from the model: {[n for n, i in zip(names, out) if i < 0]}")
    return out

  J, A, G, B, S = (mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_GEOM,
                   mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_SENSOR)
  wj = ids(J, hand.WRIST_JOINTS)
  fj = ids(J, [n for f in hand.FINGER_JOINTS for n in f]).reshape(3, 3)
  pj = ids(J, hand.PRESHAPE_JOINTS)
  obj_j = jid("object")
  sens = np.array([[ids(S, [f"{p}-{o}"])[0] for o in hand.OBJECT_GEOMS] for p in hand.PAD_GEOMS])
  slots = int(m.sensor_dim[sens[0, 0]] // 13)
  support = ids(S, ["object-ground", "object_cylinder-ground", "object_sphere-ground"]
                + [f"object_sphere-{g}" for g in hand.MOUNT_GEOMS])
  cyl_geom = ids(G, ["object_cylinder"])[0]
  mesh_id = int(m.geom_dataid[cyl_geom])
  adr, num = m.mesh_vertadr[mesh_id], m.mesh_vertnum[mesh_id]
  unit, axis_mask = _unit_cylinder(np.asarray(m.mesh_vert[adr:adr + num], dtype=np.float64))
  mount = ids(G, hand.MOUNT_GEOMS)
  return HandIndex(
      wrist_qpos=m.jnt_qposadr[wj], wrist_dof=m.jnt_dofadr[wj], finger_qpos=m.jnt_qposadr[fj],
      preshape_qpos=m.jnt_qposadr[pj], object_qpos=int(m.jnt_qposadr[obj_j]), object_dof=int(m.jnt_dofadr[obj_j]),
      wrist_act=ids(A, hand.WRIST_JOINTS), finger_act=ids(A, [n for f in hand.FINGER_JOINTS for n in f]).reshape(3, 3),
      preshape_act=ids(A, hand.PRESHAPE_JOINTS), pad_geoms=ids(G, hand.PAD_GEOMS),
      pad_frame_bodies=ids(B, hand.PAD_FRAME_BODIES), object_geoms=ids(G, hand.OBJECT_GEOMS), mount_geoms=mount,
      object_body=int(ids(B, ["object"])[0]), shell_body=int(ids(B, ["shell"])[0]), cylinder_mesh=mesh_id,
      pad_sensor_adr=m.sensor_adr[sens], sensor_slots=slots, support_found_adr=m.sensor_adr[support],
      cyl_unit_vert=unit, cyl_axis_mask=axis_mask, mount_pos=_mount_positions(),
  )


@dataclasses.dataclass(frozen=True)
class Scene:
  """Everything static about the simulated scene: the C model, its MJX copy and the name indices."""

  mj_model: mujoco.MjModel
  mjx_model: mjx.Model
  index: HandIndex
  sim: SimConfig
  #: None: every object type's colliders; else the scene of that type alone (see ``build``).
  object_type: str | None = None
  #: The implementation the scene runs on: "jax" or "warp" (``sim.impl`` resolved).
  impl: str = "jax"
  #: Warp only: the initial Data every reset starts from, its buffers sized for the worlds of ``build``.
  warp_data: mjx.Data | None = None
  #: MuJoCo C only: the host stepping of each case's C model (``c_physics.CPhysics``); ``mjx_model`` is then the
  #: MJX-JAX model whose Data the env carries.
  c_physics: CPhysics | None = None

  @property
  def host_physics(self) -> bool:
    """Whether the physics steps on the host, in callbacks from the compiled programs (MuJoCo C): a program still
    running when the interpreter exits would call back into a finalizing Python, so callers let it end first."""
    return self.c_physics is not None


#: Worlds a Warp scene is sized for when its builder does not say (``build``'s ``worlds``).
DEFAULT_WARP_WORLDS = 8192


def resolve_impl(sim: SimConfig, object_type: str | None = None, worlds: int | None = None) -> str:
  """The implementation ``sim.impl`` names: "jax", "warp" or "c". "auto" follows the measurements:
  - JAX on the CPU: "c", MuJoCo C itself (the reference, and on the CPU the fastest);
  - a CUDA GPU with MuJoCo Warp: of the implementations that agree with MuJoCo C on at least ``AGREEMENT_BOUND`` % of
    hold outcomes for this object type (None: every type; ``AGREEMENT_WITH_C``), the faster by the package's table of
    measured rates (``impl_table.json``, written by ``benchmarks/physics.py``) at the batch size nearest ``worlds``;
    "warp" with noslip (the one GPU implementation with a noslip solver);
  - anything else (a GPU without MuJoCo Warp, another accelerator): "jax"."""
  if sim.impl in PHYSICS_IMPLS:
    return sim.impl
  if sim.impl != "auto":
    raise ValueError(f"sim.impl must be one of {PHYSICS_IMPLS + ('auto',)}, got {sim.impl!r}")
  backend = jax.default_backend()
  if backend == "cpu":
    return "c"
  if backend != "gpu" or not warp_available():
    return "jax"
  if sim.noslip_iterations > 0:
    return "warp"
  return faster_impl(object_type, worlds or DEFAULT_WARP_WORLDS, agreeing_impls(object_type))


def agreeing_impls(object_type: str | None) -> tuple[str, ...]:
  """The GPU implementations (``AUTO_IMPLS``) whose agreement with MuJoCo C reaches ``AGREEMENT_BOUND`` for
  ``object_type`` (None: for every type)."""
  types = OBJECT_TYPES if object_type is None else (object_type,)
  return tuple(i for i in AUTO_IMPLS if all(AGREEMENT_WITH_C[i][t] >= AGREEMENT_BOUND for t in types))


def warp_available() -> bool:
  """MuJoCo Warp (``warp-lang``, the ``warp`` extra) is installed."""
  import importlib.util

  return importlib.util.find_spec("warp") is not None


def impl_table() -> dict:
  """The measured physics rates behind ``sim.impl = "auto"``: ``{"rates": {object_type: {impl: {batch: steps/s}}},
  "card": ..., "date": ...}``; object_type "all" is the scene of every object type."""
  import json

  path = importlib.resources.files("mjx_grasp.assets").joinpath("impl_table.json")
  return json.loads(path.read_text()) if path.is_file() else {"rates": {}}


def faster_impl(object_type: str | None, worlds: int, impls: tuple[str, ...] = AUTO_IMPLS) -> str:
  """Of ``impls`` (GPU implementations), the one with the higher measured rate for ``object_type`` (None: every type)
  at the table's batch size nearest ``worlds`` (log scale). A scene of one type the table does not list takes the
  rates of the scene of every type (the same shapes, more colliders). One implementation is returned as it is; with
  several, the first ("jax", the SimConfig default) when the table lacks any of them."""
  if not impls:
    raise ValueError("impls must name at least one implementation")
  if len(impls) == 1:
    return impls[0]
  fallback = impls[0]
  table = impl_table().get("rates", {})
  rates = table.get(object_type or "all") or table.get("all", {})
  if not all(i in rates and rates[i] for i in impls):
    return fallback
  batches = sorted(set.intersection(*({int(b) for b in rates[i]} for i in impls)))
  if not batches:
    return fallback
  b = min(batches, key=lambda b: abs(np.log(b) - np.log(max(worlds, 1))))
  return max(impls, key=lambda i: float(rates[i][str(b)]))


def build(sim: SimConfig | None = None, object_type: str | None = None, worlds: int | None = None) -> Scene:
  """Build the scene for the MJX implementation named in ``sim.impl``.

  Args:
    sim: timestep, solver and friction settings.
    object_type: None for the scene of every object type (each case chooses its shape). An object type gives the
      scene of that type alone: the same bodies, geoms and sensors, without the colliders of the shapes that cannot
      touch (``inactive_geoms``); fewer colliders per physics step, so only cases of that type may be applied.
    worlds: Warp only: how many worlds (envs, over all models) one batched physics call holds. MuJoCo Warp keeps
      the contacts of every world of a call in one buffer; it is sized ``worlds * sim.warp_contacts_per_world``.
      A call with more worlds, or a world with more contacts or constraint rows than the buffers hold, is flagged
      as an overflow by the env (``EnvState.overflow``), never silently truncated. None: ``DEFAULT_WARP_WORLDS``.

  With ``impl = "warp"`` the cylinder is a primitive cylinder (MJX-JAX collides a 16-sided mesh prism, because it
  has no cylinder-box collider; Warp's mesh vertices cannot take a per-world size).
  """
  sim = sim or SimConfig()
  if object_type is not None and object_type not in OBJECT_TYPES:
    raise ValueError(f"object_type must be None or one of {OBJECT_TYPES}, got {object_type!r}")
  if worlds is not None and int(worlds) < 1:
    raise ValueError(f"worlds must be a positive number of envs, got {worlds!r}")
  impl = resolve_impl(sim, object_type, worlds)
  check_contact_physics(sim, impl)
  if impl == "warp" and not warp_available():
    raise ValueError("sim.impl = 'warp' needs MuJoCo Warp: pip install 'mjx_grasp[warp]' (and a CUDA GPU for speed)")
  if impl == "c":
    c_physics.check_backend()
    m = _load("sphere", None, 0.25, sim, pairs_of=object_type, impl="jax")
    load = functools.partial(_load, sim=sim, pairs_of=object_type, impl="c")
    return Scene(mj_model=m, mjx_model=mjx.put_model(m, impl="jax"), index=hand_index(m), sim=sim,
                 object_type=object_type, impl="c", c_physics=c_physics.CPhysics(load))
  # The sphere model carries the mount at its true place; apply_case lowers it for the other shapes.
  m = _load("sphere", None, 0.25, sim, pairs_of=object_type, impl=impl)
  idx = hand_index(m)
  if impl == "jax":
    mx = mjx.put_model(m, impl="jax")
    # MJX collides the convex hull it built, whose vertex order need not match mesh_vert: scale that copy.
    vert = _mjx_compat.mesh_vertices(mx, idx.cylinder_mesh)
    if vert is not None:  # None in the scene of a box or sphere alone: the cylinder never collides there
      unit, mask = _unit_cylinder(np.asarray(vert, np.float64))
      idx = dataclasses.replace(idx, cyl_unit_vert=unit, cyl_axis_mask=mask)
    check_sensor_slots(m, idx, _mjx_compat.contacts_per_pair(m))
    return Scene(mj_model=m, mjx_model=mx, index=idx, sim=sim, object_type=object_type)
  worlds = int(worlds or DEFAULT_WARP_WORLDS)
  mx = _mjx_compat.quiet_solver_limits(
      mjx.put_model(m, impl="warp", graph_mode=_mjx_compat.warp_graph_mode(sim.warp_graph_mode)))
  mx = _mjx_compat.with_solver_conditional(mx, sim.warp_solver_conditional)
  data = mjx.make_data(m, impl="warp", naconmax=worlds * sim.warp_contacts_per_world,
                       njmax=sim.warp_constraints_per_world)
  return Scene(mj_model=m, mjx_model=mx, index=idx, sim=sim, object_type=object_type, impl="warp", warp_data=data)


def check_sensor_slots(m: mujoco.MjModel, idx: HandIndex, per_pair: dict[frozenset, int]) -> None:
  """Every pad-object pair must fit its contact sensor: a pair with more contacts than slots would lose some.

  Args:
    per_pair: contacts the engine can report per geom pair (``_mjx_compat.contacts_per_pair``).

  Raises:
    ValueError: naming the pair, its contact count and the sensor's slots.
  """
  for p in idx.pad_geoms:
    for o in idx.object_geoms:
      n = per_pair.get(frozenset((int(p), int(o))), 0)
      if n > idx.sensor_slots:
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in (p, o)]
        raise ValueError(f"contact sensor {names[0]}-{names[1]}: the collider reports up to {n} contacts but the "
                         f"sensor has {idx.sensor_slots} slots (num); raise num in the MJCF to at least {n}")


def apply_case(scene: Scene, case: GraspCase) -> mjx.Model:
  """The MJX model for one case (traced; vmap over cases outside). Only data fields change."""
  mx, idx = scene.mjx_model, scene.index
  t = case.object_type
  size = case.size.astype(jnp.float32)
  tiny = INACTIVE_SIZE
  box_half = jnp.where(t == ObjectType.BOX, size / 2, tiny)
  sph_r = jnp.where(t == ObjectType.SPHERE, size[0], tiny)
  geom_size = mx.geom_size
  geom_size = geom_size.at[idx.object_geoms[0]].set(box_half)
  geom_size = geom_size.at[idx.object_geoms[2]].set(jnp.array([1.0, 0.0, 0.0]) * sph_r)
  warp = scene.impl == "warp"
  if warp:
    # A primitive cylinder: (radius, half-length).
    cyl = t == ObjectType.CYLINDER
    cyl_r, cyl_half = jnp.where(cyl, size[0], tiny), jnp.where(cyl, size[1] / 2, tiny)
    geom_size = geom_size.at[idx.object_geoms[1]].set(jnp.stack([cyl_r, cyl_half, jnp.float32(0.0)]))
    cyl_extent = jnp.stack([cyl_r, cyl_r, cyl_half])
    cyl_rbound = jnp.linalg.norm(cyl_extent[1:])
  else:
    # Cylinder: radial axes scale by r, the axis by the length (the unit mesh has length 1 along its axis).
    mask = jnp.asarray(idx.cyl_axis_mask, jnp.float32)
    cyl_scale = jnp.where(t == ObjectType.CYLINDER, mask * size[1] + (1 - mask) * size[0], tiny)
    vert = jnp.asarray(idx.cyl_unit_vert, jnp.float32) * cyl_scale
    cyl_extent = jnp.max(jnp.abs(vert), axis=0)
    cyl_rbound = jnp.max(jnp.linalg.norm(vert, axis=1))
  rbound = mx.geom_rbound
  rbound = rbound.at[idx.object_geoms[0]].set(jnp.linalg.norm(box_half))
  rbound = rbound.at[idx.object_geoms[1]].set(cyl_rbound)
  rbound = rbound.at[idx.object_geoms[2]].set(sph_r)
  # Local bounding boxes (centre 0, half extents): Warp's broadphase reads them.
  half = jnp.stack([box_half, cyl_extent, jnp.full(3, sph_r)])
  aabb = mx.geom_aabb
  if aabb.ndim == 3:  # Warp: (ngeom, 2, 3) centre, half extents
    aabb = aabb.at[idx.object_geoms, 0].set(0.0).at[idx.object_geoms, 1].set(half)
  else:  # MJX-JAX: (ngeom, 6)
    aabb = aabb.at[idx.object_geoms, :3].set(0.0).at[idx.object_geoms, 3:].set(half)
  mount_dz = jnp.where(t == ObjectType.SPHERE, 0.0, -MOUNT_PARK_DEPTH)
  geom_pos = mx.geom_pos.at[idx.mount_geoms].set(
      jnp.asarray(idx.mount_pos, jnp.float32) + jnp.array([0.0, 0.0, 1.0]) * mount_dz)
  inertia = object_inertia(t, size, case.mass, scene.sim.inertia_scaling)
  # The constraint solver scales each contact's regularization by the inverse weights of its two bodies at qpos0
  # (MuJoCo's body_invweight0; dof_invweight0 per dof), which MuJoCo computes when it compiles a model. The object is
  # a free body with its centre of mass at its origin and principal axes along its frame, so its weights are 1 / mass
  # (translation) and the mean of 1 / inertia (rotation), as MuJoCo C computes them for the case's own model.
  weights = jnp.stack([1.0 / case.mass, jnp.mean(1.0 / inertia)])
  dof = idx.object_dof
  mx = mx.replace(
      geom_size=geom_size, geom_rbound=rbound, geom_pos=geom_pos, geom_aabb=aabb,
      body_mass=mx.body_mass.at[idx.object_body].set(case.mass),
      body_inertia=mx.body_inertia.at[idx.object_body].set(inertia),
      body_invweight0=mx.body_invweight0.at[idx.object_body].set(weights),
      dof_invweight0=mx.dof_invweight0.at[dof:dof + 6].set(jnp.repeat(weights, 3)),
  )
  if warp or scene.object_type not in (None, "cylinder"):
    return mx  # no cylinder mesh in a Warp scene; in a box or sphere scene it takes part in no collision
  return _mjx_compat.with_mesh_vertices(mx, idx.cylinder_mesh, vert)


def place_world_geoms(scene: Scene, mx: mjx.Model, d: mjx.Data) -> mjx.Data:
  """``d`` with the poses of the case's world geoms (the sphere mount's boards) taken from ``mx`` (``apply_case``).

  MuJoCo Warp treats geoms of the world body as static: it computes their ``geom_xpos`` once, in ``make_data``, and
  its kinematics never rewrites them, so a per-world ``geom_pos`` of a world geom does not move it. The scene's data
  is made from the sphere model, whose mount stands at its true place; without this, the boards that ``apply_case``
  parks under the ground for boxes and cylinders stay in place under Warp, and the palm (which has contact pairs with
  them) rests on them whenever the hand is low. The world frame is the identity, so a world geom's pose is its
  ``geom_pos``. MJX-JAX recomputes every geom pose in its kinematics; ``d`` is returned unchanged there.
  """
  if scene.impl != "warp":
    return d
  mount = jnp.asarray(scene.index.mount_geoms)
  return d.replace(geom_xpos=d.geom_xpos.at[mount].set(mx.geom_pos[mount]))


def case_from_object(object_type: str, size, mass: float, wrist_error=(0, 0, 0, 0, 0, 0)) -> GraspCase:
  """A single GraspCase from plain values (validated)."""
  size = validate_object(object_type, size, mass)
  return GraspCase(
      object_type=jnp.int32(object_type_index(object_type)), size=jnp.asarray(size, jnp.float32),
      mass=jnp.float32(mass), wrist_error=jnp.asarray(wrist_error, jnp.float32), wrist_case=jnp.int32(-1),
      case_id=jnp.int32(-1))


#: Largest MJX-JAX batch (envs stepped together) seen to run on the CPU under jaxlib before 0.11. Those versions run
#: a batched LAPACK call (MJX-JAX's Cholesky factorizations) by fanning the batch out over XLA's CPU thread pool and
#: waiting inside that pool; when several such calls run at once every worker can end up waiting, and the program
#: never returns (on 2 cores, jaxlib 0.10.2: the test step of 128 or 240 cases hung, of 64 ran). jaxlib 0.11 (Python
#: 3.12 and later) runs the batch inline.
CPU_LAPACK_SAFE_BATCH = 64


def cpu_lapack_warning(batch: int, impl: str, backend: str, jaxlib_version: str) -> str | None:
  """A warning for an MJX-JAX batch that may hang on the CPU under jaxlib before 0.11 (see
  :data:`CPU_LAPACK_SAFE_BATCH`), or None."""
  try:
    major_minor = tuple(int(p) for p in jaxlib_version.split(".")[:2])
  except ValueError:
    return None
  if backend != "cpu" or impl != "jax" or major_minor >= (0, 11) or batch <= CPU_LAPACK_SAFE_BATCH:
    return None
  return (f"WARNING: {batch} envs in one MJX-JAX batch on the CPU with jaxlib {jaxlib_version}: jaxlib before 0.11 "
          f"can deadlock its CPU thread pool in batched Cholesky factorizations above about "
          f"{CPU_LAPACK_SAFE_BATCH} envs (the run then stops making progress without an error). Use Python 3.12+ with "
          "jax 0.11, or fewer models, envs per model (sac.num_envs) or test cases (--test-cases)")
