"""Grasp cases: the training sampler and the 240-case test set (SPEC §6, OI §3.3-3.4, §1.9).

A case is an object (type, size, mass) and a wrist error (x, y, z, roll, pitch, yaw) applied in the TCP frame.

* Training (OI §3.3): :func:`sample_training_case` draws one case from a key; pure JAX, fixed shapes, so the rollout
  can ``vmap`` it over envs and call it inside ``jit``.
* Knock-over regeneration (OI §3.1 step 7): :func:`sample_wrist_error_with_norms` draws a wrist error with given
  translation and rotation L2 norms, as the original ``get_vector_with_length`` does; pure JAX.
* Test (OI §3.4): :func:`generate_test_set` builds 30 objects x cases A..H with numpy and a fixed seed;
  :func:`load_test_cases` reads the authors' CSV schema and validates it; :class:`TestSet` converts to a batched
  :class:`~mjx_grasp.types.GraspCase`.

CSV schema (one row per case; angles in radians; lengths in metres; mass in kg)::

  object_type,trans_l2_error,rot_l2_error,wrist_x,wrist_y,wrist_z,wrist_roll,wrist_pitch,wrist_yaw,
  dimension_1,dimension_2,dimension_3,mass,inertia_scaling_factor

``dimension_1..3`` are sphere (r, 0, 0), cylinder (r, length, 0) or box (x, y, z); unused dimensions are 0.

CLI::

  python -m mjx_grasp.cases --out FILE [--seed N]   # write a generated test set
  python -m mjx_grasp.cases --check FILE            # validate a test-case file
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import math
import os
import sys
from pathlib import Path
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp.names import CASE_SETS  # noqa: F401 -- the named test sets, re-exported
from mjx_grasp.types import OBJECT_TYPES, WRIST_CASES, GraspCase

__all__ = [
    "CSV_COLUMNS",
    "CASE_ROT_NORMS",
    "CASE_TRANS_NORMS",
    "CaseFileError",
    "CaseFileFormatError",
    "CaseRanges",
    "DEFAULT_RANGES",
    "TestSet",
    "check_output_path",
    "clearance_ok",
    "generate_test_set",
    "load_test_cases",
    "main",
    "max_wrist_y",
    "object_height",
    "sample_training_case",
    "sample_wrist_error_with_norms",
    "validate",
    "validate_case",
]

#: Columns of a test-case CSV, in the authors' order.
CSV_COLUMNS: tuple[str, ...] = (
    "object_type",
    "trans_l2_error",
    "rot_l2_error",
    "wrist_x",
    "wrist_y",
    "wrist_z",
    "wrist_roll",
    "wrist_pitch",
    "wrist_yaw",
    "dimension_1",
    "dimension_2",
    "dimension_3",
    "mass",
    "inertia_scaling_factor",
)
_WRIST_COLUMNS = CSV_COLUMNS[3:9]
_DIM_COLUMNS = CSV_COLUMNS[9:12]

#: Object-type order of the authors' test-case file (spheres, then cylinders, then boxes).
TEST_SET_TYPE_ORDER: tuple[str, ...] = ("sphere", "cylinder", "box")
#: Objects per type in the test set (OI §3.4).
OBJECTS_PER_TYPE = 10
#: ``inertia_scaling_factor`` of every authors' test case (OI §1.9; spheres ignore it in the original).
INERTIA_SCALING_FACTOR = 10.0
#: Translation L2 norm of case k (A..H): k cm.
CASE_TRANS_NORMS: tuple[float, ...] = tuple(k / 100 for k in range(len(WRIST_CASES)))
#: Rotation L2 norm of case k (A..H): 2k deg in radians. Written as 2k*pi/180 because that reproduces the
#: authors' ``rot_l2_error`` column bit for bit.
CASE_ROT_NORMS: tuple[float, ...] = tuple(2 * k * math.pi / 180 for k in range(len(WRIST_CASES)))

#: Absolute tolerance of the norm checks (m for translation, rad for rotation).
NORM_TOL = 1e-6
#: Absolute tolerance of the range checks (m, kg, rad). Covers values printed with limited precision.
RANGE_TOL = 1e-6

#: Candidates per training draw. A candidate fails the clearance check with probability 0.221 (box, cylinder) or
#: 0.395 (sphere) under the default ranges, so all 32 fail with probability 0.395**32 = 1.3e-13 (sphere) or
#: 0.221**32 = 1e-21 (box, cylinder); only then is the fallback used.
TRAIN_CANDIDATES = 32
#: Candidates per norm-constrained vector draw. The worst case under the default ranges (case H, 7 cm, on the
#: smallest sphere, r = 0.065 m, which allows wrist_y <= 0.003 m) accepts a candidate with probability 0.263
#: (Monte Carlo, 4e6 draws), so all 64 fail with probability (1 - 0.263)**64 = 3e-9; rotations (no clearance
#: constraint) accept >= 0.525, so all fail with probability <= 2e-21.
NORM_CANDIDATES = 64


class CaseFileError(ValueError):
  """A test-case file (or an in-memory test set) that breaks the schema or the case definition."""


class CaseFileFormatError(CaseFileError):
  """A test-case file that cannot be read as a test-case CSV at all: unreadable, empty, binary, not UTF-8 text, not
  CSV, or without the schema's header."""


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

