"""Per-pad reduced contacts and the observation vectors of the sensing frameworks (SPEC §3, OI §1.6, §4.1), each
alone (``observation``) or several in one padded layout (``Layout``).

Contacts come from the MJCF contact sensors (pad vs each object shape, ``mindist`` slots with found, force, pos,
normal and tangent), which MJX-JAX and MuJoCo Warp both fill. Only contacts with the object count (the original
counted any body; docs/fidelity.md). MJX-JAX's colliders report at most 4 contacts per pad-object pair (box-box and
box-mesh 4, box-sphere 1) and every sensor has 4 slots, so none is dropped; ``model.build`` checks this.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp.config import SensingConfig
from mjx_grasp.types import SENSING_FRAMEWORKS, Contacts

#: Values per contact-sensor slot: found, force (3), pos (3), normal (3), tangent (3).
SLOT_SIZE = 13
_EPS = 1e-9


def _safe_normalize(v: jax.Array, axis: int = -1) -> jax.Array:
  n2 = jnp.sum(v * v, axis=axis, keepdims=True)
  ok = n2 > _EPS**2
  return jnp.where(ok, v / jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)


def pad_contacts(sensordata: jax.Array, pad_sensor_adr: np.ndarray, num_slots: int, pad_xmat: jax.Array) -> Contacts:
  """Reduce the contact sensors of one env to one contact per pad (world frame).

  Args:
    sensordata: (nsensordata,) MJX ``Data.sensordata``.
    pad_sensor_adr: (7, S) static start addresses of each pad's sensors (S object shapes).
    num_slots: contacts per sensor.
    pad_xmat: (7, 3, 3) world orientation of each pad's frame body; its x axis fixes the tangent basis.

  Returns:
    Contacts with pos/normal the force-weighted means, force the sum (force the pad applies to the object), and
    force_local = [normal, tangent 1, tangent 2] components in a frame built from the normal and the pad's axis.
  """
  offs = pad_sensor_adr[..., None, None] + (np.arange(num_slots) * SLOT_SIZE)[:, None] + np.arange(SLOT_SIZE)
  raw = sensordata[offs]  # (7, S, slots, 13)
  found = raw[..., 0]
  valid = jnp.arange(num_slots) < found  # (7, S, slots)
  f_c, pos, nrm, tan = raw[..., 1:4], raw[..., 4:7], raw[..., 7:10], raw[..., 10:13]
  bitan = jnp.cross(nrm, tan)
  # Sensor frame rows are (normal from pad to object, tangent, normal x tangent): world force on the object.
  f_w = f_c[..., 0:1] * nrm + f_c[..., 1:2] * tan + f_c[..., 2:3] * bitan
  f_w = jnp.where(valid[..., None], f_w, 0.0)
  mag = jnp.linalg.norm(f_w + _EPS, axis=-1) * valid
  # Weight by force; a touching slot with zero force still counts a little so geometry is defined.
  w = (mag + 1e-6) * valid
  w = w.reshape(w.shape[0], -1)
  wsum = jnp.sum(w, axis=1, keepdims=True)
  wn = w / jnp.where(wsum > 0, wsum, 1.0)
  flat = lambda x: x.reshape(x.shape[0], -1, 3)
  p = jnp.einsum("pk,pkd->pd", wn, flat(jnp.where(valid[..., None], pos, 0.0)))
  n = _safe_normalize(jnp.einsum("pk,pkd->pd", wn, flat(jnp.where(valid[..., None], nrm, 0.0))))
  force = jnp.sum(flat(f_w), axis=1)
  active = jnp.any(valid.reshape(valid.shape[0], -1), axis=1)
  local = force_in_contact_frame(force, n, pad_xmat[:, :, 0])
  zero = lambda x: jnp.where(active[:, None], x, 0.0)
  return Contacts(pos=zero(p), normal=zero(n), force=zero(force), force_local=zero(local), active=active)


def force_in_contact_frame(force: jax.Array, normal: jax.Array, pad_axis: jax.Array) -> jax.Array:
  """Components [f.n, f.t1, f.t2] with t1 the pad's long axis projected off the normal and t2 = n x t1.

  Unlike the original's shortest-arc frame from world x, this basis turns with the hand, not the world.
  """
  t1 = _safe_normalize(pad_axis - jnp.sum(pad_axis * normal, -1, keepdims=True) * normal)
  t2 = jnp.cross(normal, t1)
  return jnp.stack([jnp.sum(force * normal, -1), jnp.sum(force * t1, -1), jnp.sum(force * t2, -1)], axis=-1)


def empty_window(num_pads: int = 7) -> Contacts:
  """Running sums for a time average of contacts (see accumulate / window_mean)."""
  z = jnp.zeros((num_pads, 3))
  return Contacts(pos=z, normal=z, force=z, force_local=z, active=jnp.zeros((num_pads,)))


def accumulate(acc: Contacts, c: Contacts, weight: jax.Array) -> Contacts:
  """Add one substep's contacts with weight 0 or 1 to the running sums (``active`` counts touching samples)."""
  on = c.active.astype(jnp.float32) * weight
  return Contacts(pos=acc.pos + c.pos * on[:, None], normal=acc.normal + c.normal * on[:, None],
                  force=acc.force + c.force * weight, force_local=acc.force_local + c.force_local * weight,
                  active=acc.active + on)


