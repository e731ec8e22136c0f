"""The 240-case test set (OI §3.4): generation with a fixed seed, the :class:`TestSet` table in the authors' CSV
schema, and its validation against the case definition.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path
from typing import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from mjx_grasp.cases.ranges import (CASE_ROT_NORMS, CASE_TRANS_NORMS, DEFAULT_RANGES, HEIGHT_COEF, CaseRanges,
                                    clearance_ok, max_wrist_y)
from mjx_grasp.types import OBJECT_TYPES, WRIST_CASES, GraspCase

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

#: Absolute tolerance of the norm checks (m for translation, rad for rotation).
NORM_TOL = 1e-6
#: Absolute tolerance of the range checks (m, kg, rad). Covers values printed with limited precision.
RANGE_TOL = 1e-6


class CaseFileError(ValueError):
  """A test-case file (or an in-memory test set) that breaks the schema or the case definition."""


class CaseFileFormatError(CaseFileError):
  """A test-case file that cannot be read as a test-case CSV at all: unreadable, empty, binary, not UTF-8 text, not
  CSV, or without the schema's header."""


# Names of the used dimensions of each type, for messages.
_DIM_NAMES: dict[str, tuple[str, ...]] = {
    "box": ("x", "y", "z"),
    "cylinder": ("radius", "length"),
    "sphere": ("radius",),
}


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
        y_max = float(max_wrist_y(float(HEIGHT_COEF[t] @ dims), ranges))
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

  height = float(HEIGHT_COEF[OBJECT_TYPES.index(type_name)] @ ts.dims[i])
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
