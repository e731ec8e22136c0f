"""The case distribution (OI §3.3, §3.4, §1.9): its ranges, the case norms A..H and the vertical-clearance geometry.

The geometry helpers work on numpy and jax arrays alike, so the jax sampler and the numpy test set share them.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp.types import OBJECT_TYPES, WRIST_CASES

#: Translation L2 norm of case k (A..H): k cm.
CASE_TRANS_NORMS: tuple[float, ...] = tuple(k / 100 for k in range(len(WRIST_CASES)))
#: Rotation L2 norm of case k (A..H): 2k deg in radians. Written as 2k*pi/180 because that reproduces the
#: authors' ``rot_l2_error`` column bit for bit.
CASE_ROT_NORMS: tuple[float, ...] = tuple(2 * k * math.pi / 180 for k in range(len(WRIST_CASES)))


@dataclasses.dataclass(frozen=True)
class CaseRanges:
  """Ranges of the case distribution (OI §3.3) and the vertical-clearance constants (OI §3.3, §1.4).

  Every ``(lo, hi)`` pair is a closed interval sampled uniformly. Lengths in metres, mass in kg, angles in radians.

  Attributes:
    sphere_radius: sphere radius r.
    cylinder_radius: cylinder radius r.
    cylinder_length: cylinder length (its axis is world z, so this is its height).
    box_xy: box x (grasp width) and y (depth along the approach).
    box_z: box z (height).
    mass: object mass, all types.
    wrist_translation: per-axis bound B of the wrist translation error, U[-B, B].
    wrist_rotation: per-axis bound of the wrist rotation error (roll, pitch, yaw), U[-B, B].
    palm_half_height: the constant 0.042 of ``is_valid_vertical_offset``: the palm spans shell y in
      [-0.042, 0.042], so the palm's lower edge sits ``e_y + 0.042`` below the object centre.
    min_ground_clearance: required gap between the palm's lower edge and the ground: a case is valid iff
      ``h/2 - e_y - palm_half_height >= min_ground_clearance``.
  """

  sphere_radius: tuple[float, float] = (0.065, 0.08)
  cylinder_radius: tuple[float, float] = (0.03, 0.05)
  cylinder_length: tuple[float, float] = (0.13, 0.23)
  box_xy: tuple[float, float] = (0.04, 0.10)
  box_z: tuple[float, float] = (0.13, 0.23)
  mass: tuple[float, float] = (0.1, 0.4)
  wrist_translation: float = 0.05
  wrist_rotation: float = math.radians(10.0)
  palm_half_height: float = 0.042
  min_ground_clearance: float = 0.02

  def __post_init__(self):
    for name in ("sphere_radius", "cylinder_radius", "cylinder_length", "box_xy", "box_z", "mass"):
      lo, hi = getattr(self, name)
      if not (0 < lo <= hi and math.isfinite(hi)):
        raise ValueError(f"CaseRanges.{name} must be (lo, hi) with 0 < lo <= hi, got {(lo, hi)!r}")
      # Tuples keep the dataclass hashable, so an instance can be a static jit argument.
      object.__setattr__(self, name, (float(lo), float(hi)))
    for name in ("wrist_translation", "wrist_rotation"):
      value = getattr(self, name)
      if not (0 <= value and math.isfinite(value)):
        raise ValueError(f"CaseRanges.{name} must be a finite bound >= 0, got {value!r}")

  def size_bounds(self) -> tuple[np.ndarray, np.ndarray]:
    """Per-type size bounds in the ``GraspCase.size`` layout.

    Returns:
      (lo, hi): each (3, 3) float64, row t for ``OBJECT_TYPES[t]``; unused dimensions have lo = hi = 0.
    """
    bounds = {
        "box": (self.box_xy, self.box_xy, self.box_z),
        "cylinder": (self.cylinder_radius, self.cylinder_length, (0.0, 0.0)),
        "sphere": (self.sphere_radius, (0.0, 0.0), (0.0, 0.0)),
    }
    lo = np.array([[b[0] for b in bounds[t]] for t in OBJECT_TYPES])
    hi = np.array([[b[1] for b in bounds[t]] for t in OBJECT_TYPES])
    return lo, hi

  def wrist_bounds(self) -> np.ndarray:
    """(6,) float64 per-component bound of the wrist error (3 translations, then 3 rotations)."""
    return np.array([self.wrist_translation] * 3 + [self.wrist_rotation] * 3)


#: The paper's ranges.
DEFAULT_RANGES = CaseRanges()

#: h = coef[t] . size: box z, cylinder length, sphere 2r (OI §1.9).
HEIGHT_COEF = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [2.0, 0.0, 0.0]])


# ---------------------------------------------------------------------------------------------------------------
# Shared geometry of the validity check (works on numpy and jax arrays)


def object_height(object_type: jax.typing.ArrayLike, size: jax.typing.ArrayLike) -> jax.Array:
  """Object height h (box z, cylinder length, sphere 2r).

  Args:
    object_type: (...) int, index into OBJECT_TYPES.
    size: (..., 3) sizes in the ``GraspCase.size`` layout.

  Returns:
    (...) float height in metres.
  """
  coef = jnp.asarray(HEIGHT_COEF, dtype=jnp.result_type(size, jnp.float32))[object_type]
  return jnp.sum(coef * jnp.asarray(size), axis=-1)


def max_wrist_y(height, ranges: CaseRanges = DEFAULT_RANGES):
  """Largest wrist_y that passes the vertical-clearance check for an object of this height.

  ``h/2 - e_y - palm_half_height >= min_ground_clearance`` is ``e_y <= h/2 - palm_half_height - min_ground_clearance``.

  Args:
    height: (...) object height h in metres (numpy or jax).
    ranges: the clearance constants.

  Returns:
    (...) bound on wrist_y in metres, same array type as ``height``.
  """
  return height / 2 - ranges.palm_half_height - ranges.min_ground_clearance


def clearance_ok(height, wrist_y, ranges: CaseRanges = DEFAULT_RANGES, tol: float = 0.0):
  """The vertical-clearance check of OI §3.3 (``is_valid_vertical_offset``).

  Args:
    height: (...) object height h in metres.
    wrist_y: (...) wrist translation error along TCP y (points down in the world), metres.
    ranges: the clearance constants.
    tol: slack in metres (0 for sampling; a small value when re-checking stored or float32 values).

  Returns:
    (...) bool, True where the case is valid.
  """
  return wrist_y <= max_wrist_y(height, ranges) + tol

