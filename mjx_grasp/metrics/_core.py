"""Constants, checks and small helpers shared by the grasp metrics; the result type and the friction-cone edges."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

STANDARD_GRAVITY = 9.81

# Numerical tolerances, in units of the dtype's machine epsilon times the scale of the point set. A triple whose
# triangle height is below _DEGENERATE_ULPS * eps * scale is numerically collinear: the plane it spans is noise.
# The origin counts as strictly inside the hull only if its distance to every candidate facet exceeds
# _INSIDE_ULPS * eps * scale; below that, rounding cannot tell "inside" from "on the boundary" (planar hulls).
_DEGENERATE_ULPS = 64.0
_INSIDE_ULPS = 64.0
# Relative singular-value cutoff of the grasp-matrix pseudoinverse, in machine epsilons. A constant (not numpy's
# max(M, N) * eps) keeps delta_task independent of how many padded slots the grasp carries.
_PINV_ULPS = 256.0
_HIGHEST = jax.lax.Precision.HIGHEST


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GraspQuality:
  """All grasp metrics of one grasp, with flags that explain zeros.

  Every field is a scalar array for one grasp; vmapped calls add leading batch axes.

  Attributes:
    epsilon_f: () float, force epsilon (distance from the origin to the nearest facet of the force hull), >= 0.
    epsilon_tau: () float, torque epsilon, same for the torque hull of unit edge forces, m, >= 0.
    delta_cur: () float, slip margin of the current contact forces, N (can be negative).
    delta_task: () float, slip margin after adding the task forces, minimum over task wrenches, N.
    num_contacts: () int32, active contacts (mask set and a usable normal).
    enough_contacts: () bool, num_contacts >= 2 (the epsilons need two contacts).
    force_origin_inside: () bool, the origin lies strictly inside the force hull.
    torque_origin_inside: () bool, the origin lies strictly inside the torque hull.
    finite_input: () bool, every input that takes part is finite; if False every metric is 0.
  """

  epsilon_f: jax.Array
  epsilon_tau: jax.Array
  delta_cur: jax.Array
  delta_task: jax.Array
  num_contacts: jax.Array
  enough_contacts: jax.Array
  force_origin_inside: jax.Array
  torque_origin_inside: jax.Array
  finite_input: jax.Array

  def replace(self, **changes: Any) -> "GraspQuality":
    """Returns a copy with the given fields replaced."""
    return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------------------------------------------
# Small numerical helpers.


def _float_dtype(*xs: ArrayLike) -> Any:
  """The inputs' common float type, at least float32 (half precision cannot resolve the hull facets)."""
  dtype = jnp.result_type(*xs)
  if not jnp.issubdtype(dtype, jnp.floating) or jnp.finfo(dtype).bits < 32:
    dtype = jnp.promote_types(jnp.result_type(float), jnp.float32)
  return dtype


def _check_points(name: str, x: jax.Array, n: int | None = None) -> None:
  if x.ndim != 2 or x.shape[-1] != 3 or (n is not None and x.shape[0] != n):
    want = "(n, 3)" if n is None else f"({n}, 3)"
    raise ValueError(f"{name} must have shape {want} for one grasp (vmap for batches), got {x.shape}")


def _check_mask(mask: jax.Array, n: int) -> None:
  if mask.shape != (n,):
    raise ValueError(f"mask must have shape ({n},) (one flag per contact slot), got {mask.shape}")


def _check_num_edges(num_edges: int) -> None:
  if not isinstance(num_edges, (int, np.integer)) or isinstance(num_edges, bool) or num_edges < 1:
    raise ValueError(f"num_edges must be a positive Python int (it fixes array shapes), got {num_edges!r}")


def _pow2_scale(x: jax.Array, keep: jax.Array) -> jax.Array:
  """A power of two near max |x[keep]| (1 if that is 0), without gradient.

  The metrics are positively homogeneous in their points or forces, so dividing by it and multiplying back is exact
  (powers of two) and keeps squares of huge or tiny inputs from overflowing or underflowing.
  """
  keep = jnp.broadcast_to(keep[..., None] if keep.ndim == x.ndim - 1 else keep, x.shape)
  top = jnp.max(jnp.where(keep, jnp.abs(x), 0))
  _, expo = jnp.frexp(jax.lax.stop_gradient(top))
  return jnp.where(top > 0, jnp.ldexp(jnp.ones((), x.dtype), expo), 1).astype(x.dtype)


