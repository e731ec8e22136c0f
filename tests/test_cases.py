"""Tests of mjx_grasp.cases: training sampler, norm-constrained wrist errors, test-set generation and CSV I/O."""

from __future__ import annotations

import csv
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_grasp import cases
from mjx_grasp.types import OBJECT_TYPES, WRIST_CASES

AUTHORS_FILE = Path(__file__).resolve().parents[2] / "shared" / "data" / "paper_test_cases.csv"
R = cases.DEFAULT_RANGES
DEG = math.pi / 180

# The 30 objects listed in the specification (OI §3.4), rounded there to 4 decimals (sizes) and 3 (mass).
LISTED_OBJECTS = {
    "sphere": [(0.0722, 0.302), (0.0788, 0.256), (0.0729, 0.345), (0.0727, 0.141), (0.0785, 0.261),
               (0.0675, 0.144), (0.0715, 0.174), (0.0672, 0.255), (0.0653, 0.354), (0.0759, 0.248)],
    "cylinder": [(0.0433, 0.2146, 0.391), (0.0335, 0.2134, 0.137), (0.0304, 0.1313, 0.302), (0.0455, 0.1341, 0.398),
                 (0.0422, 0.1621, 0.372), (0.0440, 0.1403, 0.125), (0.0481, 0.1535, 0.366), (0.0420, 0.1616, 0.268),
                 (0.0410, 0.1960, 0.400), (0.0371, 0.1607, 0.225)],
    "box": [(0.0725, 0.0652, 0.1780, 0.191), (0.0884, 0.0603, 0.1349, 0.187), (0.0915, 0.0654, 0.2148, 0.223),
            (0.0696, 0.0580, 0.1602, 0.125), (0.0648, 0.0954, 0.1914, 0.393), (0.0598, 0.0591, 0.1312, 0.380),
            (0.0581, 0.0634, 0.2122, 0.223), (0.0965, 0.0871, 0.1332, 0.198), (0.0883, 0.0752, 0.1657, 0.341),
            (0.0659, 0.0894, 0.1583, 0.246)],
}


@pytest.fixture(scope="module")
def test_set() -> cases.TestSet:
  return cases.generate_test_set(seed=2022)


@pytest.fixture(scope="module")
def csv_rows(tmp_path_factory, test_set) -> list[list[str]]:
  """The generated set as CSV rows (header first), the base of the malformed-file tests."""
  path = tmp_path_factory.mktemp("cases") / "generated.csv"
  test_set.save_csv(path)
  with open(path, newline="") as f:
    return list(csv.reader(f))


def _heights(object_type_index: np.ndarray, dims: np.ndarray) -> np.ndarray:
  """Independent height formula: box z, cylinder length, sphere 2r."""
  names = np.asarray(OBJECT_TYPES)[object_type_index]
  return np.where(names == "box", dims[..., 2], np.where(names == "cylinder", dims[..., 1], 2 * dims[..., 0]))


def _check_sizes_in_range(names: np.ndarray, dims: np.ndarray, mass: np.ndarray, tol: float = 0.0) -> None:
  bounds = {"sphere": [R.sphere_radius, (0, 0), (0, 0)],
            "cylinder": [R.cylinder_radius, R.cylinder_length, (0, 0)],
            "box": [R.box_xy, R.box_xy, R.box_z]}
  for name in OBJECT_TYPES:
    sel = names == name
    assert sel.any(), name
    for j, (lo, hi) in enumerate(bounds[name]):
      assert np.all(dims[sel, j] >= lo - tol) and np.all(dims[sel, j] <= hi + tol), (name, j)
  assert np.all(mass >= R.mass[0] - tol) and np.all(mass <= R.mass[1] + tol)


# ------------------------------------------------------------------------------------------------ generated test set


