"""Pytrees and names shared by every stage of the data flow.

Every array field documents its shape for ONE env / grasp / case; batches add leading axes by vmap.
"""

from __future__ import annotations

import enum
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from mjx_grasp.names import END_REASONS  # noqa: F401 (re-exported: the env's end reasons)

class ObjectType(enum.IntEnum):
  """The object types; ``GraspCase.object_type`` holds the value (compare traced arrays with the members)."""

  BOX = 0
  CYLINDER = 1
  SPHERE = 2


#: Object type names in index order.
OBJECT_TYPES: tuple[str, ...] = tuple(t.name.lower() for t in ObjectType)
#: Wrist-error case letters; case k has translation L2 = k cm and rotation L2 = 2k deg.
WRIST_CASES: tuple[str, ...] = ("A", "B", "C", "D", "E", "F", "G", "H")
#: Sensing frameworks of the paper (observation contents).
SENSING_FRAMEWORKS: tuple[str, ...] = ("full", "normal", "binary", "none")
#: Reward frameworks of the paper.
REWARD_FRAMEWORKS: tuple[str, ...] = ("eps_delta", "eps", "delta", "beta")
#: Sensing pads in observation order (palm first, then per finger proximal/distal).
PADS: tuple[str, ...] = ("palm", "f1_prox", "f1_dist", "f2_prox", "f2_dist", "f3_prox", "f3_dist")


def object_type_index(name: str) -> int:
  """Index of an object type name; raises ValueError naming the allowed values."""
  if name not in OBJECT_TYPES:
    raise ValueError(f"object_type must be one of {OBJECT_TYPES}, got {name!r}")
  return OBJECT_TYPES.index(name)


class Stage(enum.IntEnum):
  """Episode stages (stored as int32 in EnvState.stage).

  APPROACH, CLOSE and SETTLE make up the reset (the hand moves to the erroneous grasp pose, closes until contact
  and settles); the policy acts in REFINE, LIFT and HOLD.
  """

  REFINE = 0
  LIFT = 1
  HOLD = 2
  DONE = 3
  APPROACH = 4
  CLOSE = 5
  SETTLE = 6


@struct.dataclass
class GraspCase:
  """One grasp case: an object and a wrist error.

  Attributes:
    object_type: () int32, index into OBJECT_TYPES.
    size: (3,) float32, metres. box: (x, y, z) full extents along world x, y, z; cylinder: (radius, length, 0);
      sphere: (radius, 0, 0). The same layout as ``dimension_1..3`` of the test-case CSV.
    mass: () float32, kg.
    wrist_error: (6,) float32, (x, y, z, roll, pitch, yaw) in metres and radians, applied in the TCP frame as
      T_truth * Trans(x, y, z) * Rot(euler_sxyz(roll, pitch, yaw)).
    wrist_case: () int32, 0..7 for test cases A..H, -1 for a training case.
    case_id: () int32, row of the test set, -1 for a training case.
  """

  object_type: jax.Array
  size: jax.Array
  mass: jax.Array
  wrist_error: jax.Array
  wrist_case: jax.Array
  case_id: jax.Array

  @property
  def batch_shape(self) -> tuple[int, ...]:
    return tuple(jnp.shape(self.mass))


@struct.dataclass
class Contacts:
  """Reduced per-pad contacts (one per sensing pad, order PADS).

  Attributes:
    pos: (7, 3) contact position (force-weighted mean), world frame unless stated.
    normal: (7, 3) unit normal pointing from the pad into the touched body.
    force: (7, 3) force the pad applies to the object, world frame.
    force_local: (7, 3) force in the contact frame [normal, tangent 1, tangent 2].
    active: (7,) bool, whether the pad touches the object.
  """

  pos: jax.Array
  normal: jax.Array
  force: jax.Array
  force_local: jax.Array
  active: jax.Array


PyTree = Any