def window_mean(acc: Contacts, num_samples: int) -> Contacts:
  """Time average over a window of ``num_samples`` substeps.

  Geometry is averaged over the substeps where the pad touched; force over all substeps (0 when apart); a pad is
  active if it touched at any substep of the window.
  """
  cnt = jnp.maximum(acc.active, 1.0)[:, None]
  active = acc.active > 0
  keep = active[:, None]
  return Contacts(pos=jnp.where(keep, acc.pos / cnt, 0.0), normal=_safe_normalize(acc.normal / cnt),
                  force=acc.force / num_samples, force_local=acc.force_local / num_samples, active=active)


def to_shell_frame(c: Contacts, shell_pos: jax.Array, shell_mat: jax.Array) -> Contacts:
  """Positions and normals in the shell frame (every contact transformed in full: no OI §1.6 translation bug)."""
  pos = (c.pos - shell_pos) @ shell_mat
  nrm = c.normal @ shell_mat
  keep = c.active[:, None]
  return dataclasses.replace(c, pos=jnp.where(keep, pos, 0.0), normal=jnp.where(keep, nrm, 0.0))


# Observation bounds (OI §4.1): (low, high) per variable.
PROX_BOUNDS = (-0.01, 3.0)
DIST_BOUNDS = (-0.01, 0.6)
PRESHAPE_BOUNDS = (0.0, np.pi / 2)
FINGER_NORMAL_BOUNDS = (np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]))
PALM_NORMAL_BOUNDS = (np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 1.0]))
FINGER_POS_BOUNDS = (np.array([-0.2, -0.3, 0.05]), np.array([0.2, 0.3, 0.3]))
PALM_POS_BOUNDS = (np.array([-0.095, -0.072, 0.04]), np.array([0.095, 0.072, 0.10]))
FORCE_BOUNDS = (-20.0, 20.0)


def _scale(x: jax.Array, lo, hi) -> jax.Array:
  lo, hi = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
  return (jnp.clip(x, lo, hi) - lo) / (hi - lo)


#: Values of each force channel in a pad block.
FORCE_SIZES = {"full": 3, "normal": 1, "binary": 1, "none": 0}


@dataclasses.dataclass(frozen=True)
class Channels:
  """Which channels each pad block carries; resolved from a SensingConfig once (static)."""

  normals: bool
  positions: bool
  force: str  # "full" (3), "normal" (1), "binary" (1) or "none" (0)
  force_noise_std: float
  position_quantization: float

  @property
  def block_size(self) -> int:
    return 3 * self.normals + 3 * self.positions + FORCE_SIZES[self.force]

  @property
  def obs_size(self) -> int:
    return 7 + 7 * self.block_size