def _sum_sq(x: jax.Array) -> jax.Array:
  return jnp.sum(x * x, axis=-1)


def _safe_norm(x: jax.Array) -> jax.Array:
  """Euclidean norm over the last axis whose gradient at 0 is 0 instead of NaN."""
  sq = _sum_sq(x)
  pos = sq > 0
  return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1)), 0)


def _rows_finite(x: jax.Array) -> jax.Array:
  return jnp.all(jnp.isfinite(x), axis=-1)


def _clean(x: jax.Array, keep: jax.Array) -> jax.Array:
  """Zeros the rows not kept and every non-finite entry, before any arithmetic touches them.

  This is the first half of the double-where trick: the cotangent of a replaced entry is exactly 0, so a NaN in a
  masked slot can reach neither the value nor the gradient.
  """
  keep = keep[..., None] if keep.ndim == x.ndim - 1 else keep
  return jnp.where(keep & jnp.isfinite(x), x, 0)


def _unit_normals(normals: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Normalizes (n, 3) normals; returns (unit normals, usable flag). Unusable rows are returned as +z.

  A normal is usable if it is finite and not exactly zero. Each row is first divided by a power of two near its
  largest component, so squaring neither overflows (1e30) nor underflows (1e-30) and the direction stays exact.
  """
  finite = _rows_finite(normals)
  nrm = jnp.where(finite[:, None], normals, 0)
  top = jnp.max(jnp.abs(nrm), axis=-1)
  _, expo = jnp.frexp(top)
  nrm = nrm / jnp.where(top > 0, jnp.ldexp(jnp.ones((), nrm.dtype), expo), 1)[:, None]
  sq = _sum_sq(nrm)
  ok = finite & (top > 0) & (sq > 0)
  inv = jax.lax.rsqrt(jnp.where(ok, sq, 1))
  unit = jnp.where(ok[:, None], nrm * inv[:, None], jnp.array([0, 0, 1], nrm.dtype))
  return unit, ok


# --------------------------------------------------------------------------------------------------------------
# Contact frames and friction cones.


def _tangent_basis(n: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Right-handed tangent basis (t1, t2) of unit normals n (..., 3), with (n, t1, t2) orthonormal.

  t1 = R x and t2 = R y for R the shortest-arc rotation taking world z to n (Frisvad 2012):
  t1 = (1 - a n_x^2, -a n_x n_y, -n_x), a = 1 / (1 + n_z). It is smooth everywhere except at n = -z, where no
  continuous choice exists (a tangent field on the sphere must vanish somewhere); that pole sits at a hand pushing
  straight down, far from the near-horizontal normals of side grasps. Near the pole 1 + n_z cancels catastrophically,
  so for n_z < 0 the identity 1 + n_z = (n_x^2 + n_y^2) / (1 - n_z) of unit vectors gives a in full precision. At
  the pole itself the limit along +x is used.
  """
  nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
  rho_sq = nx * nx + ny * ny
  at_pole = (nz < 0) & (rho_sq <= jnp.finfo(n.dtype).tiny)
  upper = nz >= 0
  den = jnp.where(upper, 1 + nz, jnp.where(at_pole, 1, rho_sq))
  a = jnp.where(upper, 1, 1 - nz) / den
  t1 = jnp.stack([1 - a * nx * nx, -a * nx * ny, -nx], axis=-1)
  t1 = jnp.where(at_pole[..., None], jnp.array([-1, 0, 0], n.dtype), t1)
  t2 = jnp.cross(n, t1)
  return t1, t2


@jax.jit
def contact_frames(normals: ArrayLike) -> jax.Array:
  """Contact frames R_i whose columns are (unit normal, t1, t2).

  The tangent basis is a fixed function of the normal: the shortest-arc rotation taking world z to n applied to
  world x and y, smooth in n except at n = -z and accurate to rounding everywhere. Unusable normals (zero or
  non-finite) get the zero matrix.

  Args:
    normals: (n, 3) contact normals, any nonzero length.

  Returns:
    (n, 3, 3) rotation matrices, ``R[i] @ e_1 = n_i / |n_i|``.

  Example:
    >>> import jax.numpy as jnp
    >>> R = contact_frames(jnp.array([[1.0, 0.0, 0.0]]))
    >>> (R[0].round(3) + 0.0).tolist()  # columns: n = x, t1 = -z, t2 = y
    [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
  """
  normals = jnp.asarray(normals)
  return _frames(normals.astype(_float_dtype(normals)))


def _frames(normals: jax.Array) -> jax.Array:
  """contact_frames of float (n, 3) normals."""
  _check_points("normals", normals)
  unit, ok = _unit_normals(normals)
  t1, t2 = _tangent_basis(unit)
  frames = jnp.stack([unit, t1, t2], axis=-1)
  return jnp.where(ok[:, None, None], frames, 0)


def _cone_edges(unit: jax.Array, mu: jax.Array, num_edges: int) -> jax.Array:
  t1, t2 = _tangent_basis(unit)
  # cos(atan(mu)) and sin(atan(mu)) without the trig: they stay exact and differentiable in mu.
  inv = jax.lax.rsqrt(1 + mu * mu)
  cos_b, sin_b = inv, mu * inv
  phi = 2 * np.pi * np.arange(num_edges) / num_edges
  c = jnp.asarray(np.cos(phi), unit.dtype)
  s = jnp.asarray(np.sin(phi), unit.dtype)
  tangential = c[None, :, None] * t1[:, None, :] + s[None, :, None] * t2[:, None, :]
  return cos_b * unit[:, None, :] + sin_b * tangential


@functools.partial(jax.jit, static_argnames="num_edges")
def friction_cone_edges(normals: ArrayLike, *, mu: ArrayLike = 1.0, num_edges: int = 4) -> jax.Array:
  """Unit edge directions of the discretized Coulomb friction cone around each normal.

  f_ij = cos(beta) n_i + sin(beta) (cos(phi_j) t1_i + sin(phi_j) t2_i),  beta = atan(mu),  phi_j = 2 pi j / m,

  with n_i = normals[i] / |normals[i]| and (t1_i, t2_i) the tangent basis of :func:`contact_frames`. This is a true
  cone of half-angle beta for every normal (the paper's mathematics), equal as a set of edges to the original code's
  intended rotation A^-1 Rz(phi_j) Rx(beta) A n_i with A the shortest arc from n_i to world z.

  Args:
    normals: (n, 3) contact normals, any nonzero length.
    mu: Coulomb friction coefficient, >= 0 (scalar, may be traced).
    num_edges: m, the number of edges per cone (static).

  Returns:
    (n, m, 3) unit edges. Rows of unusable normals (zero or non-finite) are 0.

  Example:
    >>> import jax.numpy as jnp
    >>> e = friction_cone_edges(jnp.array([[0.0, 0.0, 2.0]]), mu=1.0)
    >>> e.shape, bool(jnp.allclose(e[0] @ jnp.array([0.0, 0.0, 1.0]), jnp.sqrt(0.5)))
    ((1, 4, 3), True)
  """
  _check_num_edges(num_edges)
  normals = jnp.asarray(normals)
  dtype = _float_dtype(normals, mu)
  normals = normals.astype(dtype)
  _check_points("normals", normals)
  unit, ok = _unit_normals(normals)
  edges = _cone_edges(unit, _mu(mu, dtype), num_edges)
  return jnp.where(ok[:, None, None], edges, 0)


def hull_primitive_count(num_contacts: int, num_edges: int = 4) -> dict[str, int]:
  """Static sizes of the exact hull formulations for ``num_contacts`` slots (for memory planning).

  Returns:
    ``points`` (= n m), ``triples`` (candidate facets of the triple searches, C(n m, 3)), ``flops_per_hull``
    (multiply-adds of their support evaluation, 3 per point and triple) and ``pairs`` (point pairs of the default
    wrap search, C(n m, 2), each tested against every point).
  """
  p = int(num_contacts) * int(num_edges)
  t = p * (p - 1) * (p - 2) // 6
  return {"points": p, "triples": t, "flops_per_hull": 3 * p * t, "pairs": p * (p - 1) // 2}

def _mu(mu: ArrayLike, dtype: Any) -> jax.Array:
  mu = jnp.asarray(mu, dtype)
  if mu.shape != ():
    raise ValueError(f"mu must be a scalar, got shape {mu.shape}")
  return jnp.where(jnp.isfinite(mu), mu, 0)