def test_generated_set_layout(test_set):
  n_cases = len(WRIST_CASES)
  assert len(test_set) == 240
  # Ordered like the authors' file: 80 spheres, then 80 cylinders, then 80 boxes.
  expected_types = np.repeat(["sphere", "cylinder", "box"], 10 * n_cases)
  np.testing.assert_array_equal(test_set.object_type, expected_types)
  # Rows grouped by object, cases A..H within an object.
  np.testing.assert_array_equal(test_set.wrist_case, np.tile(np.arange(n_cases), 30))
  dims = test_set.dims.reshape(30, n_cases, 3)
  mass = test_set.mass.reshape(30, n_cases)
  assert np.all(dims == dims[:, :1]) and np.all(mass == mass[:, :1])
  for name in OBJECT_TYPES:
    sel = test_set.object_type == name
    objects = np.unique(np.column_stack([test_set.dims[sel], test_set.mass[sel]]), axis=0)
    assert objects.shape[0] == 10, name
  np.testing.assert_array_equal(test_set.inertia_scaling_factor, 10.0)


def test_generated_set_exact_norms_and_ranges(test_set):
  k = np.tile(np.arange(8), 30)
  np.testing.assert_allclose(np.linalg.norm(test_set.wrist_error[:, :3], axis=1), k / 100, rtol=0, atol=1e-9)
  np.testing.assert_allclose(np.linalg.norm(test_set.wrist_error[:, 3:], axis=1), 2 * k * DEG, rtol=0, atol=1e-9)
  np.testing.assert_array_equal(test_set.trans_l2_error, np.asarray(cases.CASE_TRANS_NORMS)[k])
  np.testing.assert_array_equal(test_set.rot_l2_error, np.asarray(cases.CASE_ROT_NORMS)[k])
  assert np.all(np.abs(test_set.wrist_error[:, :3]) <= R.wrist_translation)
  assert np.all(np.abs(test_set.wrist_error[:, 3:]) <= R.wrist_rotation)
  _check_sizes_in_range(test_set.object_type, test_set.dims, test_set.mass)
  h = _heights(test_set.object_type_index, test_set.dims)
  assert np.all(h / 2 - test_set.wrist_error[:, 1] - 0.042 >= 0.02)


def test_generated_set_is_deterministic_per_seed(test_set):
  again = cases.generate_test_set(seed=2022)
  other = cases.generate_test_set(seed=7)
  np.testing.assert_array_equal(again.wrist_error, test_set.wrist_error)
  np.testing.assert_array_equal(again.dims, test_set.dims)
  assert not np.array_equal(other.dims, test_set.dims)
  assert not np.array_equal(other.wrist_error, test_set.wrist_error)


def test_generated_set_uses_clipped_direction_sampling(test_set):
  # The first/third components are clipped to the bound, so large cases put mass exactly on +-B (as the authors'
  # file does), and the second component (wrist_y, pitch) is the completed one. Pooled over 30 objects x H, G.
  big = test_set.wrist_case >= 6
  err = test_set.wrist_error[big]
  on_bound = np.isin(np.abs(err[:, [0, 2, 3, 5]]), [R.wrist_translation, R.wrist_rotation])
  assert on_bound.any()
  assert not np.any(np.abs(err[:, [1, 4]]) == R.wrist_translation)


def test_to_grasp_cases(test_set):
  for as_numpy in (False, True):
    g = test_set.to_grasp_cases(as_numpy=as_numpy)
    assert isinstance(g.size, np.ndarray) == as_numpy
    assert g.batch_shape == (240,)
    assert g.object_type.dtype == jnp.int32 and g.wrist_case.dtype == jnp.int32 and g.case_id.dtype == jnp.int32
    assert g.size.dtype == jnp.float32 and g.mass.dtype == jnp.float32 and g.wrist_error.dtype == jnp.float32
    assert g.size.shape == (240, 3) and g.wrist_error.shape == (240, 6)
    np.testing.assert_array_equal(np.asarray(g.case_id), np.arange(240))
    np.testing.assert_array_equal(np.asarray(g.wrist_case), np.tile(np.arange(8), 30))
    np.testing.assert_array_equal(np.asarray(g.object_type), np.repeat([2, 1, 0], 80))
    np.testing.assert_allclose(np.asarray(g.wrist_error), test_set.wrist_error, rtol=1e-6, atol=1e-9)