def channels(cfg: SensingConfig) -> Channels:
  """Resolve a sensing config to channels: full (70), normal (56), binary (56), none (7) by default."""
  geometric = cfg.framework != "none"
  return Channels(
      normals=geometric if cfg.normals is None else bool(cfg.normals),
      positions=geometric if cfg.positions is None else bool(cfg.positions),
      force=cfg.framework if cfg.framework != "none" else "none",
      force_noise_std=float(cfg.force_noise_std),
      position_quantization=float(cfg.position_quantization),
  )


def joint_features(finger_q: jax.Array, preshape_q: jax.Array) -> jax.Array:
  """(7,) prox/dist per finger then preshape; dist = mean of the two flexure hinges (OI §1.3)."""
  prox = finger_q[:, 0]
  dist = 0.5 * (finger_q[:, 1] + finger_q[:, 2])
  return jnp.concatenate([jnp.stack([prox, dist], axis=1).reshape(-1), jnp.mean(preshape_q)[None]])


def observation(ch: Channels, joints: jax.Array, c_shell: Contacts, key: jax.Array | None = None) -> jax.Array:
  """The scaled observation in [0, 1]: 7 joint values then 7 pad blocks (normal, position, force).

  Args:
    ch: static channel selection.
    joints: (7,) from joint_features.
    c_shell: contacts with pos/normal in the shell frame.
    key: PRNG key for force noise (needed only when ch.force_noise_std > 0).
  """
  jlo = np.array([*([PROX_BOUNDS[0], DIST_BOUNDS[0]] * 3), PRESHAPE_BOUNDS[0]])
  jhi = np.array([*([PROX_BOUNDS[1], DIST_BOUNDS[1]] * 3), PRESHAPE_BOUNDS[1]])
  parts = [_scale(joints, jlo, jhi)]
  if ch.block_size == 0:
    return parts[0]
  act = c_shell.active[:, None]
  blocks = []
  is_palm = (np.arange(7) == 0)[:, None]
  if ch.normals:
    lo = np.where(is_palm, PALM_NORMAL_BOUNDS[0], FINGER_NORMAL_BOUNDS[0])
    hi = np.where(is_palm, PALM_NORMAL_BOUNDS[1], FINGER_NORMAL_BOUNDS[1])
    blocks.append(_scale(c_shell.normal, lo, hi))
  if ch.positions:
    pos = c_shell.pos
    if ch.position_quantization > 0:
      pos = jnp.round(pos / ch.position_quantization) * ch.position_quantization
    lo = np.where(is_palm, PALM_POS_BOUNDS[0], FINGER_POS_BOUNDS[0])
    hi = np.where(is_palm, PALM_POS_BOUNDS[1], FINGER_POS_BOUNDS[1])
    blocks.append(_scale(pos, lo, hi))
  force = c_shell.force_local
  if ch.force_noise_std > 0 and ch.force in ("full", "normal"):
    force = force + ch.force_noise_std * jax.random.normal(key, force.shape)
  if ch.force == "full":
    blocks.append(_scale(force, *FORCE_BOUNDS))
  elif ch.force == "normal":
    blocks.append(_scale(force[:, :1], *FORCE_BOUNDS))
  elif ch.force == "binary":
    blocks.append(c_shell.active[:, None].astype(jnp.float32))
  pads = jnp.where(act, jnp.concatenate(blocks, axis=1), 0.0)
  return jnp.concatenate([parts[0], pads.reshape(-1)])