# Names of the used dimensions of each type, for messages.
_DIM_NAMES: dict[str, tuple[str, ...]] = {
    "box": ("x", "y", "z"),
    "cylinder": ("radius", "length"),
    "sphere": ("radius",),
}
# h = coef[t] . size: box z, cylinder length, sphere 2r (OI §1.9).
_HEIGHT_COEF = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [2.0, 0.0, 0.0]])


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
  coef = jnp.asarray(_HEIGHT_COEF, dtype=jnp.result_type(size, jnp.float32))[object_type]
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


# ---------------------------------------------------------------------------------------------------------------
# Training sampler (pure JAX)


def sample_training_case(
    key: jax.Array, ranges: CaseRanges = DEFAULT_RANGES, num_candidates: int = TRAIN_CANDIDATES,
    object_type: int | None = None,
) -> GraspCase:
  """Draw one training case (OI §3.3).

  The object type is uniform over OBJECT_TYPES; sizes, mass and each wrist-error component are uniform in their
  ranges. The original resamples the object (same type) and the wrist error until the vertical-clearance check
  passes; here ``num_candidates`` (object, wrist error) pairs are drawn at once and the first valid one is kept,
  which has exactly the original's conditional distribution and needs no while loop. If none is valid (probability
  <= 1.3e-13 with the defaults, see TRAIN_CANDIDATES), the first candidate is kept with wrist_y clamped down to
  :func:`max_wrist_y`; under the default ranges the clamped value stays within [-0.05, 0.05].

  Args:
    key: PRNG key.
    ranges: case ranges (static: a hashable dataclass of Python floats).
    num_candidates: static number of candidates.
    object_type: None draws the type uniformly; an index into OBJECT_TYPES (static) draws a case of that type, with
      the same conditional distribution of everything else.

  Returns:
    GraspCase with scalar/() and (3,)/(6,) fields, float32/int32; wrist_case = case_id = -1.
  """
  k_type, k_size, k_mass, k_err = jax.random.split(key, 4)
  if object_type is None:
    object_type = jax.random.randint(k_type, (), 0, len(OBJECT_TYPES), dtype=jnp.int32)
  else:
    if not (isinstance(object_type, (int, np.integer)) and 0 <= object_type < len(OBJECT_TYPES)):
      raise ValueError(f"object_type must be None or an index in [0, {len(OBJECT_TYPES)}) of {OBJECT_TYPES}, "
                       f"got {object_type!r}")
    object_type = jnp.int32(object_type)
  lo, hi = ranges.size_bounds()
  lo = jnp.asarray(lo, jnp.float32)[object_type]
  hi = jnp.asarray(hi, jnp.float32)[object_type]
  # Unused dimensions have lo = hi = 0, so they come out exactly 0.
  sizes = jax.random.uniform(k_size, (num_candidates, 3), jnp.float32, minval=lo, maxval=hi)
  masses = jax.random.uniform(k_mass, (num_candidates,), jnp.float32, ranges.mass[0], ranges.mass[1])
  bound = jnp.asarray(ranges.wrist_bounds(), jnp.float32)
  errors = jax.random.uniform(k_err, (num_candidates, 6), jnp.float32, minval=-bound, maxval=bound)

  y_max = max_wrist_y(object_height(object_type, sizes), ranges)  # (n,)
  valid = errors[:, 1] <= y_max
  first = jnp.argmax(valid)  # index of the first valid candidate; 0 when none is valid
  wrist_error = errors[first]
  # A no-op for a valid candidate; the guaranteed-valid fallback otherwise.
  wrist_error = wrist_error.at[1].set(jnp.minimum(wrist_error[1], y_max[first]))
  return GraspCase(
      object_type=object_type,
      size=sizes[first],
      mass=masses[first],
      wrist_error=wrist_error,
      wrist_case=jnp.int32(-1),
      case_id=jnp.int32(-1),
  )


def _vector_candidates(key: jax.Array, length: jax.Array, bound: float, n: int) -> tuple[jax.Array, jax.Array]:
  """``n`` candidates of ``get_vector_with_length`` (OI §3.4) and whether each is acceptable.

  Args:
    key: PRNG key.
    length: () float32 target L2 norm L.
    bound: per-component bound B.
    n: number of candidates.

  Returns:
    (vectors (n, 3) float32, ok (n,) bool): ok where the square root is real and |second| <= B.
  """
  k_sign, k_u = jax.random.split(key)
  signs = jnp.where(jax.random.bernoulli(k_sign, 0.5, (n, 3)), jnp.float32(1), jnp.float32(-1))
  u = jax.random.uniform(k_u, (n, 2), jnp.float32)
  # U between 0 and s*L, clipped: the clip puts a point mass at +-B, as in the original (and the authors' file).
  first = jnp.clip(signs[:, 0] * u[:, 0] * length, -bound, bound)
  third = jnp.clip(signs[:, 2] * u[:, 1] * length, -bound, bound)
  rest = length * length - first * first - third * third
  second = signs[:, 1] * jnp.sqrt(jnp.maximum(rest, 0.0))
  ok = (rest >= 0) & (jnp.abs(second) <= bound)
  return jnp.stack([first, second, third], axis=-1), ok


