"""The training-case sampler and the norm-constrained wrist-error draw (OI §3.3, §3.1 step 7, §3.4); pure JAX.

Fixed shapes throughout, so the rollout can ``vmap`` these over envs and call them inside ``jit``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp.cases.ranges import DEFAULT_RANGES, CaseRanges, clearance_ok, max_wrist_y, object_height
from mjx_grasp.types import OBJECT_TYPES, GraspCase

#: Candidates per training draw. A candidate fails the clearance check with probability 0.221 (box, cylinder) or
#: 0.395 (sphere) under the default ranges, so all 32 fail with probability 0.395**32 = 1.3e-13 (sphere) or
#: 0.221**32 = 1e-21 (box, cylinder); only then is the fallback used.
TRAIN_CANDIDATES = 32
#: Candidates per norm-constrained vector draw. The worst case under the default ranges (case H, 7 cm, on the
#: smallest sphere, r = 0.065 m, which allows wrist_y <= 0.003 m) accepts a candidate with probability 0.263
#: (Monte Carlo, 4e6 draws), so all 64 fail with probability (1 - 0.263)**64 = 3e-9; rotations (no clearance
#: constraint) accept >= 0.525, so all fail with probability <= 2e-21.
NORM_CANDIDATES = 64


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