# ------------------------------------------------------------------------------------------------ CSV I/O


def test_csv_round_trip(tmp_path, test_set):
  path = tmp_path / "sub" / "cases.csv"
  test_set.save_csv(path)
  loaded = cases.load_test_cases(path)
  for field in dataclasses.fields(cases.TestSet):
    np.testing.assert_array_equal(getattr(loaded, field.name), getattr(test_set, field.name), err_msg=field.name)
  with open(path) as f:
    assert f.readline().strip().split(",") == list(cases.CSV_COLUMNS)


@pytest.mark.skipif(not AUTHORS_FILE.exists(), reason="shared data (../shared) not present")
def test_authors_file_loads_and_matches_listed_objects():
  ts = cases.load_test_cases(AUTHORS_FILE)
  assert len(ts) == 240
  np.testing.assert_array_equal(ts.wrist_case, np.tile(np.arange(8), 30))
  h = _heights(ts.object_type_index, ts.dims)
  assert np.all(h / 2 - ts.wrist_error[:, 1] - 0.042 >= 0.02)
  for name, listed in LISTED_OBJECTS.items():
    sel = ts.object_type == name
    assert sel.sum() == 80, name
    n_used = len(listed[0]) - 1
    objects = np.unique(np.column_stack([ts.dims[sel, :n_used], ts.mass[sel]]), axis=0)
    assert objects.shape[0] == len(listed) == 10, name
    assert np.all(ts.dims[sel, n_used:] == 0)
    for obj in np.asarray(listed):
      # Rounded listing: sizes to 1e-4 m, mass to 1e-3 kg (one listed mass, 0.380 for 0.37945, is off by one
      # in the last digit, hence the mass slack of 1e-3).
      close = np.all(np.abs(objects[:, :n_used] - obj[:n_used]) <= 5.1e-5, axis=1)
      close &= np.abs(objects[:, -1] - obj[-1]) <= 1e-3
      assert close.sum() == 1, (name, obj)
  g = ts.to_grasp_cases()
  assert g.batch_shape == (240,)


def _write(tmp_path: Path, rows: list[list[str]], name: str = "bad.csv") -> Path:
  path = tmp_path / name
  with open(path, "w", newline="") as f:
    csv.writer(f, lineterminator="\n").writerows(rows)
  return path


def _modified(rows: list[list[str]], data_row: int, column: str, value: str) -> list[list[str]]:
  out = [list(r) for r in rows]
  out[data_row][rows[0].index(column)] = value
  return out


def _expect_error(path: Path, *fragments: str) -> str:
  with pytest.raises(cases.CaseFileError) as info:
    cases.load_test_cases(path)
  message = str(info.value)
  assert path.name in message
  for fragment in fragments:
    assert fragment in message, (fragment, message)
  return message


def test_missing_column(tmp_path, csv_rows):
  drop = csv_rows[0].index("mass")
  rows = [[c for j, c in enumerate(r) if j != drop] for r in csv_rows]
  _expect_error(_write(tmp_path, rows), "missing column", "mass", "line 1")


def test_unknown_object_type(tmp_path, csv_rows):
  path = _write(tmp_path, _modified(csv_rows, 3, "object_type", "cube"))
  _expect_error(path, "data row 3", "line 4", "object_type", "'cube'", "'box'", "'cylinder'", "'sphere'")


def test_translation_norm_mismatch(tmp_path, csv_rows):
  row = 3  # a sphere case C: translation 2 cm
  x = float(csv_rows[row][csv_rows[0].index("wrist_x")])
  path = _write(tmp_path, _modified(csv_rows, row, "wrist_x", repr(x + 1e-4)))
  _expect_error(path, "data row 3", "wrist_x", "trans_l2_error", "tolerance")


def test_rotation_norm_mismatch(tmp_path, csv_rows):
  pitch = float(csv_rows[5][csv_rows[0].index("wrist_pitch")])
  path = _write(tmp_path, _modified(csv_rows, 5, "wrist_pitch", repr(pitch * 1.01)))
  _expect_error(path, "data row 5", "wrist_pitch", "rot_l2_error")