def _first_valid(vectors: jax.Array, ok: jax.Array, fallback: jax.Array) -> jax.Array:
  """(3,) the first row of ``vectors`` (n, 3) where ``ok`` (n,), else ``fallback`` (3,)."""
  return jnp.where(jnp.any(ok), vectors[jnp.argmax(ok)], fallback)


def sample_wrist_error_with_norms(
    key: jax.Array,
    trans_norm: jax.typing.ArrayLike,
    rot_norm: jax.typing.ArrayLike,
    ranges: CaseRanges = DEFAULT_RANGES,
    height: jax.typing.ArrayLike | None = None,
    num_candidates: int = NORM_CANDIDATES,
) -> jax.Array:
  """Draw a wrist error with given translation and rotation L2 norms (OI §3.4 ``get_vector_with_length``).

  For each of translation (bound ``ranges.wrist_translation``) and rotation (bound ``ranges.wrist_rotation``),
  with L the norm: the first component is U between 0 and s*L with a random sign s, clipped to [-B, B]; the third
  is drawn the same way; the second is +-sqrt(L^2 - a^2 - c^2) with a random sign. A candidate is rejected if the
  square root is not real or the second component leaves [-B, B], and, when ``height`` is given, if the
  translation fails the vertical-clearance check (wrist_y <= h/2 - 0.042 - 0.02). The original retries in a loop;
  here ``num_candidates`` candidates are drawn at once and the first acceptable one is kept (the same distribution).

  If none is acceptable (probability <= 3e-9 with the defaults, see NORM_CANDIDATES), the vector
  (s1 L/sqrt(3), -L/sqrt(3), s3 L/sqrt(3)) is returned: it has norm L exactly, its components are within B whenever
  L <= sqrt(3) B (every case A..H: 7 cm <= 8.66 cm, 14 deg <= 17.3 deg), and its negative wrist_y passes the
  clearance check whenever h/2 - 0.062 >= -L/sqrt(3) (every object in the default ranges has h/2 >= 0.065).

  Args:
    key: PRNG key.
    trans_norm: () translation L2 norm in metres (may be traced, e.g. vmapped over cases).
    rot_norm: () rotation L2 norm in radians.
    ranges: per-component bounds and clearance constants (static).
    height: optional () object height h in metres (see :func:`object_height`) for the clearance check.
    num_candidates: static number of candidates per vector.

  Returns:
    (6,) float32 wrist error (x, y, z, roll, pitch, yaw).
  """
  k_trans, k_rot = jax.random.split(key)
  lengths = (jnp.asarray(trans_norm, jnp.float32), jnp.asarray(rot_norm, jnp.float32))
  bounds = (ranges.wrist_translation, ranges.wrist_rotation)
  keys = (k_trans, k_rot)
  parts = []
  for i in range(2):
    vectors, ok = _vector_candidates(keys[i], lengths[i], bounds[i], num_candidates)
    if i == 0 and height is not None:
      ok = ok & clearance_ok(jnp.asarray(height, jnp.float32), vectors[:, 1], ranges)
    # Fallback: the signs of candidate 0 for the free components, and a downward second component (downward
    # only adds clearance).
    f = lengths[i] / jnp.sqrt(3.0)
    s0 = jnp.where(vectors[0, 0] < 0, -1.0, 1.0)
    s2 = jnp.where(vectors[0, 2] < 0, -1.0, 1.0)
    fallback = jnp.stack([s0 * f, -f, s2 * f])
    parts.append(_first_valid(vectors, ok, fallback))
  return jnp.concatenate(parts)


# ---------------------------------------------------------------------------------------------------------------
# Test set (numpy)


def _np_vector_with_length(rng: np.random.Generator, length: float, bound: float, max_tries: int) -> np.ndarray:
  """One ``get_vector_with_length`` draw in float64 with rejection (OI §3.4).

  Args:
    rng: numpy generator.
    length: target L2 norm L.
    bound: per-component bound B.
    max_tries: rejection attempts before giving up.

  Returns:
    (3,) float64 vector with norm L (to rounding) and components in [-B, B].

  Raises:
    ValueError: if L > sqrt(3) B (no such vector exists) or no draw was accepted.
  """
  if length > math.sqrt(3) * bound:
    raise ValueError(f"no vector of norm {length} has all components within +-{bound}")
  for _ in range(max_tries):
    s = rng.choice((-1.0, 1.0), size=3)
    # "+ 0.0" turns the -0.0 of a zero-length draw into 0.0 (cosmetic, in the written CSV).
    a = float(np.clip(s[0] * rng.uniform(0.0, length), -bound, bound)) + 0.0
    c = float(np.clip(s[2] * rng.uniform(0.0, length), -bound, bound)) + 0.0
    rest = length * length - a * a - c * c
    if rest < 0:
      continue
    b = s[1] * math.sqrt(rest)
    if abs(b) > bound:
      continue
    return np.array([a, b, c])
  raise ValueError(f"no vector of norm {length} within +-{bound} accepted in {max_tries} draws")