@dataclasses.dataclass(frozen=True)
class Layout:
  """One padded observation for several sensing frameworks (``SensingConfig.layout_frameworks``; static).

  The observation is 7 joint values then 7 pad blocks of the union of the frameworks' channels: a normal (3) if any
  framework has normals, a position (3) if any has positions, then force slots, 3 if any framework has the full
  force, else 1 if any has a 1-value force channel. A framework's observation holds its own values, in the order of
  its unpadded observation (``observation`` with its Channels), in the slots of its channels (a 1-value force
  channel, normal force or binary contact, in the first force slot); every other slot reads 0. ``index_map`` gives
  those slots, so ``padded[index_map(f)] == observation(channels_of(f), ...)`` exactly, with the same force noise
  for the same key.

  Attributes:
    frameworks: the sensing frameworks the layout holds.
    channels: the Channels of each framework (the config's channel switches applied to each).
  """

  frameworks: tuple[str, ...]
  channels: tuple[Channels, ...]

  @property
  def normals(self) -> bool:
    return any(ch.normals for ch in self.channels)

  @property
  def positions(self) -> bool:
    return any(ch.positions for ch in self.channels)

  @property
  def force_size(self) -> int:
    return max(FORCE_SIZES[ch.force] for ch in self.channels)

  @property
  def block_size(self) -> int:
    return 3 * self.normals + 3 * self.positions + self.force_size

  @property
  def obs_size(self) -> int:
    return 7 + 7 * self.block_size

  def channels_of(self, framework: str) -> Channels:
    """Channels of ``framework``; raises ValueError naming the layout's frameworks if it holds no such one."""
    if framework not in self.frameworks:
      raise ValueError(f"sensing framework {framework!r} is not in the observation layout; "
                       f"env.sensing.layout_frameworks holds {self.frameworks}")
    return self.channels[self.frameworks.index(framework)]

  def index_map(self, framework: str) -> np.ndarray:
    """(n,) int positions in the padded observation of the n values of ``framework``'s unpadded observation."""
    ch = self.channels_of(framework)
    within, offset = [], 0
    if self.normals:
      within += [0, 1, 2] if ch.normals else []
      offset += 3
    if self.positions:
      within += [offset, offset + 1, offset + 2] if ch.positions else []
      offset += 3
    within += list(range(offset, offset + FORCE_SIZES[ch.force]))
    pads = 7 + np.arange(7)[:, None] * self.block_size + np.asarray(within, np.int64)[None, :]
    return np.concatenate([np.arange(7), pads.reshape(-1)]).astype(np.int64)

  def variant(self, framework: jax.Array) -> jax.Array:
    """() int32 position in ``frameworks`` of a (traced) index into SENSING_FRAMEWORKS (0 if it is none of them)."""
    ids = jnp.asarray([SENSING_FRAMEWORKS.index(f) for f in self.frameworks], jnp.int32)
    return jnp.argmax(ids == framework).astype(jnp.int32)

  def observation(self, framework: jax.Array, joints: jax.Array, c_shell: Contacts,
                  key: jax.Array | None = None) -> jax.Array:
    """The padded observation of the framework ``framework`` (() int index into SENSING_FRAMEWORKS, traced).

    Each framework's unpadded observation is computed (the same noise key for all) and scattered into its slots; the
    framework's is selected, so the values equal its own observation bit for bit.
    """
    padded = [jnp.zeros(self.obs_size).at[self.index_map(f)].set(observation(ch, joints, c_shell, key))
              for f, ch in zip(self.frameworks, self.channels)]
    if len(padded) == 1:
      return padded[0]
    return jnp.stack(padded)[self.variant(framework)]


def layout(cfg: SensingConfig) -> Layout | None:
  """The padded layout of ``cfg.layout_frameworks``, or None when it is empty (the observation of ``cfg.framework``
  alone)."""
  if not cfg.layout_frameworks:
    return None
  frameworks = tuple(cfg.layout_frameworks)
  return Layout(frameworks=frameworks,
                channels=tuple(channels(dataclasses.replace(cfg, framework=f)) for f in frameworks))


def check_observable(cfg: SensingConfig, framework: str) -> None:
  """Raise ValueError unless the observation of ``cfg`` holds ``framework``: one of ``cfg.layout_frameworks`` in a
  padded layout, else ``cfg.framework`` itself."""
  padded = layout(cfg)
  if padded is not None:
    padded.channels_of(framework)
  elif framework != cfg.framework:
    raise ValueError(f"sensing framework {framework!r} needs a padded observation: the observation holds "
                     f"{cfg.framework!r} alone (env.sensing.layout_frameworks is empty)")