def test_norm_not_a_case_norm(tmp_path, csv_rows):
  path = _write(tmp_path, _modified(csv_rows, 2, "trans_l2_error", "0.015"))
  _expect_error(path, "data row 2", "trans_l2_error", "k cm")


def test_out_of_range_size(tmp_path, csv_rows):
  path = _write(tmp_path, _modified(csv_rows, 4, "dimension_1", "0.5"))
  _expect_error(path, "data row 4", "line 5", "dimension_1", "sphere radius", "[0.065, 0.08]")


def test_out_of_range_mass(tmp_path, csv_rows):
  row = 200  # a box
  assert csv_rows[row][0] == "box"
  path = _write(tmp_path, _modified(csv_rows, row, "mass", "0.05"))
  _expect_error(path, "data row 200", "mass", "[0.1, 0.4]")


def test_nonzero_unused_dimension(tmp_path, csv_rows):
  assert csv_rows[100][0] == "cylinder"
  path = _write(tmp_path, _modified(csv_rows, 100, "dimension_3", "0.01"))
  _expect_error(path, "data row 100", "dimension_3", "must be 0")


def test_non_numeric_value(tmp_path, csv_rows):
  path = _write(tmp_path, _modified(csv_rows, 7, "wrist_yaw", "abc"))
  _expect_error(path, "data row 7", "wrist_yaw", "not a number")


def test_clearance_violation(tmp_path, csv_rows, test_set):
  # Flip wrist_y upward on a row where that breaks h/2 - e_y - 0.042 >= 0.02 (norms and bounds stay valid).
  h = _heights(test_set.object_type_index, test_set.dims)
  flippable = np.nonzero(-test_set.wrist_error[:, 1] > h / 2 - 0.062 + 1e-3)[0]
  assert flippable.size > 0
  i = int(flippable[0])
  y = test_set.wrist_error[i, 1]
  path = _write(tmp_path, _modified(csv_rows, i + 1, "wrist_y", repr(float(-y))))
  _expect_error(path, f"data row {i + 1}", "wrist_y", "vertical-clearance")


def test_validate_in_memory_set(test_set):
  test_set.validate()  # a generated set is valid
  wrist = test_set.wrist_error.copy()
  wrist[9, 3:] = wrist[10, 3:]  # row 10 gets the rotation of the next case: rot norm != rot_l2_error
  bad = dataclasses.replace(test_set, wrist_error=wrist)
  with pytest.raises(cases.CaseFileError, match=r"data row 10 \(line 11\).*wrist_roll"):
    bad.validate(source="mem")
  rot = test_set.rot_l2_error.copy()
  rot[9] = cases.CASE_ROT_NORMS[3]  # a valid norm of another case than its translation's
  with pytest.raises(cases.CaseFileError, match=r"data row 10 .*rot_l2_error.*case D"):
    dataclasses.replace(test_set, rot_l2_error=rot).validate()


def test_empty_and_header_only_files(tmp_path, csv_rows):
  _expect_error(_write(tmp_path, [], "empty.csv"), "empty file")
  _expect_error(_write(tmp_path, csv_rows[:1], "header.csv"), "no data rows")


# ------------------------------------------------------------------------------------------------ validate_case


def test_validate_case():
  cases.validate_case("sphere", [0.07, 0, 0], 0.2)
  cases.validate_case("cylinder", (0.04, 0.2), 0.3)
  cases.validate_case(0, (0.05, 0.06, 0.2), 0.3)  # box by index
  with pytest.raises(ValueError, match=r"object_type must be one of \('box', 'cylinder', 'sphere'\), got 'cube'"):
    cases.validate_case("cube", [0.07, 0, 0], 0.2)
  with pytest.raises(ValueError, match=r"size\[0\] \(sphere radius\).*\[0.065, 0.08\]"):
    cases.validate_case("sphere", [0.2, 0, 0], 0.2)
  with pytest.raises(ValueError, match=r"size\[2\] \(box z\).*\[0.13, 0.23\]"):
    cases.validate_case("box", [0.05, 0.05, 0.3], 0.2)
  with pytest.raises(ValueError, match=r"size\[2\].*must be 0"):
    cases.validate_case("cylinder", [0.04, 0.2, 0.1], 0.2)
  with pytest.raises(ValueError, match=r"mass.*\[0.1, 0.4\]"):
    cases.validate_case("cylinder", [0.04, 0.2, 0.0], 1.0)
  with pytest.raises(ValueError, match="entries"):
    cases.validate_case("box", [0.05], 0.2)