def generate_test_set(
    seed: int = 2022,
    ranges: CaseRanges = DEFAULT_RANGES,
    objects_per_type: int = OBJECTS_PER_TYPE,
    inertia_scaling_factor: float = INERTIA_SCALING_FACTOR,
    max_wrist_tries: int = 1000,
    max_object_tries: int = 1000,
) -> TestSet:
  """Generate the test set of OI §3.4 with a fixed seed.

  ``objects_per_type`` objects of each type (order TEST_SET_TYPE_ORDER: spheres, cylinders, boxes, as in the
  authors' file), each with cases k = 0..7 (A..H) of translation norm exactly k cm and rotation norm exactly 2k deg,
  drawn with the ``get_vector_with_length`` procedure. A wrist error failing the vertical-clearance check is
  redrawn; if ``max_wrist_tries`` redraws of one case all fail, the object is redrawn (same type) with all its
  cases. Rows are ordered by object, then case A..H.

  Args:
    seed: seed of ``numpy.random.default_rng``.
    ranges: case ranges.
    objects_per_type: objects per type (10 in the paper).
    inertia_scaling_factor: value of the ``inertia_scaling_factor`` column.
    max_wrist_tries: wrist-error redraws per case before the object is redrawn.
    max_object_tries: object redraws before giving up.

  Returns:
    TestSet of 3 * objects_per_type * 8 rows (240 by default), validated.

  Raises:
    ValueError: if the ranges admit no valid case.
  """
  rng = np.random.default_rng(seed)
  lo, hi = ranges.size_bounds()
  types, dims_rows, masses, errors, trans, rots = [], [], [], [], [], []
  for type_name in TEST_SET_TYPE_ORDER:
    t = OBJECT_TYPES.index(type_name)
    for _ in range(objects_per_type):
      for _ in range(max_object_tries):
        # Unused dimensions: uniform(0, 0) == 0 exactly.
        dims = rng.uniform(lo[t], hi[t])
        mass = float(rng.uniform(*ranges.mass))
        y_max = float(max_wrist_y(float(_HEIGHT_COEF[t] @ dims), ranges))
        case_errors = []
        for k in range(len(WRIST_CASES)):
          for _ in range(max_wrist_tries):
            tr = _np_vector_with_length(rng, CASE_TRANS_NORMS[k], ranges.wrist_translation, max_wrist_tries)
            rot = _np_vector_with_length(rng, CASE_ROT_NORMS[k], ranges.wrist_rotation, max_wrist_tries)
            if tr[1] <= y_max:
              case_errors.append(np.concatenate([tr, rot]))
              break
          else:
            break  # this object makes case k impossible in practice: redraw the object
        if len(case_errors) == len(WRIST_CASES):
          break
      else:
        raise ValueError(f"no valid {type_name} case found in {max_object_tries} object draws with {ranges!r}")
      for k, err in enumerate(case_errors):
        types.append(type_name)
        dims_rows.append(dims)
        masses.append(mass)
        errors.append(err)
        trans.append(CASE_TRANS_NORMS[k])
        rots.append(CASE_ROT_NORMS[k])
  n = len(types)
  test_set = TestSet(
      object_type=np.array(types),
      trans_l2_error=np.array(trans),
      rot_l2_error=np.array(rots),
      wrist_error=np.array(errors).reshape(n, 6),
      dims=np.array(dims_rows).reshape(n, 3),
      mass=np.array(masses),
      inertia_scaling_factor=np.full(n, float(inertia_scaling_factor)),
  )
  return test_set.validate(ranges, source=f"<generated test set, seed {seed}>")