# ------------------------------------------------------------------------------------------------ training sampler


@pytest.fixture(scope="module")
def training_batch():
  keys = jax.random.split(jax.random.key(123), 4096)
  batch = jax.jit(jax.vmap(cases.sample_training_case))(keys)
  return keys, jax.tree.map(np.asarray, batch)


def test_training_sampler_of_one_type(training_batch):
  """A fixed object type gives cases of that type with the same size ranges as the mixed sampler's."""
  keys, mixed = training_batch
  for t in range(3):
    one = jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda k, t=t: cases.sample_training_case(k, object_type=t)))(
        keys[:1024]))
    assert (one.object_type == t).all()
    ref = mixed.size[mixed.object_type == t]
    np.testing.assert_allclose(one.size.min(0), ref.min(0), atol=0.01)
    np.testing.assert_allclose(one.size.max(0), ref.max(0), atol=0.01)
  with pytest.raises(ValueError, match=r"object_type must be None or an index in \[0, 3\)"):
    cases.sample_training_case(keys[0], object_type=3)


def test_training_sampler_types_uniform(training_batch):
  _, batch = training_batch
  counts = np.bincount(batch.object_type, minlength=3)
  assert counts.shape == (3,)
  expected = len(batch.object_type) / 3
  chi2 = np.sum((counts - expected) ** 2 / expected)
  assert chi2 < 13.82, counts  # chi-square, 2 dof, p = 0.001


def test_training_sampler_ranges_and_clearance(training_batch):
  _, batch = training_batch
  assert batch.size.dtype == np.float32 and batch.wrist_error.dtype == np.float32
  assert batch.object_type.dtype == np.int32
  names = np.asarray(OBJECT_TYPES)[batch.object_type]
  _check_sizes_in_range(names, batch.size.astype(np.float64), batch.mass.astype(np.float64), tol=1e-6)
  assert np.all(np.abs(batch.wrist_error[:, :3]) <= R.wrist_translation + 1e-7)
  assert np.all(np.abs(batch.wrist_error[:, 3:]) <= R.wrist_rotation + 1e-7)
  h = _heights(batch.object_type, batch.size.astype(np.float64))
  assert np.all(h / 2 - batch.wrist_error[:, 1].astype(np.float64) - 0.042 >= 0.02 - 1e-6)
  np.testing.assert_array_equal(batch.wrist_case, -1)
  np.testing.assert_array_equal(batch.case_id, -1)


def test_training_sampler_distribution(training_batch):
  _, batch = training_batch
  # Unconstrained components are U[-B, B]: mean 0, std B/sqrt(3) (5-sigma-ish bounds at n = 4096).
  bound = R.wrist_bounds()
  for j in (0, 2, 3, 4, 5):
    column = batch.wrist_error[:, j]
    assert abs(column.mean()) < 0.05 * bound[j], j
    assert abs(column.std() - bound[j] / math.sqrt(3)) < 0.05 * bound[j], j
  # The clearance constraint is a rejection, not a clamp: no sample sits on the bound wrist_y = h/2 - 0.062.
  h = _heights(batch.object_type, batch.size.astype(np.float64))
  assert np.sum(np.abs(batch.wrist_error[:, 1] - (h / 2 - 0.062)) < 1e-7) == 0
  # Spheres (h/2 <= 0.08) cannot have wrist_y > 0.018, yet boxes and cylinders can.
  sphere = batch.object_type == OBJECT_TYPES.index("sphere")
  assert batch.wrist_error[sphere, 1].max() <= 0.018 + 1e-6
  assert batch.wrist_error[~sphere, 1].max() > 0.03


def test_training_sampler_deterministic(training_batch):
  keys, batch = training_batch
  single = jax.jit(cases.sample_training_case)
  for i in (0, 17):
    one = jax.tree.map(np.asarray, single(keys[i]))
    again = jax.tree.map(np.asarray, single(keys[i]))
    for a, b, c in zip(jax.tree.leaves(one), jax.tree.leaves(again), jax.tree.leaves(jax.tree.map(lambda x: x[i],
                                                                                                      batch))):
      np.testing.assert_array_equal(a, b)
      np.testing.assert_allclose(a, c, rtol=1e-6)
  assert not np.array_equal(batch.wrist_error[0], batch.wrist_error[1])


def test_training_sampler_fallback_stays_valid():
  # One candidate only: about a quarter to two fifths of the draws fail the check and take the clamped fallback.
  keys = jax.random.split(jax.random.key(5), 1024)
  batch = jax.jit(jax.vmap(lambda k: cases.sample_training_case(k, num_candidates=1)))(keys)
  h = _heights(np.asarray(batch.object_type), np.asarray(batch.size, np.float64))
  y = np.asarray(batch.wrist_error[:, 1], np.float64)
  assert np.all(h / 2 - y - 0.042 >= 0.02 - 1e-6)
  clamped = np.abs(y - (h / 2 - 0.062)) < 1e-6
  assert 0.1 < clamped.mean() < 0.6
  assert np.all(np.abs(y) <= R.wrist_translation + 1e-7)


# ------------------------------------------------------------------------------------------------ norm sampler


@pytest.fixture(scope="module")
def norm_sampler():
  def draw(key, k, height):
    return cases.sample_wrist_error_with_norms(
        key, jnp.asarray(cases.CASE_TRANS_NORMS)[k], jnp.asarray(cases.CASE_ROT_NORMS)[k], height=height)

  return jax.jit(jax.vmap(jax.vmap(draw, in_axes=(0, None, None)), in_axes=(None, 0, None)))


def test_norm_sampler_exact_norms_in_range(norm_sampler):
  keys = jax.random.split(jax.random.key(11), 2048)
  for height in (0.13, 0.23):  # the smallest sphere is the hardest clearance case
    err = np.asarray(norm_sampler(keys, jnp.arange(8), height), np.float64)  # (8, 2048, 6)
    assert err.shape == (8, 2048, 6)
    trans = np.asarray(cases.CASE_TRANS_NORMS)[:, None]
    rot = np.asarray(cases.CASE_ROT_NORMS)[:, None]
    np.testing.assert_allclose(np.linalg.norm(err[..., :3], axis=-1), np.broadcast_to(trans, (8, 2048)), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(err[..., 3:], axis=-1), np.broadcast_to(rot, (8, 2048)), atol=1e-6)
    assert np.all(np.abs(err[..., :3]) <= R.wrist_translation + 1e-7)
    assert np.all(np.abs(err[..., 3:]) <= R.wrist_rotation + 1e-7)
    assert np.all(height / 2 - err[..., 1] - 0.042 >= 0.02 - 1e-6)
    for k in range(1, 8):
      # Random directions with both signs, and (almost) never the fallback vector (|x| = |y| = |z|).
      assert (err[k, :, 0] > 0).mean() > 0.3 and (err[k, :, 0] < 0).mean() > 0.3
      assert (err[k, :, 1] < 0).any() and (err[k, :, 1] > 0).any()
      fallback = np.all(np.abs(np.abs(err[k, :, :3]) - trans[k] / math.sqrt(3)) < 1e-7, axis=-1)
      assert fallback.mean() < 0.01
    # Case H: first/third components are clipped onto the bound with positive probability (as in the original).
    assert np.any(np.abs(err[7, :, 0]) == np.float32(R.wrist_translation))
    assert np.any(np.abs(err[7, :, 5]) == np.float32(R.wrist_rotation))