@dataclasses.dataclass(frozen=True, eq=False)
class TestSet:
  """A table of test cases in the CSV schema (numpy columns, float64).

  Attributes:
    object_type: (N,) str, names from OBJECT_TYPES.
    trans_l2_error: (N,) translation L2 norm in metres (k/100 for case k).
    rot_l2_error: (N,) rotation L2 norm in radians (2k deg for case k).
    wrist_error: (N, 6) wrist_x, wrist_y, wrist_z (m), wrist_roll, wrist_pitch, wrist_yaw (rad).
    dims: (N, 3) dimension_1..3 (the ``GraspCase.size`` layout).
    mass: (N,) kg.
    inertia_scaling_factor: (N,).
  """

  __test__ = False  # not a pytest test class despite its name

  object_type: np.ndarray
  trans_l2_error: np.ndarray
  rot_l2_error: np.ndarray
  wrist_error: np.ndarray
  dims: np.ndarray
  mass: np.ndarray
  inertia_scaling_factor: np.ndarray

  def __post_init__(self):
    object.__setattr__(self, "object_type", np.asarray(self.object_type, dtype=str).reshape(-1))
    n = self.object_type.shape[0]
    shapes = {"trans_l2_error": (n,), "rot_l2_error": (n,), "wrist_error": (n, 6), "dims": (n, 3), "mass": (n,),
              "inertia_scaling_factor": (n,)}
    for name, shape in shapes.items():
      value = np.asarray(getattr(self, name), dtype=np.float64)
      if value.shape != shape:
        raise ValueError(f"TestSet.{name} must have shape {shape} for {n} cases, got {value.shape}")
      object.__setattr__(self, name, value)

  def __len__(self) -> int:
    return int(self.object_type.shape[0])

  @property
  def object_type_index(self) -> np.ndarray:
    """(N,) int32 index into OBJECT_TYPES; raises ValueError for an unknown name."""
    unknown = sorted(set(self.object_type.tolist()) - set(OBJECT_TYPES))
    if unknown:
      raise ValueError(f"object_type must be one of {OBJECT_TYPES}, got {unknown}")
    return np.array([OBJECT_TYPES.index(t) for t in self.object_type], dtype=np.int32)

  @property
  def wrist_case(self) -> np.ndarray:
    """(N,) int32 case index k (0..7 for A..H) = round(trans_l2_error * 100)."""
    return np.rint(self.trans_l2_error * 100).astype(np.int32)

  def validate(self, ranges: CaseRanges = DEFAULT_RANGES, source: str = "<test set>") -> TestSet:
    """Check every row (see :func:`validate`); returns self so calls chain."""
    validate(self, ranges, source)
    return self

  def to_grasp_cases(self, as_numpy: bool = False) -> GraspCase:
    """The cases as one batched GraspCase.

    Args:
      as_numpy: numpy arrays instead of jax arrays (e.g. to slice on the host before transfer).

    Returns:
      GraspCase with leading axis N: object_type (N,) int32, size (N, 3) float32, mass (N,) float32,
      wrist_error (N, 6) float32, wrist_case (N,) int32 (k from the translation norm), case_id (N,) int32 (row).
    """
    xp = np if as_numpy else jnp
    return GraspCase(
        object_type=xp.asarray(self.object_type_index, dtype=np.int32),
        size=xp.asarray(self.dims, dtype=np.float32),
        mass=xp.asarray(self.mass, dtype=np.float32),
        wrist_error=xp.asarray(self.wrist_error, dtype=np.float32),
        wrist_case=xp.asarray(self.wrist_case, dtype=np.int32),
        case_id=xp.arange(len(self), dtype=np.int32),
    )

  def save_csv(self, path: str | Path) -> None:
    """Write the authors' CSV schema; floats as ``repr`` so a load returns identical values.

    Args:
      path: output file (parent directories are created).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
      writer = csv.writer(f, lineterminator="\n")
      writer.writerow(CSV_COLUMNS)
      for i in range(len(self)):
        n_used = len(_DIM_NAMES.get(str(self.object_type[i]), "xyz"))
        dims = [repr(float(d)) if j < n_used or d != 0 else "0" for j, d in enumerate(self.dims[i])]
        writer.writerow(
            [str(self.object_type[i]), repr(float(self.trans_l2_error[i])), repr(float(self.rot_l2_error[i]))]
            + [repr(float(e)) for e in self.wrist_error[i]]
            + dims
            + [repr(float(self.mass[i])), _format_number(self.inertia_scaling_factor[i])]
        )


def _format_number(x: float) -> str:
  """An integral float as an int ("10", as the authors write it), any other as repr."""
  x = float(x)
  return str(int(x)) if x.is_integer() else repr(x)


# ---------------------------------------------------------------------------------------------------------------
# Validation


def _object_problem(
    type_name: str, dims: np.ndarray, mass: float, ranges: CaseRanges, dim_field: Callable[[int, str], str],
    mass_field: str,
) -> str | None:
  """Message for the first bad size or mass of a known-type object, or None.

  Args:
    type_name: a name in OBJECT_TYPES.
    dims: (3,) sizes in the GraspCase.size layout.
    mass: kg.
    ranges: allowed ranges.
    dim_field: (index, dimension name) -> field label for messages.
    mass_field: label of the mass field.
  """
  t = OBJECT_TYPES.index(type_name)
  lo, hi = ranges.size_bounds()
  names = _DIM_NAMES[type_name]
  for j in range(3):
    value = float(dims[j])
    if not math.isfinite(value):
      return f"{dim_field(j, names[j] if j < len(names) else 'unused')} = {value!r} is not finite"
    if j >= len(names):
      if value != 0:
        return (f"{dim_field(j, 'unused')} = {value!r} must be 0 for a {type_name} (it uses "
                f"{len(names)} dimension(s): {', '.join(names)})")
    elif not lo[t, j] - RANGE_TOL <= value <= hi[t, j] + RANGE_TOL:
      return (f"{dim_field(j, names[j])} = {value!r} is outside the {type_name} {names[j]} range "
              f"[{lo[t, j]}, {hi[t, j]}] m")
  if not (math.isfinite(mass) and ranges.mass[0] - RANGE_TOL <= mass <= ranges.mass[1] + RANGE_TOL):
    return f"{mass_field} = {mass!r} is outside the mass range [{ranges.mass[0]}, {ranges.mass[1]}] kg"
  return None


def validate_case(object_type: str | int, size, mass: float, ranges: CaseRanges = DEFAULT_RANGES) -> None:
  """Check one object against the case ranges.

  Args:
    object_type: a name in OBJECT_TYPES (or its index).
    size: sizes in the GraspCase.size layout: (3,), or just the used dimensions (sphere (r,), cylinder (r, length),
      box (x, y, z)); a given unused dimension must be 0.
    mass: kg.
    ranges: allowed ranges (sizes and mass get a tolerance of RANGE_TOL).

  Raises:
    ValueError: naming the field and the allowed values or range.
  """
  if isinstance(object_type, (int, np.integer)) and not isinstance(object_type, bool):
    if not 0 <= int(object_type) < len(OBJECT_TYPES):
      raise ValueError(f"object_type index must be in 0..{len(OBJECT_TYPES) - 1} for {OBJECT_TYPES}, "
                       f"got {object_type}")
    object_type = OBJECT_TYPES[int(object_type)]
  if object_type not in OBJECT_TYPES:
    raise ValueError(f"object_type must be one of {OBJECT_TYPES}, got {object_type!r}")
  names = _DIM_NAMES[object_type]
  flat = np.asarray(size, dtype=np.float64).reshape(-1)
  if not len(names) <= flat.shape[0] <= 3:
    raise ValueError(f"size of a {object_type} must have {len(names)} to 3 entries ({', '.join(names)}, then 0s), "
                     f"got {flat.shape[0]}")
  dims = np.zeros(3)
  dims[: flat.shape[0]] = flat
  problem = _object_problem(object_type, dims, float(mass), ranges,
                            lambda j, name: f"size[{j}] ({object_type} {name})", "mass")
  if problem is not None:
    raise ValueError(problem)


def _row_problem(ts: TestSet, i: int, ranges: CaseRanges) -> str | None:
  """Message for the first problem of row i (0-based), or None."""
  type_name = str(ts.object_type[i])
  if type_name not in OBJECT_TYPES:
    return f"object_type = {type_name!r} is not one of {OBJECT_TYPES}"
  for name, value in (("trans_l2_error", ts.trans_l2_error[i]), ("rot_l2_error", ts.rot_l2_error[i]),
                      *zip(_WRIST_COLUMNS, ts.wrist_error[i]), ("inertia_scaling_factor",
                                                                 ts.inertia_scaling_factor[i])):
    if not math.isfinite(float(value)):
      return f"{name} = {float(value)!r} is not finite"
  problem = _object_problem(type_name, ts.dims[i], float(ts.mass[i]), ranges,
                            lambda j, name: f"{_DIM_COLUMNS[j]} ({type_name} {name})", "mass")
  if problem is not None:
    return problem
  if not ts.inertia_scaling_factor[i] > 0:
    return f"inertia_scaling_factor = {float(ts.inertia_scaling_factor[i])!r} must be > 0"

  # Each norm must be one of the case norms, both of the same case k.
  ks = []
  for name, value, norms, unit in (("trans_l2_error", ts.trans_l2_error[i], CASE_TRANS_NORMS, "k cm"),
                                   ("rot_l2_error", ts.rot_l2_error[i], CASE_ROT_NORMS, "2k deg in rad")):
    diffs = np.abs(np.asarray(norms) - value)
    k = int(np.argmin(diffs))
    if diffs[k] > NORM_TOL:
      return (f"{name} = {float(value)!r} is not a case norm ({unit} for k = 0..{len(norms) - 1}: "
              f"{', '.join(f'{v:.6g}' for v in norms)}; tolerance {NORM_TOL})")
    ks.append(k)
  if ks[0] != ks[1]:
    return (f"rot_l2_error = {float(ts.rot_l2_error[i])!r} is case {WRIST_CASES[ks[1]]} ({2 * ks[1]} deg) but "
            f"trans_l2_error = {float(ts.trans_l2_error[i])!r} is case {WRIST_CASES[ks[0]]} ({ks[0]} cm); "
            f"case k has translation k cm and rotation 2k deg")

  # The stored components must have the stated norms, within the per-axis bounds.
  err = ts.wrist_error[i]
  for cols, part, name, bound in ((_WRIST_COLUMNS[:3], err[:3], "trans_l2_error", ranges.wrist_translation),
                                  (_WRIST_COLUMNS[3:], err[3:], "rot_l2_error", ranges.wrist_rotation)):
    norm = float(np.linalg.norm(part))
    stated = float(getattr(ts, name)[i])
    if abs(norm - stated) > NORM_TOL:
      return (f"{', '.join(cols)}: L2 norm {norm!r} does not equal {name} = {stated!r} "
              f"(difference {abs(norm - stated):.3g}, tolerance {NORM_TOL})")
    for col, value in zip(cols, part):
      if abs(value) > bound + RANGE_TOL:
        return f"{col} = {float(value)!r} is outside [{-bound}, {bound}]"

  height = float(_HEIGHT_COEF[OBJECT_TYPES.index(type_name)] @ ts.dims[i])
  if not clearance_ok(height, float(err[1]), ranges, tol=RANGE_TOL):
    return (f"wrist_y = {float(err[1])!r} fails the vertical-clearance check h/2 - wrist_y - "
            f"{ranges.palm_half_height} >= {ranges.min_ground_clearance} for h = {height!r} "
            f"(allowed: wrist_y <= {float(max_wrist_y(height, ranges))!r})")
  return None


def validate(
    test_set: TestSet, ranges: CaseRanges = DEFAULT_RANGES, source: str = "<test set>",
    line_numbers: Sequence[int] | None = None,
) -> None:
  """Check every row of a test set against the schema and the case definition.

  Checked per row, first problem reported: known object type; finite numbers; used sizes and mass in range
  (tolerance RANGE_TOL); unused dimensions exactly 0; positive inertia factor; trans_l2_error = k cm and
  rot_l2_error = 2k deg for the same integer k in 0..7 (tolerance NORM_TOL); the norms of (wrist_x, wrist_y,
  wrist_z) and (wrist_roll, wrist_pitch, wrist_yaw) equal them (NORM_TOL); each component within its per-axis bound;
  the vertical-clearance check.

  Args:
    test_set: the cases.
    ranges: allowed ranges.
    source: file name (or a description) for messages.
    line_numbers: (N,) line of each row in the file; by default row i is on line i + 2 (header on line 1).

  Raises:
    CaseFileError: naming the source, the 1-based data row and its line, the field and the allowed values.
  """
  if len(test_set) == 0:
    raise CaseFileError(f"{source}: no test cases (expected data rows after the header)")
  for i in range(len(test_set)):
    problem = _row_problem(test_set, i, ranges)
    if problem is not None:
      line = line_numbers[i] if line_numbers is not None else i + 2
      raise CaseFileError(f"{source}: data row {i + 1} (line {line}): {problem}")


def load_test_cases(path: str | Path, ranges: CaseRanges = DEFAULT_RANGES) -> TestSet:
  """Read and validate a test-case CSV in the authors' schema (CSV_COLUMNS; extra columns are ignored).

  Args:
    path: CSV file, e.g. the authors' ``paper_test_cases.csv`` or one written by :meth:`TestSet.save_csv`.
    ranges: allowed ranges for the validation.

  Returns:
    TestSet in file order.

  Raises:
    CaseFileError: wrong field count, non-numeric or non-finite value, or any check of :func:`validate`; the message
      names the file, the data row (1-based) and line, and the field.
    CaseFileFormatError: (a CaseFileError) a file that is unreadable, empty, binary, UTF-16, not UTF-8 text, not
      CSV, or lacks a column of the header; the message names the file and the problem.
  """
  source = str(path)
  with io.StringIO(_read_case_text(path, source), newline="") as f:
    reader = csv.reader(f)
    try:
      header = next(reader, None)
    except csv.Error as e:
      raise CaseFileFormatError(f"{source}: line 1 (header): not a CSV file ({e})") from None
    if header is None:
      raise CaseFileFormatError(f"{source}: empty file; expected a header line with columns {', '.join(CSV_COLUMNS)}")
    header = [h.strip() for h in header]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
      if len(missing) == len(CSV_COLUMNS):
        raise CaseFileFormatError(f"{source}: line 1 (header): none of the test-case columns, not a test-case CSV; "
                                  f"required columns: {', '.join(CSV_COLUMNS)}")
      raise CaseFileFormatError(f"{source}: line 1 (header): missing column(s) {', '.join(missing)}; required "
                                f"columns: {', '.join(CSV_COLUMNS)}")
    duplicated = sorted({c for c in CSV_COLUMNS if header.count(c) > 1})
    if duplicated:
      raise CaseFileFormatError(f"{source}: line 1 (header): duplicated column(s) {', '.join(duplicated)}")
    index = {c: header.index(c) for c in CSV_COLUMNS}

    types, numbers, lines = [], [], []
    rows = _csv_rows(reader, source)
    for row in rows:
      if not any(cell.strip() for cell in row):
        continue  # blank lines (e.g. a trailing newline) carry no case
      where = f"{source}: data row {len(types) + 1} (line {reader.line_num})"
      if len(row) != len(header):
        raise CaseFileError(f"{where}: {len(row)} fields, but the header has {len(header)}")
      values = []
      for c in CSV_COLUMNS[1:]:
        text = row[index[c]].strip()
        try:
          value = float(text)
        except ValueError:
          raise CaseFileError(f"{where}: {c} = {text!r} is not a number") from None
        if not math.isfinite(value):
          raise CaseFileError(f"{where}: {c} = {text!r} is not finite")
        values.append(value)
      types.append(row[index["object_type"]].strip())
      numbers.append(values)
      lines.append(reader.line_num)
  if not types:
    raise CaseFileError(f"{source}: no data rows after the header")

  cols = np.array(numbers, dtype=np.float64)
  test_set = TestSet(
      object_type=np.array(types),
      trans_l2_error=cols[:, 0],
      rot_l2_error=cols[:, 1],
      wrist_error=cols[:, 2:8],
      dims=cols[:, 8:11],
      mass=cols[:, 11],
      inertia_scaling_factor=cols[:, 12],
  )
  validate(test_set, ranges, source, lines)
  return test_set


#: Largest test-case file read (the authors' 240 cases take 60 kB).
_MAX_CASE_FILE_BYTES = 64 << 20
#: Byte-order marks of encodings other than UTF-8, longest first (UTF-32 LE starts like UTF-16 LE).
_OTHER_BOMS = ((b"\xff\xfe\x00\x00", "UTF-32"), (b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe", "UTF-16"),
               (b"\xfe\xff", "UTF-16"))



def test_set_path(cases: str | None) -> Path | None:
  """The CSV file of a test set named as in :data:`CASE_SETS` or given as a path; None for the generated set."""
  if cases in (None, "generated"):
    return None
  if cases == "authors":
    from mjx_grasp.assets import paper_test_cases_path

    return paper_test_cases_path()
  return Path(cases)


def load_test_set(cases: str | None) -> TestSet:
  """The test set named as in :data:`CASE_SETS` (None: the generated one) or read from a CSV file.

  Raises:
    ValueError: a malformed case file (:func:`load_test_cases`).
  """
  path = test_set_path(cases)
  return load_test_cases(path) if path else generate_test_set()


def _read_case_text(path: str | Path, source: str) -> str:
  """The text of a test-case file, or CaseFileFormatError naming the file and what keeps it from being CSV text."""
  try:
    with open(path, "rb") as f:
      data = f.read(_MAX_CASE_FILE_BYTES + 1)
  except IsADirectoryError:
    raise CaseFileFormatError(f"{source}: is a directory, not a test-case file") from None
  except OSError as e:
    raise CaseFileFormatError(f"{source}: cannot read test-case file ({e.strerror or e})") from None
  if len(data) > _MAX_CASE_FILE_BYTES:
    raise CaseFileFormatError(f"{source}: larger than {_MAX_CASE_FILE_BYTES >> 20} MiB; not a test-case file")
  if not data.strip():
    raise CaseFileFormatError(f"{source}: empty file; expected a header line with columns {', '.join(CSV_COLUMNS)}")
  for bom, name in _OTHER_BOMS:
    if data.startswith(bom):
      raise CaseFileFormatError(f"{source}: {name}-encoded text; save the test-case file as UTF-8 CSV")
  if b"\x00" in data:
    raise CaseFileFormatError(f"{source}: binary file (it contains NUL bytes; UTF-16 without a byte-order mark "
                              "looks the same); a test-case file is UTF-8 CSV text")
  try:
    return data.decode("utf-8-sig")
  except UnicodeDecodeError as e:
    line = data.count(b"\n", 0, e.start) + 1
    raise CaseFileFormatError(f"{source}: line {line}: not UTF-8 text (byte 0x{data[e.start]:02x} at offset "
                              f"{e.start}); a test-case file is UTF-8 CSV text") from None


def _csv_rows(reader, source: str):
  """The reader's rows; a CSV parse error becomes CaseFileFormatError naming the file and line."""
  while True:
    try:
      row = next(reader)
    except StopIteration:
      return
    except csv.Error as e:
      raise CaseFileFormatError(f"{source}: line {reader.line_num}: not valid CSV ({e})") from None
    yield row