def test_norm_sampler_without_height_and_fallback():
  keys = jax.random.split(jax.random.key(3), 1024)
  free = jax.jit(jax.vmap(lambda k: cases.sample_wrist_error_with_norms(k, 0.05, 10 * DEG)))(keys)
  free = np.asarray(free, np.float64)
  # Without a height, wrist_y is free to exceed the smallest sphere's limit (0.003 m).
  assert (free[:, 1] > 0.01).mean() > 0.1
  np.testing.assert_allclose(np.linalg.norm(free[:, :3], axis=1), 0.05, atol=1e-6)
  # One candidate: many draws fail and take the fallback, which must still be exact and valid.
  one = jax.jit(jax.vmap(lambda k: cases.sample_wrist_error_with_norms(
      k, 0.07, 14 * DEG, height=0.13, num_candidates=1)))(keys)
  one = np.asarray(one, np.float64)
  np.testing.assert_allclose(np.linalg.norm(one[:, :3], axis=1), 0.07, atol=1e-6)
  np.testing.assert_allclose(np.linalg.norm(one[:, 3:], axis=1), 14 * DEG, atol=1e-6)
  assert np.all(0.13 / 2 - one[:, 1] - 0.042 >= 0.02 - 1e-6)
  assert np.all(np.abs(one[:, :3]) <= R.wrist_translation + 1e-7)
  assert np.all(np.abs(one[:, 3:]) <= R.wrist_rotation + 1e-7)
  fallback = np.all(np.abs(np.abs(one[:, :3]) - 0.07 / math.sqrt(3)) < 1e-7, axis=-1)
  assert 0.3 < fallback.mean() < 0.95


# ------------------------------------------------------------------------------------------------ ranges and CLI


def test_custom_ranges():
  ranges = cases.CaseRanges(sphere_radius=(0.07, 0.071), mass=(0.5, 0.6))
  ts = cases.generate_test_set(seed=1, ranges=ranges, objects_per_type=2)
  assert len(ts) == 48
  sphere = ts.object_type == "sphere"
  assert np.all((ts.dims[sphere, 0] >= 0.07) & (ts.dims[sphere, 0] <= 0.071))
  assert np.all((ts.mass >= 0.5) & (ts.mass <= 0.6))
  ts.validate(ranges)
  with pytest.raises(cases.CaseFileError, match=r"mass .*\[0.1, 0.4\]"):
    ts.validate()  # outside the default mass range
  batch = jax.vmap(lambda k: cases.sample_training_case(k, ranges))(jax.random.split(jax.random.key(0), 64))
  mass = np.asarray(batch.mass)
  assert np.all((mass >= 0.5) & (mass <= 0.6 + 1e-6))
  with pytest.raises(ValueError, match="CaseRanges.mass"):
    cases.CaseRanges(mass=(0.5, 0.1))


def test_cli_out_and_check(tmp_path, csv_rows, capsys):
  out = tmp_path / "gen.csv"
  assert cases.main(["--out", str(out), "--seed", "3"]) == 0
  printed = capsys.readouterr().out
  assert "240 cases" in printed and str(out) in printed and printed.count("\n") == 1
  assert len(cases.load_test_cases(out)) == 240
  assert cases.main(["--check", str(out)]) == 0
  assert "OK" in capsys.readouterr().out
  bad = _write(tmp_path, _modified(csv_rows, 3, "object_type", "cube"))
  assert cases.main(["--check", str(bad)]) == 1
  assert "data row 3" in capsys.readouterr().err


def test_cli_module_entry_point(tmp_path, test_set):
  path = tmp_path / "cases.csv"
  test_set.save_csv(path)
  result = subprocess.run([sys.executable, "-m", "mjx_grasp.cases", "--check", str(path)], capture_output=True,
                          text=True, cwd=Path(__file__).resolve().parents[1], timeout=120)
  assert result.returncode == 0, result.stderr
  assert "OK" in result.stdout