# ---------------------------------------------------------------------------------------------------------------
# CLI


def _summary(test_set: TestSet) -> str:
  counts = {t: int(np.sum(test_set.object_type == t)) for t in OBJECT_TYPES}
  cases = len(np.unique(test_set.wrist_case))
  return (f"{len(test_set)} cases ({', '.join(f'{n} {t}' for t, n in counts.items())}; "
          f"{cases} wrist-error cases)")


def check_output_path(path: str | os.PathLike) -> str | None:
  """Why ``path`` cannot be written as an output file, or None.

  Checked before any work: the path must not be an existing directory, and its parent must exist, be a directory
  and be writable (an existing file must be writable too).
  """
  path = Path(path)
  parent = path.parent
  if path.is_dir():
    return "is a directory; give a file name"
  if not parent.exists():
    return f"directory {str(parent)!r} does not exist"
  if not parent.is_dir():
    return f"{str(parent)!r} is not a directory"
  if not os.access(parent, os.W_OK | os.X_OK):
    return f"directory {str(parent)!r} is not writable"
  if path.exists() and not os.access(path, os.W_OK):
    return "file exists and is not writable"
  return None


def main(argv: Sequence[str] | None = None) -> int:
  """``python -m mjx_grasp.cases --out FILE [--seed N]`` or ``--check FILE``; returns the exit status.

  Exit status: 0 when done or the file passes; 1 when ``--check``'s file is a test-case CSV with a bad row; 2 on a
  bad argument (``--out`` that cannot be written, ``--check`` of a file that is no readable test-case CSV).
  """
  parser = argparse.ArgumentParser(prog="python -m mjx_grasp.cases", description=__doc__.splitlines()[0])
  action = parser.add_mutually_exclusive_group(required=True)
  action.add_argument("--out", type=Path, help="write a generated test set to this CSV file")
  action.add_argument("--check", type=Path, help="validate this test-case CSV file")
  parser.add_argument("--seed", type=int, default=2022, help="seed of the generated set (default 2022)")
  args = parser.parse_args(argv)
  if args.out is not None:
    problem = check_output_path(args.out)
    if problem is not None:
      print(f"error: --out {args.out}: {problem}", file=sys.stderr)
      return 2
    test_set = generate_test_set(seed=args.seed)
    try:
      test_set.save_csv(args.out)
    except OSError as e:
      print(f"error: --out {args.out}: cannot write ({e.strerror or e})", file=sys.stderr)
      return 2
    print(f"wrote {_summary(test_set)}, seed {args.seed}, to {args.out}")
    return 0
  try:
    test_set = load_test_cases(args.check)
  except CaseFileFormatError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  except CaseFileError as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  print(f"{args.check}: OK, {_summary(test_set)}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
