"""Analytic grasp quality metrics of Koenig et al. (IROS 2022), exact and jit/vmap/grad-able.

Every function takes ONE grasp: ``n`` contact slots of which a boolean ``mask`` marks the ones in use (fixed shapes,
so a batch of grasps is a plain :func:`jax.vmap`). Slots that are masked out may hold anything, NaN included; they
never reach arithmetic that a gradient could see.

Conventions (all arrays in one common frame, e.g. world or hand frame):
  * ``normals[i]`` points from the hand into the object; it need not be unit length. A zero normal (all components
    exactly 0) or a non-finite one makes its slot inactive.
  * ``forces[i]`` is the force the hand applies to the object, so a pushing contact has ``f . n > 0``.
  * A task wrench ``(f, tau)`` is the wrench the contacts must apply to the object, e.g. ``(0, 0, m g, 0, 0, 0)``
    against gravity (:func:`gravity_wrench`); torques are taken about ``center`` (the object's centre of mass).
  * If any input of a masked-in slot (or ``center``, a task wrench, ``mu``) is not finite, every metric is 0 and
    :attr:`GraspQuality.finite_input` is False.
  * Computation runs in the inputs' float type, at least float32.

Metrics:
  * :func:`epsilon_f`, :func:`epsilon_tau`: Mirtich-Canny decoupled force / torque epsilon (paper eqs. 1-2).
  * :func:`delta_cur`: force-weighted mean friction-cone margin of the current forces (paper eq. 3).
  * :func:`delta_task`: the same margin after adding the least-norm contact forces ``G^+ w`` for each task wrench,
    minimised over the task wrenches (paper eq. 4).
  * :func:`grasp_quality`: all four at once, with the flags that say why a value is 0.

How the hulls are searched and delta_task's pseudoinverse is computed is a static, keyword-only ``options``
argument, a :class:`HullOptions` (None: the defaults); :func:`resolve_options` says what its "auto" values choose on
a backend.

This module imports only jax, numpy and the standard library, so it can be used without MuJoCo.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

__all__ = [
    "STANDARD_GRAVITY",
    "GraspQuality",
    "HullOptions",
    "contact_frames",
    "delta_cur",
    "delta_task",
    "epsilon_f",
    "epsilon_tau",
    "friction_cone_edges",
    "grasp_matrix",
    "grasp_pinv",
    "grasp_quality",
    "gravity_wrench",
    "hull_primitive_count",
    "resolve_options",
]

#: Gravitational acceleration used by the original code for the weight task wrench, m/s^2.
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


# --------------------------------------------------------------------------------------------------------------
# Exact distance from the origin to the nearest facet of a 3-D convex hull.


#: Methods of :func:`grasp_pinv`.
PINV_METHODS = ("svd", "qr")

# The values the string fields of HullOptions take besides "auto".
_SEARCHES = ("all", "chunked", "wrap")
_SELECTS = ("gather", "matmul")
_REDUCES = ("one_pass", "two_pass")


@dataclasses.dataclass(frozen=True, kw_only=True)
class HullOptions:
  """How the hull metrics (epsilon_f, epsilon_tau) and delta_task's pseudoinverse are computed.

  A frozen, hashable value: the functions that take it (:func:`epsilon_f`, :func:`epsilon_tau`, :func:`delta_task`,
  :func:`grasp_quality`) treat it as a static argument, so each distinct value compiles once. Every choice computes
  the same metrics, to rounding; they differ in speed and memory, and the best one depends on the backend. "auto"
  (and None for ``chunk``) is resolved by :func:`resolve_options` for the backend the call is traced on. All fields
  are keyword-only; a value outside the allowed ones raises ValueError naming the field.

  Attributes:
    search: How the search over candidate facets is laid out. "all": every triple of the hull at once as (3, T)
      arrays, then one argmin; under vmap XLA keeps several (batch, T) intermediates alive, 220 to 300 kB per grasp
      for both hulls at T = 3276 in float32, so the kernel is memory-bound and large batches run out of memory.
      "chunked": a lax.scan over blocks of ``chunk`` triples; each step computes its block's candidates completely
      and folds them into a running best value and triple per hull, so only O(chunk) is live per grasp: 4 to 12 kB
      for both hulls. "wrap": one candidate pair of planes per point PAIR instead of one plane per triple, found by
      gift-wrapping around the pair's line: C(N, 2) = 378 pairs instead of 3276 triples, in blocks of
      ``wrap_chunk`` pairs (see _search_wrap). "auto": "wrap" on every backend. It agrees with the triple searches
      to rounding and was the fastest measured (benchmarks/metrics.py, epsilon_f + epsilon_tau): 2.5 to 3.3 times
      the chunked triple search on a 2-core CPU (batches of 1024 and 4096), and on an H100 8.5 times at batch
      65,536 and 30 times at 1,048,576 (9.3M and 13.1M grasps/s), with 23 to 40 kB of temporaries per grasp against
      7 to 11 kB. "all" and "chunked" take the first minimum of the same candidate values, so they pick the same
      triple and agree bit for bit, up to the compiler fusing (and so rounding) differently; "wrap" finds the same
      nearest facet through a different triple of its points, so it agrees with them to rounding.
    select: How the triple differences of the triple searches ("all", "chunked") are formed: "gather" (index the
      points), "matmul" (multiply by constant +-1 selection matrices) or "auto": matmul on CPU, where XLA emits
      gathers element by element and they dominate the run time; gather elsewhere, where it fuses into the consumer
      and avoids writing the differences to memory. Both give the same differences (the products are by 0 and
      +-1), so results agree to rounding. The wrap search forms no triples and ignores it.
    chunk: Triples per step of the chunked search: a positive int, or None for 64 on CPU (the fastest of 32 to 256
      there) and 256 elsewhere (fewer, larger steps for a GPU). The last block is padded with triples whose
      difference vectors are exactly 0: they are degenerate and never win. Only the chunked search reads it.
    wrap_chunk: Pairs per block of the wrap search: None for all pairs in one block (on every backend; the fastest
      on CPU: XLA fuses the whole search into one pass that writes only the pair frames and one candidate per pair),
      or a positive int for blocks of that many pairs, searched one after the other (unrolled, not a lax.scan, which
      XLA:CPU ran 3 times slower) and folded into a running first minimum. The last block is padded with pairs of a
      point with itself: degenerate, they never win. Only the wrap search reads it.
    reduce: How a block's first minimum is found in the chunked and wrap searches: "one_pass" (one variadic
      reduction over (value, key) pairs, so a GPU can fuse the candidates into it and never store them),
      "two_pass" (min of the values, then min of the keys where a value equals it: plain reductions, which XLA:CPU
      vectorizes, unlike variadic ones; 3 times faster there) or "auto": two_pass on CPU, one_pass elsewhere. Same
      results.
    pinv: How delta_task's grasp-matrix pseudoinverse is computed (:func:`grasp_pinv`): "svd", "qr" or "auto": the
      SVD on CPU, the QR route elsewhere. benchmarks/pinv.py: at the sweep's batch (125,440 grasp matrices of 7
      contacts) the QR route ran 1.12x as fast as the SVD on an H100 (25.6 ms against 28.8 ms), and on a 2-core CPU
      (batch 20,000) 0.70x as fast (118.3 ms against 82.8 ms; docs/performance.md). Same results to rounding.

  Example:
    >>> HullOptions(search="chunked", chunk=128)
    HullOptions(search='chunked', select='auto', chunk=128, wrap_chunk=None, reduce='auto', pinv='auto')
    >>> resolve_options(HullOptions(search="chunked"), backend="cpu").chunk
    64
  """

  search: str = "auto"
  select: str = "auto"
  chunk: int | None = None
  wrap_chunk: int | None = None
  reduce: str = "auto"
  pinv: str = "auto"

  def __post_init__(self) -> None:
    for name, choices in (("search", _SEARCHES), ("select", _SELECTS), ("reduce", _REDUCES), ("pinv", PINV_METHODS)):
      value = getattr(self, name)
      allowed = ("auto",) + choices
      if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"HullOptions.{name} must be one of {allowed}, got {value!r}")
    for name in ("chunk", "wrap_chunk"):
      value = getattr(self, name)
      if value is None:
        continue
      if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)) or value < 1:
        raise ValueError(f"HullOptions.{name} must be a positive int or None, got {value!r}")
      object.__setattr__(self, name, int(value))  # numpy ints hash and compare as the int

  def replace(self, **changes: Any) -> "HullOptions":
    """Returns a copy with the given fields replaced (validated again)."""
    return dataclasses.replace(self, **changes)


def resolve_options(options: HullOptions | None = None, backend: str | None = None) -> HullOptions:
  """The options with "auto" (and ``chunk=None``) replaced by the choice for ``backend``.

  The one place that decides what "auto" means (see :class:`HullOptions` for the measurements behind it):

  ========== ============ ============================
  field      on "cpu"     elsewhere ("gpu", "tpu", ...)
  ========== ============ ============================
  search     "wrap"       "wrap"
  select     "matmul"     "gather"
  chunk      64           256
  reduce     "two_pass"   "one_pass"
  pinv       "svd"        "qr"
  ========== ============ ============================

  ``wrap_chunk`` is kept as given (None: all pairs in one block, on every backend). Explicit values are kept.

  Args:
    options: the options to resolve; None for the defaults, ``HullOptions()``.
    backend: a JAX platform name such as "cpu" or "gpu"; None for ``jax.default_backend()`` (what the metric
      functions use, when they are traced).

  Returns:
    A :class:`HullOptions` without "auto"; resolving it again, for any backend, returns it unchanged.

  Example:
    >>> resolve_options(None, backend="gpu")
    HullOptions(search='wrap', select='gather', chunk=256, wrap_chunk=None, reduce='one_pass', pinv='qr')
  """
  if options is None:
    options = HullOptions()
  elif not isinstance(options, HullOptions):
    raise TypeError(f"options must be a HullOptions or None, got {type(options).__name__}: {options!r}")
  if backend is None:
    backend = jax.default_backend()
  if backend == "cpu":
    auto = {"search": "wrap", "select": "matmul", "chunk": 64, "reduce": "two_pass", "pinv": "svd"}
  else:
    auto = {"search": "wrap", "select": "gather", "chunk": 256, "reduce": "one_pass", "pinv": "qr"}
  unset = lambda name: getattr(options, name) is None if name == "chunk" else getattr(options, name) == "auto"
  return dataclasses.replace(options, **{name: value for name, value in auto.items() if unset(name)})


class _HullSearch(NamedTuple):
  """The static choices of the hull search, from resolved :class:`HullOptions` (see _hull_search).

  matmul: the triples are formed by selection matrices (HullOptions.select); chunk: triples per step of the chunked
  search, 0 for the all-at-once search (HullOptions.search, HullOptions.chunk), or for the wrap search pairs per
  block, 0 for all in one (HullOptions.wrap_chunk); two_pass: how a block is reduced (HullOptions.reduce); wrap: the
  pair search of _search_wrap; pinv: delta_task's pseudoinverse method (HullOptions.pinv).
  """

  matmul: bool
  chunk: int
  two_pass: bool
  wrap: bool = False
  pinv: str = "svd"


@functools.lru_cache(maxsize=None)
def _triples(num_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  idx = np.array(list(itertools.combinations(range(num_points), 3)), dtype=np.int32).reshape(-1, 3)
  return idx[:, 0], idx[:, 1], idx[:, 2]


@functools.lru_cache(maxsize=None)
def _triple_selectors(num_points: int, dtype_name: str) -> np.ndarray:
  """(3, N, T) constant matrices mapping point coordinates to b - a and c - a, and flags to a + b + c, per triple."""
  i, j, k = _triples(num_points)
  eye = np.eye(num_points, dtype=dtype_name)
  si, sj, sk = eye[i], eye[j], eye[k]
  return np.stack([sj - si, sk - si, si + sj + sk]).transpose(0, 2, 1).copy()


def _num_chunks(num_points: int, chunk: int) -> int:
  return -(-len(_triples(num_points)[0]) // chunk)


@functools.lru_cache(maxsize=None)
def _triple_index_chunks(num_points: int, chunk: int) -> np.ndarray:
  """(C, 3, chunk) int32 triple indices (i, j, k) in blocks; the padding of the last block is (0, 0, 0)."""
  idx = np.stack(_triples(num_points))  # (3, T)
  n_chunks = _num_chunks(num_points, chunk)
  out = np.zeros((3, n_chunks * chunk), np.int32)
  out[:, :idx.shape[1]] = idx
  return out.reshape(3, n_chunks, chunk).transpose(1, 0, 2).copy()


@functools.lru_cache(maxsize=None)
def _triple_selector_chunks(num_points: int, chunk: int, dtype_name: str) -> np.ndarray:
  """(C, 3, N, chunk): the columns of _triple_selectors in blocks; the padding columns are 0."""
  sel = _triple_selectors(num_points, dtype_name)  # (3, N, T)
  n_chunks = _num_chunks(num_points, chunk)
  out = np.zeros(sel.shape[:2] + (n_chunks * chunk,), dtype_name)
  out[:, :, :sel.shape[2]] = sel
  return out.reshape(3, num_points, n_chunks, chunk).transpose(2, 0, 1, 3).copy()


def _hull_search(options: HullOptions | None) -> _HullSearch:
  """The hull search of ``options``, resolved for the default backend (called when a metric is traced)."""
  o = resolve_options(options)
  matmul = o.select == "matmul"
  two_pass = o.reduce == "two_pass"
  if o.search == "all":
    return _HullSearch(matmul, 0, False, pinv=o.pinv)
  if o.search == "wrap":
    return _HullSearch(matmul, o.wrap_chunk or 0, two_pass, True, o.pinv)
  return _HullSearch(matmul, o.chunk, two_pass, pinv=o.pinv)


def _hull_margin(points: jax.Array, valid: jax.Array, search: _HullSearch) -> tuple[jax.Array, jax.Array]:
  """Signed inradius about the origin of conv(points[valid]).

  Write a full-dimensional polytope as P = {x : u_k . x <= b_k} (|u_k| = 1, one row per facet) with support
  function h(u) = max_{p in P} p . u. Every facet normal gives h(u_k) = b_k. If the origin is strictly inside P,
  r = min_k b_k > 0 is the distance to the nearest facet, the ball of radius r about the origin lies in P, and hence
  h(u) >= r for EVERY unit u. Each facet of a 3-D hull contains three affinely independent input points, so r is the
  minimum of h(u) and h(-u) over the normals u of all point triples: facet triples attain it and all other triples
  only add upper bounds. If the origin is not strictly inside, some facet has b_k <= 0 and so does the minimum.
  If the valid points span only a plane through the origin, the in-plane triples give h = 0; a plane that misses
  the origin gives a negative value; collinear points leave no triple. All three come out <= 0 (up to rounding),
  as qhull, which fails on such input (the original code then returns 0), would have it.

  The wrap search (_search_wrap, the default) reaches the same r with C(N, 2) instead of C(N, 3) candidates: the
  supporting planes through the line of a point pair, among which are all facets, each an upper bound of r.

  Args:
    points: (N, 3) finite points, rows not valid are ignored.
    valid: (N,) bool.
    search: how the candidate facets are formed and searched (static, see HullOptions.select and .search).

  Returns:
    (margin, inside): margin = min over candidate facets of the origin's distance to them (negative when the origin is
    outside, 0 when there is no candidate), inside = margin exceeds the rounding tolerance.
  """
  num = points.shape[0]
  dtype = points.dtype
  eps = jnp.finfo(dtype).eps
  if num < 3:
    return jnp.zeros((), dtype), jnp.zeros((), bool)
  # A duplicate of a valid point leaves the hull unchanged, so invalid rows become copies of the first valid one and
  # the support evaluation needs no masking (the copies pass their gradient on to that point).
  first = jnp.argmax(valid)
  points = jnp.where(valid[:, None], points, points[first])
  unit = _pow2_scale(points, valid)
  points = points / unit
  scale = jnp.max(jnp.where(valid, _safe_norm(jax.lax.stop_gradient(points)), 0))

  # The search over all triples runs without gradient; the minimum is then recomputed from the 3 + 1 points that
  # attain it. That is the exact gradient almost everywhere (a min/max of smooth pieces is differentiated through
  # its active piece) for the cost of one candidate instead of C(N, 3), and the backward pass stores nothing.
  fixed = jax.lax.stop_gradient(points)
  if search.wrap:
    # The winning pair's two extreme planes, each from its three points: the smaller support is the margin.
    g = _centroid(fixed, valid)
    best, p = _search_wrap(fixed, valid, g, scale, search.chunk, search.two_pass)
    ii, jj = (jnp.asarray(x)[p] for x in _pairs(num))
    k_hi, k_lo, found = _wrap_extreme(fixed, g, fixed[ii], fixed[jj], scale)
    has = jnp.isfinite(best) & found
    a, b = points[ii], points[jj]
    m_hi, has_hi = _plane_support(points, a, b, points[k_hi], True, has)
    m_lo, has_lo = _plane_support(points, a, b, points[k_lo], False, has)
    margin = jnp.minimum(jnp.where(has_hi, m_hi, jnp.inf), jnp.where(has_lo, m_lo, jnp.inf))
    has = has_hi | has_lo
    margin = jnp.where(has, margin, 0)
  else:
    if search.chunk:
      best, t, use_hi = _search_chunked(fixed, valid, scale, search.matmul, search.chunk, search.two_pass)
    else:
      cand, use_hi_all = _facet_candidates(fixed, valid, scale, search.matmul)
      t = jnp.argmin(cand)
      best, use_hi = cand[t], use_hi_all[t]
    i, j, k = (jnp.asarray(x) for x in _triples(num))
    margin, has = _plane_support(points, points[i[t]], points[j[t]], points[k[t]], use_hi, jnp.isfinite(best))
  inside = has & (margin > _INSIDE_ULPS * eps * scale)
  return unit * margin, inside


def _plane_support(points: jax.Array, a: jax.Array, b: jax.Array, c: jax.Array, use_hi: ArrayLike,
                   has: jax.Array) -> tuple[jax.Array, jax.Array]:
  """(h(u) if ``use_hi`` else h(-u), with u the unit normal of (b - a) x (c - a); whether it exists), with gradient;
  0 where it does not (``has`` False or a, b, c collinear to the last bit)."""
  cr = jnp.cross(b - a, c - a)
  cr_sq = jnp.sum(cr * cr)
  has = has & (cr_sq > 0)
  u = cr * jax.lax.rsqrt(jnp.where(has, cr_sq, 1))
  d = jnp.sum(points * u, axis=-1)
  return jnp.where(has, jnp.where(use_hi, jnp.max(d), -jnp.min(d)), 0), has


def _form_triples(pt: jax.Array, valid: jax.Array, matmul: bool,
                  block: ArrayLike) -> tuple[jax.Array, jax.Array, jax.Array]:
  """(b - a, c - a, all three valid) of a block of triples, (3, K), (3, K), (K,).

  ``block`` is (3, N, K) selection matrices (matmul) or (3, K) point indices (gather), constant or a scan slice.
  """
  if matmul:
    # HIGHEST: the products are by 0 and +-1 and must stay exact; TF32 or bf16 passes would round the points.
    ab, ac = (jnp.matmul(pt, block[q], precision=_HIGHEST) for q in range(2))
    in_use = jnp.matmul(valid.astype(pt.dtype), block[2], precision=_HIGHEST) > 2.5
  else:
    i, j, k = block[0], block[1], block[2]
    pa = pt[:, i]
    ab, ac = pt[:, j] - pa, pt[:, k] - pa
    in_use = valid[i] & valid[j] & valid[k]
  return ab, ac, in_use


def _facet_candidates(points: jax.Array, valid: jax.Array, scale: jax.Array,
                      matmul: bool) -> tuple[jax.Array, jax.Array]:
  """Per point triple t with unit normal u_t: (min(h(u_t), h(-u_t)), or +inf if degenerate; h(u_t) <= h(-u_t)).

  ``matmul`` selects how the triples are formed (see HullOptions.select). All T triples at once (the "all" search).
  """
  num = points.shape[0]
  pt = points.T  # (3, N)
  block = _triple_selectors(num, jnp.dtype(points.dtype).name) if matmul else np.stack(_triples(num))
  ab, ac, in_use = _form_triples(pt, valid, matmul, jnp.asarray(block) if matmul else block)
  return _candidates(pt, ab, ac, in_use, scale)


def _candidates(pt: jax.Array, ab: jax.Array, ac: jax.Array, in_use: jax.Array,
                scale: jax.Array) -> tuple[jax.Array, jax.Array]:
  """The candidates of _facet_candidates for triples given by their differences b - a, c - a (3, K) and flags (K,).

  Everything is laid out component-first, (3, K) rather than (K, 3): XLA:CPU runs loops over a trailing axis of
  length 3 an order of magnitude slower than flat (K,) loops.
  """
  num = pt.shape[1]
  dtype = pt.dtype
  eps = jnp.finfo(dtype).eps
  # Only a threshold uses the third side, so (c - a) - (b - a) serves for c - b.
  bc = ac - ab
  cx = ab[1] * ac[2] - ab[2] * ac[1]
  cy = ab[2] * ac[0] - ab[0] * ac[2]
  cz = ab[0] * ac[1] - ab[1] * ac[0]
  cr_sq = cx * cx + cy * cy + cz * cz
  len_sq = [v[0] * v[0] + v[1] * v[1] + v[2] * v[2] for v in (ab, ac, bc)]
  longest_sq = jnp.maximum(jnp.maximum(len_sq[0], len_sq[1]), len_sq[2])
  # Triangle height |cr| / longest edge against the coordinate noise level (squared to avoid roots): below it the
  # plane through the triple is rounding noise, and a noisy unit normal could report a spurious positive margin for
  # a hull that is really a segment.
  thresh = (_DEGENERATE_ULPS * eps * scale) ** 2 * longest_sq
  ok = in_use & (cr_sq > thresh) & (cr_sq > jnp.finfo(dtype).tiny)
  r = jax.lax.rsqrt(jnp.where(ok, cr_sq, 1))
  ux, uy, uz = cx * r, cy * r, cz * r

  # Running max/min over the points instead of a (K, N) matrix of dot products, and explicit products instead of
  # `u @ p` (under vmap a dot becomes a batched matmul that XLA does not fuse): each step is one elementwise pass over
  # the triples, and memory stays O(K) per grasp.
  def step(n, hl):
    dn = ux * pt[0, n] + uy * pt[1, n] + uz * pt[2, n]
    return jnp.maximum(hl[0], dn), jnp.minimum(hl[1], dn)

  hi = lo = ux * pt[0, 0] + uy * pt[1, 0] + uz * pt[2, 0]
  if num <= 64:
    for n in range(1, num):
      hi, lo = step(n, (hi, lo))
  else:
    hi, lo = jax.lax.fori_loop(1, num, step, (hi, lo), unroll=8)
  cand = jnp.where(ok, jnp.minimum(hi, -lo), jnp.inf)
  return cand, hi <= -lo


def _first_min_two_pass(values: jax.Array, keys: jax.Array) -> tuple[jax.Array, jax.Array]:
  """_first_min_one_pass as two plain reductions: the min of the values, then the min key where a value equals it."""
  m = jnp.min(values, axis=-1)
  hit = (values == m[..., None]) | (jnp.isnan(values) & jnp.isnan(m)[..., None])
  return m, jnp.min(jnp.where(hit, keys, np.iinfo(np.int32).max), axis=-1)


def _first_min_one_pass(values: jax.Array, keys: jax.Array) -> tuple[jax.Array, jax.Array]:
  """(min, its key) over the last axis by jnp.argmin's rules: NaN counts as the smallest, ties go to the lower key.

  One variadic reduction over (value, key) pairs, so the values need not be stored to be indexed afterwards.
  """

  def pick(x, y):
    (xv, xk), (yv, yk) = x, y
    x_nan, y_nan = jnp.isnan(xv), jnp.isnan(yv)
    same = (xv == yv) | (x_nan & y_nan)
    take_x = (xv < yv) | (x_nan & ~y_nan) | (same & (xk < yk))
    return jnp.where(take_x, xv, yv), jnp.where(take_x, xk, yk)

  init = (jnp.array(jnp.inf, values.dtype), jnp.array(np.iinfo(np.int32).max, jnp.int32))
  return jax.lax.reduce((values, keys), init, pick, (values.ndim - 1,))


def _search_chunked(points: jax.Array, valid: jax.Array, scale: jax.Array, matmul: bool,
                    chunk: int, two_pass: bool) -> tuple[jax.Array, jax.Array, jax.Array]:
  """(best, t, use_hi) of the first minimum of _facet_candidates's values, in blocks of ``chunk`` triples.

  Equal to ``t = argmin(cand); (cand[t], t, use_hi[t])`` (NaN first, ties to the first triple; t = 0 if every triple
  is degenerate), but a lax.scan whose carry is two scalars, the best value and the key 2 t + use_hi of its triple:
  each step forms its block of triples, computes their candidates completely, finds the block's first minimum
  (``two_pass`` picks how, see HullOptions.reduce) and folds it in with a strict comparison, so earlier blocks win ties.
  """
  num = points.shape[0]
  dtype = points.dtype
  chunk = min(chunk, len(_triples(num)[0]))
  pt = points.T  # (3, N)
  if matmul:
    blocks = jnp.asarray(_triple_selector_chunks(num, chunk, jnp.dtype(dtype).name))
  else:
    blocks = jnp.asarray(_triple_index_chunks(num, chunk))
  starts = jnp.arange(blocks.shape[0], dtype=jnp.int32) * chunk
  lane = jnp.arange(chunk, dtype=jnp.int32)

  def body(carry, x):
    best, key = carry
    block, start = x
    ab, ac, in_use = _form_triples(pt, valid, matmul, block)
    cand, use_hi = _candidates(pt, ab, ac, in_use, scale)
    v, k = (_first_min_two_pass if two_pass else _first_min_one_pass)(
        cand, 2 * (start + lane) + use_hi.astype(jnp.int32))
    better = (v < best) | (jnp.isnan(v) & ~jnp.isnan(best))
    return (jnp.where(better, v, best), jnp.where(better, k, key)), None

  init = (jnp.array(jnp.inf, dtype), jnp.zeros((), jnp.int32))
  (best, key), _ = jax.lax.scan(body, init, (blocks, starts))
  return best, key // 2, key % 2 == 1


@functools.lru_cache(maxsize=None)
def _pairs(num_points: int) -> tuple[np.ndarray, np.ndarray]:
  """(I, J) int32: the C(N, 2) unordered point pairs as cyclic shifts, so that they are formed without a gather.

  Pairs (i, (i + s) mod N) for s = 1 .. (N - 1) // 2 and every i, then, for even N, (i, i + N / 2) for i < N / 2. The
  orientation of a pair does not matter to the wrap search (it takes both planes through the pair's line).
  """
  base = np.arange(num_points)
  shifts = range(1, (num_points - 1) // 2 + 1)
  firsts = [base for _ in shifts]
  seconds = [(base + s) % num_points for s in shifts]
  if num_points % 2 == 0 and num_points >= 2:
    half = num_points // 2
    firsts.append(base[:half])
    seconds.append(base[:half] + half)
  if not firsts:
    return np.zeros(0, np.int32), np.zeros(0, np.int32)
  return np.concatenate(firsts).astype(np.int32), np.concatenate(seconds).astype(np.int32)


def _pair_points(x: jax.Array, size: int) -> tuple[jax.Array, jax.Array]:
  """(x[..., I], x[..., J]) over the last axis in the order of _pairs, by static slices; padded to ``size`` with
  pairs of the first entry with itself."""
  num = x.shape[-1]
  shift = lambda s: jnp.concatenate([x[..., s:], x[..., :s]], axis=-1)
  shifts = range(1, (num - 1) // 2 + 1)
  firsts, seconds = [x for _ in shifts], [shift(s) for s in shifts]
  if num % 2 == 0:
    firsts.append(x[..., :num // 2])
    seconds.append(x[..., num // 2:])
  pad = size - len(_pairs(num)[0])
  if pad:
    fill = jnp.broadcast_to(x[..., :1], x.shape[:-1] + (pad,))
    firsts.append(fill)
    seconds.append(fill)
  return jnp.concatenate(firsts, axis=-1), jnp.concatenate(seconds, axis=-1)


def _centroid(points: jax.Array, valid: jax.Array) -> jax.Array:
  """(3,) mean of the valid points (0 without any)."""
  count = jnp.sum(valid)
  total = jnp.sum(jnp.where(valid[:, None], points, 0), axis=0)
  return total / jnp.maximum(count, 1).astype(points.dtype)


def _pair_frames(pa, pb, g, thr):
  """Per pair (a, b): the unit vectors (c, d) of the plane orthogonal to the line ab, and whether they exist.

  ``pa``, ``pb`` are component-first, (3, K) or (3,); ``g`` (3,). With e = (b - a) / |b - a|, c is the unit part of
  g - a orthogonal to e (two Gram-Schmidt passes, so c . e is at rounding level even when g is near the line) and
  d = e x c, so (c, d, e) is right-handed. A pair has no frame when |b - a| or that part of g - a is at most ``thr``.
  """
  ex, ey, ez = pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]
  le2 = ex * ex + ey * ey + ez * ez
  ok = le2 > thr * thr
  r = jax.lax.rsqrt(jnp.where(ok, le2, 1))
  ex, ey, ez = ex * r, ey * r, ez * r
  cx, cy, cz = g[0] - pa[0], g[1] - pa[1], g[2] - pa[2]
  for _ in range(2):
    t = cx * ex + cy * ey + cz * ez
    cx, cy, cz = cx - t * ex, cy - t * ey, cz - t * ez
  lc2 = cx * cx + cy * cy + cz * cz
  ok = ok & (lc2 > thr * thr)
  r = jax.lax.rsqrt(jnp.where(ok, lc2, 1))
  cx, cy, cz = cx * r, cy * r, cz * r
  dx, dy, dz = ey * cz - ez * cy, ez * cx - ex * cz, ex * cy - ey * cx
  return (cx, cy, cz), (dx, dy, dz), ok


def _project(q, pa, c, d):
  """(x, y) = ((q - a) . c, (q - a) . d): points q projected onto the planes orthogonal to the lines through ``pa``,
  in the frames of _pair_frames. Component tuples that broadcast against each other. The difference is taken first,
  so a point next to a is projected without cancellation."""
  wx, wy, wz = q[0] - pa[0], q[1] - pa[1], q[2] - pa[2]
  return wx * c[0] + wy * c[1] + wz * c[2], wx * d[0] + wy * d[1] + wz * d[2]


def _off_line(x: jax.Array, y: jax.Array, thr: jax.Array) -> jax.Array:
  """The projection is farther than rounding from the line (|x| + |y| > thr); the pair's own points are not."""
  return jnp.abs(x) + jnp.abs(y) > thr


def _pseudo_angle(x: jax.Array, y: jax.Array) -> jax.Array:
  """y / (|x| + |y|) for x >= 0, 2 - that for x < 0 <= y, -2 - that for x, y < 0: strictly increasing in atan2(y, x)
  over (-pi, pi], to (-2, 2], without trigonometry. Garbage at (0, 0)."""
  right = x >= 0
  # One use of the quotient: XLA does not fuse a divide into more than one consumer, and would store it.
  offset = jnp.where(right, 0, jnp.where(y >= 0, 2, -2)).astype(x.dtype)
  return offset + jnp.where(right, y, -y) / (jnp.abs(x) + jnp.abs(y))


def _wrap_candidates(pt: jax.Array, g: jax.Array, pa: jax.Array, pb: jax.Array, in_use: jax.Array,
                     scale: jax.Array) -> jax.Array:
  """Per pair (a, b), (3, K) each: min(d+, d-) of its two extreme planes if its line supports the hull, else +inf.
  See _search_wrap. ``pt`` (3, N) all points, ``g`` (3,) their centroid, ``in_use`` (K,).

  The extreme projections are found by a running comparison of cross products, with no division (XLA would not fuse
  a divide used twice, and would store it once per point): w+ is the most counterclockwise projection with y >= 0,
  w- the most clockwise with y < 0, each starting at (1, +-eps), just off c. Within one open half-plane the cross
  product orders directions by angle; the starting direction is eps above (below) c so that a projection at angle pi
  (y = 0, x < 0) is counterclockwise of it and one at angle 0 is not, while the planes start eps * |a| from
  supporting ones, a rounding-level distance. Component-first layout and an explicit loop over the points, as in
  _candidates.
  """
  num = pt.shape[1]
  dtype = pt.dtype
  eps = jnp.finfo(dtype).eps
  thr = _DEGENERATE_ULPS * eps * scale
  c, d, ok = _pair_frames(pa, pb, g, thr)
  one = jnp.ones(in_use.shape, dtype)
  xh, yh, xl, yl = one, one * eps, one, -one * eps
  for n in range(num):
    x, y = _project((pt[0, n], pt[1, n], pt[2, n]), pa, c, d)
    off = _off_line(x, y, thr)
    up = off & (y >= 0) & (xh * y - yh * x > 0)
    down = off & (y < 0) & (xl * y - yl * x < 0)
    xh, yh = jnp.where(up, x, xh), jnp.where(up, y, yh)
    xl, yl = jnp.where(down, x, xl), jnp.where(down, y, yl)
  # The projections lie in a half-plane through 0 iff the wedge from w- counterclockwise to w+ spans at most pi:
  # cross(w-, w+) >= 0. The angles are in [-pi, pi]; a span near 2 pi (cross slightly negative, which rounding could
  # lift) has both angles beyond pi / 2, which no span <= pi about c has: x+ >= 0 or x- >= 0.
  ok = ok & in_use & (xl * yh - yl * xh >= 0) & ((xh >= 0) | (xl >= 0))
  ca = c[0] * pa[0] + c[1] * pa[1] + c[2] * pa[2]
  da = d[0] * pa[0] + d[1] * pa[1] + d[2] * pa[2]
  # Outward unit normals n+ = (-y+ c + x+ d) / |w+| and n- = (y- c - x- d) / |w-|; offsets n . a. Every expensive
  # operation has one use, so XLA fuses the loop above into a single pass that yields the candidates.
  d_plus = (xh * da - yh * ca) * jax.lax.rsqrt(xh * xh + yh * yh)
  d_minus = (yl * ca - xl * da) * jax.lax.rsqrt(xl * xl + yl * yl)
  return jnp.where(ok, jnp.minimum(d_plus, d_minus), jnp.inf)


def _search_wrap(points: jax.Array, valid: jax.Array, g: jax.Array, scale: jax.Array, chunk: int,
                 two_pass: bool) -> tuple[jax.Array, jax.Array]:
  """(best, p): the smallest offset of a supporting plane through the line of a point pair, and that pair's index in
  _pairs; found by gift-wrapping about the line of every pair. +inf and 0 if no pair has one.

  For a pair (a, b) with e = (b - a) / |b - a|, project the other points onto the plane orthogonal to e, in the frame
  (c, d) of _pair_frames whose c points from the line towards the centroid g of the valid points. The line supports
  the hull (it is a hull edge or lies in a facet) iff the projections lie in a closed half-plane through 0. They then
  lie in a wedge of angle <= pi, and c, a positive combination of them, lies in that wedge too, so their angles about
  c are within [-pi, pi] without wrapping around, and the test is: largest angle - smallest angle <= pi. The planes
  through the line and the points of largest (+) and smallest (-) angle support the hull (every other point lies on
  their inner side); for the projections w = (x, y) of those points their outward unit normals are
  n+ = (-y+ c + x+ d) / |w+|, along (b - a) x (k+ - a), and n- = (y- c - x- d) / |w-|, along (k- - a) x (b - a), and
  their offsets n . a (the origin's signed distance to them). A pair contributes min(d+, d-), or +inf when its line
  does not support the hull (see _wrap_candidates for how the extremes are found without division or trigonometry).

  Why the minimum is the inradius r: every facet of a full-dimensional hull has an edge between two input points, and
  the two extreme planes about an edge are the two facets that meet there, so every facet is a candidate; every
  candidate is a supporting plane, whose offset h(n) >= r when the origin is inside (see _hull_margin). If the origin
  is not strictly inside, some facet has offset <= 0, and so has the minimum. A planar point set gives, through each
  polygon edge, the set's own plane in both orientations (n+ = -n-), so min(d+, d-) = -|offset| <= 0; a collinear set
  leaves no candidate (its centroid lies on every line through two of its points). As in the triple search, points
  within 64 eps scale of a line count as on it, so a candidate can miss such a point by that much, and the offsets n . a
  carry the rounding of the projections; _hull_margin therefore recomputes the winning pair's two planes from their
  three points each, with gradient, as the largest support over all points (an upper bound of r for any normal).

  Cost: C(N, 2) pairs x N points x about 35 comparisons, selects, multiplies and adds (378 x 28 for 7 contacts and 4
  edges), against C(N, 3) triples x N points x 7 for the triple search, and no second pass over the points per
  candidate. ``chunk`` pairs per block (0: all in one); the first minimum wins ties, as in _search_chunked.
  """
  num = points.shape[0]
  n_pairs = len(_pairs(num)[0])
  chunk = min(chunk, n_pairs) if chunk else n_pairs
  n_chunks = -(-n_pairs // chunk)
  pt = points.T  # (3, N)
  pa, pb = _pair_points(pt, n_chunks * chunk)
  va, vb = _pair_points(valid, n_chunks * chunk)
  in_use = va & vb
  pad = n_chunks * chunk - n_pairs
  if pad:
    in_use = in_use.at[n_pairs:].set(False)
  reduce = _first_min_two_pass if two_pass else _first_min_one_pass
  lane = jnp.arange(chunk, dtype=jnp.int32)

  def block(pa_b, pb_b, use_b, start):
    cand = _wrap_candidates(pt, g, pa_b, pb_b, use_b, scale)
    if two_pass:  # store the candidates once instead of fusing the search into both reductions
      cand = jax.lax.optimization_barrier(cand)
    return reduce(cand, start + lane)

  best, key = block(pa[:, :chunk], pb[:, :chunk], in_use[:chunk], 0)
  for q in range(1, n_chunks):
    # Static blocks, not a lax.scan: XLA:CPU ran the scan's body 3 times slower than the same blocks unrolled.
    sl = slice(q * chunk, (q + 1) * chunk)
    v, k = block(pa[:, sl], pb[:, sl], in_use[sl], q * chunk)
    better = (v < best) | (jnp.isnan(v) & ~jnp.isnan(best))
    best, key = jnp.where(better, v, best), jnp.where(better, k, key)
  return best, key


def _wrap_extreme(points: jax.Array, g: jax.Array, pa: jax.Array, pb: jax.Array,
                  scale: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
  """(index of the point of largest angle, of smallest angle, whether any point is off the line) about the line
  (pa, pb) in the frame _search_wrap measures angles in; the first point on ties."""
  dtype = points.dtype
  thr = _DEGENERATE_ULPS * jnp.finfo(dtype).eps * scale
  c, d, _ = _pair_frames(pa, pb, g, thr)
  x, y = _project((points[:, 0], points[:, 1], points[:, 2]), pa, c, d)
  off = _off_line(x, y, thr)
  a = _pseudo_angle(x, y)
  k_hi = jnp.argmax(jnp.where(off, a, -4))
  k_lo = jnp.argmin(jnp.where(off, a, 4))
  return k_hi, k_lo, jnp.any(off)


def _torque_points(edges: jax.Array, positions: jax.Array, center: jax.Array) -> jax.Array:
  r = positions - center[None, :]
  return jnp.cross(r[:, None, :], edges)


# --------------------------------------------------------------------------------------------------------------
# Shared preprocessing of one grasp.
#
# Each public metric is jitted itself, its static choices (num_edges, options) static arguments: an eager call then
# compiles once per input shape and choice instead of dispatching a few hundred small operations, and inside a
# caller's jit it is inlined. The helpers below carry no jit of their own.


@dataclasses.dataclass(frozen=True)
class _Prepared:
  positions: jax.Array  # (n, 3), cleaned
  unit_normals: jax.Array  # (n, 3), +z where not active
  forces: jax.Array  # (n, 3), cleaned
  center: jax.Array  # (3,), cleaned
  active: jax.Array  # (n,) bool: mask and usable normal
  finite: jax.Array  # () bool: all inputs of masked-in slots finite
  dtype: Any


def _prepare(normals: ArrayLike, mask: ArrayLike, *, positions: ArrayLike | None = None,
             forces: ArrayLike | None = None, center: ArrayLike | None = None,
             extra: tuple[ArrayLike, ...] = ()) -> _Prepared:
  normals = jnp.asarray(normals)
  arrays = [normals] + [jnp.asarray(x) for x in (positions, forces, center) if x is not None]
  dtype = _float_dtype(*arrays, *extra)
  normals = normals.astype(dtype)
  _check_points("normals", normals)
  n = normals.shape[0]
  mask = jnp.asarray(mask)
  _check_mask(mask, n)
  mask = mask.astype(bool)

  finite = jnp.all(_rows_finite(normals) | ~mask)
  for x in extra:
    finite &= jnp.all(jnp.isfinite(jnp.asarray(x)))

  def slot_array(name, x):
    nonlocal finite
    if x is None:
      return jnp.zeros((n, 3), dtype)
    x = jnp.asarray(x).astype(dtype)
    _check_points(name, x, n)
    finite &= jnp.all(_rows_finite(x) | ~mask)
    return _clean(x, mask)

  positions_c = slot_array("positions", positions)
  forces_c = slot_array("forces", forces)
  if center is None:
    center_c = jnp.zeros((3,), dtype)
  else:
    center_a = jnp.asarray(center).astype(dtype)
    if center_a.shape != (3,):
      raise ValueError(f"center must have shape (3,), got {center_a.shape}")
    finite &= jnp.all(jnp.isfinite(center_a))
    center_c = jnp.where(jnp.isfinite(center_a), center_a, 0)

  unit, usable = _unit_normals(normals)
  active = mask & usable
  return _Prepared(positions_c, unit, forces_c, center_c, active, finite, dtype)


def _mu(mu: ArrayLike, dtype: Any) -> jax.Array:
  mu = jnp.asarray(mu, dtype)
  if mu.shape != ():
    raise ValueError(f"mu must be a scalar, got shape {mu.shape}")
  return jnp.where(jnp.isfinite(mu), mu, 0)


def _epsilons(prep: _Prepared, mu: jax.Array, num_edges: int, *, force: bool, torque: bool, search: _HullSearch):
  """(eps_f, eps_tau, inside_f, inside_tau, enough), computing only the hulls asked for."""
  edges = _cone_edges(prep.unit_normals, mu, num_edges)
  valid = jnp.repeat(prep.active, num_edges)
  enough = jnp.sum(prep.active) >= 2
  ok = enough & prep.finite
  zero = jnp.zeros((), prep.dtype)
  out_f = out_t = (zero, jnp.zeros((), bool))
  if force:
    m, inside = _hull_margin(edges.reshape(-1, 3), valid, search)
    inside &= prep.finite
    out_f = (jnp.where(ok & inside, m, 0), inside)
  if torque:
    tau = _torque_points(edges, prep.positions, prep.center)
    m, inside = _hull_margin(tau.reshape(-1, 3), valid, search)
    inside &= prep.finite
    out_t = (jnp.where(ok & inside, m, 0), inside)
  return out_f[0], out_t[0], out_f[1], out_t[1], enough


@functools.partial(jax.jit, static_argnames=("num_edges", "options"))
def epsilon_f(normals: ArrayLike, mask: ArrayLike, *, mu: ArrayLike = 1.0, num_edges: int = 4,
              options: HullOptions | None = None) -> jax.Array:
  """Force epsilon of Mirtich and Canny (paper eq. 1).

  eps_f = min_{f in boundary(W_f)} |f|,  W_f = ConvexHull(U_i {f_i1, ..., f_im}),

  the distance from the origin to the nearest facet of the hull of the unit friction-cone edges
  (:func:`friction_cone_edges`) of all active contacts: the largest ball about the origin inside W_f. It is 0 if the
  origin is not strictly inside W_f (also when W_f is flat or a segment) or with fewer than 2 active contacts.

  The value is exact (not sampled): it is the minimum, over a set of candidate planes that contains every facet of
  W_f, of the origin's distance to the plane; it equals qhull's nearest-facet distance to rounding. The
  candidates are the two extreme supporting planes about the line of every pair of primitives (C(n m, 2) pairs
  times n m points: 378 x 28 for 7 contacts and 4 edges; the planes through every triple, C(n m, 3) x n m = 3276 x 28,
  remain selectable). See docs/metrics.md.

  Args:
    normals: (n, 3) contact normals pointing from the hand into the object, any nonzero length.
    mask: (n,) bool, which slots hold a contact.
    mu: friction coefficient (cone half-angle atan(mu)).
    num_edges: m, edges per friction cone (static).
    options: how the hull is searched (static, :class:`HullOptions`); None for the defaults.

  Returns:
    () float, >= 0, dimensionless (edges are unit vectors).

  Example:
    >>> import jax.numpy as jnp
    >>> import jax
    >>> normals = jnp.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])  # antipodal pinch
    >>> round(float(jax.jit(epsilon_f)(normals, jnp.array([True, True]))), 4)  # nearest facets |y| + |z| = 2**-0.5
    0.5
  """
  _check_num_edges(num_edges)
  search = _hull_search(options)
  prep = _prepare(normals, mask, extra=(mu,))
  return _epsilons(prep, _mu(mu, prep.dtype), num_edges, force=True, torque=False, search=search)[0]


@functools.partial(jax.jit, static_argnames=("num_edges", "options"))
def epsilon_tau(positions: ArrayLike, normals: ArrayLike, mask: ArrayLike, center: ArrayLike, *,
                mu: ArrayLike = 1.0, num_edges: int = 4, options: HullOptions | None = None) -> jax.Array:
  """Torque epsilon of Mirtich and Canny (paper eq. 2).

  eps_tau = min_{tau in boundary(W_tau)} |tau|,  W_tau = ConvexHull(U_ij {(p_i - c) x f_ij}),

  with f_ij the unit cone edges and c = ``center``; no characteristic-length scaling. Same hull computation and zero
  rules as :func:`epsilon_f`.

  Args:
    positions: (n, 3) contact positions, m.
    normals: (n, 3) contact normals pointing from the hand into the object.
    mask: (n,) bool, which slots hold a contact.
    center: (3,) reference point of the torques (object centre of mass), m.
    mu: friction coefficient.
    num_edges: m, edges per friction cone (static).
    options: how the hull is searched (static, :class:`HullOptions`); None for the defaults.

  Returns:
    () float, >= 0, in m (torque per unit edge force).

  Example:
    >>> import jax, jax.numpy as jnp
    >>> # Three fingers 120 degrees apart on a sphere of radius 0.05 m, pointing at its centre.
    >>> ang = jnp.array([0.0, 2.0944, 4.1888])
    >>> p = 0.05 * jnp.stack([jnp.cos(ang), jnp.sin(ang), jnp.zeros(3)], axis=1)
    >>> e = jax.jit(epsilon_tau)(p, -p, jnp.ones(3, bool), jnp.zeros(3))
    >>> bool(e > 0)
    True
  """
  _check_num_edges(num_edges)
  search = _hull_search(options)
  prep = _prepare(normals, mask, positions=positions, center=center, extra=(mu,))
  return _epsilons(prep, _mu(mu, prep.dtype), num_edges, force=False, torque=True, search=search)[1]


# --------------------------------------------------------------------------------------------------------------
# Force-based metrics.


def _skew(r: jax.Array) -> jax.Array:
  """(..., 3) -> (..., 3, 3) with skew(r) @ x = r x x."""
  x, y, z = r[..., 0], r[..., 1], r[..., 2]
  o = jnp.zeros_like(x)
  return jnp.stack([jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2)


@jax.jit
def grasp_matrix(positions: ArrayLike, normals: ArrayLike, center: ArrayLike, *,
                 mask: ArrayLike | None = None) -> jax.Array:
  """Hard-finger grasp matrix of Prattichizzo and Trinkle.

  G = [G_1 ... G_n],  G_i = [[R_i], [S(p_i - c) R_i]]  (6 x 3),

  with R_i the contact frame of :func:`contact_frames` (columns normal, t1, t2) and S(r) x = r x x. G maps contact
  forces in contact coordinates, lambda = (lambda_1, ..., lambda_n), lambda_i = R_i^T f_i, to the wrench
  (sum_i f_i, sum_i (p_i - c) x f_i) they apply to the object.

  Args:
    positions: (n, 3) contact positions.
    normals: (n, 3) contact normals, any nonzero length.
    center: (3,) reference point of the torques.
    mask: optional (n,) bool; columns of slots not in use are 0.

  Returns:
    (6, 3 n). Columns of slots that are masked out, have an unusable normal, or a non-finite position are 0.

  Example:
    >>> import jax.numpy as jnp
    >>> G = grasp_matrix(jnp.array([[0.1, 0.0, 0.0]]), jnp.array([[-1.0, 0.0, 0.0]]), jnp.zeros(3))
    >>> G.shape
    (6, 3)
  """
  normals = jnp.asarray(normals)
  if mask is None:
    mask = jnp.ones(normals.shape[:1], bool)
  prep = _prepare(normals, mask, positions=positions, center=center)
  keep = prep.active & _rows_finite(jnp.asarray(positions).astype(prep.dtype))
  frames = _frames(normals.astype(prep.dtype))
  r = prep.positions - prep.center[None, :]
  # HIGHEST everywhere a matmul touches metric data: on GPUs the default may round float32 operands to TF32.
  blocks = jnp.concatenate([frames, jnp.matmul(_skew(r), frames, precision=_HIGHEST)], axis=1)  # (n, 6, 3)
  blocks = jnp.where(keep[:, None, None], blocks, 0)
  return jnp.transpose(blocks, (1, 0, 2)).reshape(6, 3 * normals.shape[0])


def _delta(unit: jax.Array, forces: jax.Array, active: jax.Array, mu: jax.Array) -> jax.Array:
  """Paper eq. 3 on cleaned inputs; see delta_cur."""
  scale = _pow2_scale(forces, active)
  forces = forces / scale
  f_n = jnp.sum(forces * unit, axis=-1)
  # |f - f_n n| equals sqrt(|f|^2 - f_n^2) but does not cancel catastrophically when f is nearly normal.
  f_t = _safe_norm(forces - f_n[:, None] * unit)
  f_abs = _safe_norm(forces)
  num = jnp.sum(jnp.where(active & (f_n >= 0), f_abs * (mu * f_n - f_t), 0))
  den = jnp.sum(jnp.where(active, f_abs, 0))
  pos = den > 0
  return scale * jnp.where(pos, num / jnp.where(pos, den, 1), 0)


@jax.jit
def delta_cur(normals: ArrayLike, forces: ArrayLike, mask: ArrayLike, *, mu: ArrayLike = 1.0) -> jax.Array:
  """Slip margin of the current contact forces (paper eq. 3, original ``getSlipMargin``).

  delta = sum_i |f_i| (mu f_n,i - f_t,i) [f_n,i >= 0] / sum_i |f_i|,
  f_n,i = f_i . n_i / |n_i|,  f_t,i = sqrt(|f_i|^2 - f_n,i^2),

  over active contacts. A contact pulling on the object (f_n < 0) adds nothing to the numerator but its |f_i| still
  counts in the denominator, as in the original code. The margin of a contact is negative when its force lies
  outside the friction cone. 0 without contacts or when the total force is 0.

  Args:
    normals: (n, 3) contact normals pointing from the hand into the object, any nonzero length.
    forces: (n, 3) forces the hand applies to the object, N.
    mask: (n,) bool, which slots hold a contact.
    mu: friction coefficient.

  Returns:
    () float, N.

  Example:
    >>> import jax.numpy as jnp
    >>> n = jnp.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    >>> f = jnp.array([[2.0, 0.0, 1.0], [-2.0, 0.0, 1.0]])  # squeeze 2 N, lift 1 N each
    >>> round(float(delta_cur(n, f, jnp.array([True, True]))), 4)
    1.0
  """
  prep = _prepare(normals, mask, forces=forces, extra=(mu,))
  d = _delta(prep.unit_normals, prep.forces, prep.active, _mu(mu, prep.dtype))
  return jnp.where(prep.finite, d, 0)


def grasp_pinv(g: jax.Array, *, rtol: ArrayLike, method: str = "svd") -> jax.Array:
  """Moore-Penrose pseudoinverse of a (6, m) grasp matrix, singular values below ``rtol`` times the largest cut.

  Args:
    g: (6, m) float, m >= 6.
    rtol: relative singular-value cutoff.
    method: "svd" (``jnp.linalg.pinv``: an SVD of the (6, m) matrix) or "qr" (G^T = QR by Householder reflections,
      then G^+ = Q (R^T)^+, whose SVD is of the (6, 6) R: the same singular values, so the same cutoff, to rounding).
      Both are differentiable, rank-deficient G included.

  Returns:
    (m, 6) float.
  """
  if method == "svd":
    return jnp.linalg.pinv(g, rtol=rtol)
  if method == "qr":
    if g.ndim != 2 or g.shape[0] > g.shape[1]:
      raise ValueError(f"grasp_pinv: method 'qr' needs a (k, m) matrix with k <= m, got shape {tuple(g.shape)}")
    return _pinv_qr(g, rtol)
  raise ValueError(f"grasp_pinv: method must be one of {PINV_METHODS}, got {method!r}")


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def _pinv_qr(g: jax.Array, rtol: ArrayLike) -> jax.Array:
  # G = R^T Q^T with Q^T of orthonormal rows, so (R^T Q^T)^+ = Q (R^T)^+.
  q, r = jnp.linalg.qr(g.T)  # (m, k), (k, k)
  return jnp.matmul(q, jnp.linalg.pinv(r.T, rtol=rtol), precision=_HIGHEST)


@_pinv_qr.defjvp
def _pinv_qr_jvp(rtol, primals, tangents):
  # The derivative of the pseudoinverse of a matrix of locally constant rank (Golub & Pereyra 1973), in terms of the
  # pseudoinverse alone: no inverse of R, which is singular whenever G is rank-deficient (one or two contacts).
  (a,), (da,) = primals, tangents
  x = _pinv_qr(a, rtol)
  mm = functools.partial(jnp.matmul, precision=_HIGHEST)
  da_t = da.T
  dx = (-mm(mm(x, da), x)
        + mm(mm(x, x.T), mm(da_t, jnp.eye(a.shape[0], dtype=a.dtype) - mm(a, x)))
        + mm(jnp.eye(a.shape[1], dtype=a.dtype) - mm(x, a), mm(da_t, mm(x.T, x))))
  return x, dx


def _task_forces(prep: _Prepared, task_wrenches: jax.Array, pinv: str) -> jax.Array:
  """(k, n, 3) world-frame contact forces f_add = G^+ w for each task wrench."""
  n = prep.positions.shape[0]
  r = prep.positions - prep.center[None, :]
  eye = jnp.broadcast_to(jnp.eye(3, dtype=prep.dtype), (n, 3, 3))
  # G in world coordinates, [[I], [S(r_i)]] per contact. The contact-frame G of grasp_matrix is this times the
  # orthogonal blockdiag(R_i), so pinv(G_contact) = blockdiag(R_i)^T pinv(G_world) and R_i lambda_i is the same world
  # force: delta_task does not depend on the tangent basis, nor on a frame for slots without a usable normal.
  blocks = jnp.concatenate([eye, _skew(r)], axis=1)
  blocks = jnp.where(prep.active[:, None, None], blocks, 0)
  g = jnp.transpose(blocks, (1, 0, 2)).reshape(6, 3 * n)
  rtol = _PINV_ULPS * jnp.finfo(prep.dtype).eps
  g_pinv = grasp_pinv(g, rtol=rtol, method=pinv)  # (3n, 6)
  return jnp.matmul(task_wrenches, g_pinv.T, precision=_HIGHEST).reshape(-1, n, 3)


def _as_task_wrenches(task_wrenches: ArrayLike, dtype: Any) -> jax.Array:
  w = jnp.asarray(task_wrenches).astype(dtype)
  if w.ndim == 1:
    w = w[None, :]
  if w.ndim != 2 or w.shape[-1] != 6 or w.shape[0] < 1:
    raise ValueError(f"task_wrenches must have shape (k, 6) or (6,) with k >= 1, got {w.shape}")
  return w


@functools.partial(jax.jit, static_argnames="options")
def delta_task(positions: ArrayLike, normals: ArrayLike, forces: ArrayLike, mask: ArrayLike, center: ArrayLike,
               task_wrenches: ArrayLike, *, mu: ArrayLike = 1.0, options: HullOptions | None = None) -> jax.Array:
  """Slip margin after the contacts take up the task wrenches (paper eq. 4).

  f_add = G^+ w,  f_task,i = f_cur,i + f_add,i,  delta_task = min_{w in T} delta(f_task),

  with G the hard-finger grasp matrix of the active contacts (:func:`grasp_matrix`; masked slots contribute zero
  columns, so they get no force), G^+ its Moore-Penrose pseudoinverse (the least-norm contact forces that produce w,
  or the least-squares ones if w is out of reach), and delta the formula of :func:`delta_cur`.

  Args:
    positions: (n, 3) contact positions, m.
    normals: (n, 3) contact normals pointing from the hand into the object.
    forces: (n, 3) current forces the hand applies to the object, N.
    mask: (n,) bool, which slots hold a contact.
    center: (3,) reference point of the torques (object centre of mass), m.
    task_wrenches: (k, 6) or (6,) wrenches (force N, torque N m about ``center``) the contacts must apply to the
      object, e.g. ``gravity_wrench(mass)``.
    mu: friction coefficient.
    options: static :class:`HullOptions`; only its ``pinv`` (the pseudoinverse method) applies here. None for the
      defaults.

  Returns:
    () float, N.

  Example:
    >>> import jax, jax.numpy as jnp
    >>> n = jnp.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    >>> p = -0.05 * n  # pinch a 5 cm-radius object at its equator
    >>> f = 5.0 * n    # squeeze with 5 N, no lift yet
    >>> d = jax.jit(delta_task)(p, n, f, jnp.array([True, True]), jnp.zeros(3), gravity_wrench(0.2))
    >>> round(float(d), 3)  # each contact takes half the 1.962 N weight
    4.019
  """
  pinv = resolve_options(options).pinv
  prep = _prepare(normals, mask, positions=positions, forces=forces, center=center,
                  extra=(mu, task_wrenches))
  mu = _mu(mu, prep.dtype)
  w = _as_task_wrenches(task_wrenches, prep.dtype)
  w = jnp.where(jnp.isfinite(w), w, 0)
  return jnp.where(prep.finite, _delta_task(prep, w, mu, pinv), 0)


def _delta_task(prep: _Prepared, w: jax.Array, mu: jax.Array, pinv: str) -> jax.Array:
  f_task = prep.forces[None] + _task_forces(prep, w, pinv)
  deltas = jax.vmap(lambda f: _delta(prep.unit_normals, f, prep.active, mu))(f_task)
  return jnp.min(deltas)


def gravity_wrench(mass: ArrayLike, g: ArrayLike = STANDARD_GRAVITY) -> jax.Array:
  """The task wrench that holds an object of ``mass`` against gravity along -z.

  Args:
    mass: () object mass, kg (leading batch axes are kept).
    g: gravitational acceleration, m/s^2.

  Returns:
    (..., 1, 6) ``[[0, 0, mass * g, 0, 0, 0]]``: the upward force the contacts must apply, zero torque.

  Example:
    >>> [round(x, 4) for x in gravity_wrench(2.0)[0].tolist()]
    [0.0, 0.0, 19.62, 0.0, 0.0, 0.0]
  """
  mass = jnp.asarray(mass)
  fz = (mass * jnp.asarray(g)).astype(_float_dtype(mass, g))
  z = jnp.zeros_like(fz)
  return jnp.stack([z, z, fz, z, z, z], axis=-1)[..., None, :]


@functools.partial(jax.jit, static_argnames=("num_edges", "options"))
def grasp_quality(positions: ArrayLike, normals: ArrayLike, forces: ArrayLike, mask: ArrayLike, center: ArrayLike,
                  task_wrenches: ArrayLike, *, mu: ArrayLike = 1.0, num_edges: int = 4,
                  options: HullOptions | None = None) -> GraspQuality:
  """All metrics of one grasp, sharing the preprocessing and cone edges.

  Args:
    positions: (n, 3) contact positions, m.
    normals: (n, 3) contact normals pointing from the hand into the object.
    forces: (n, 3) forces the hand applies to the object, N.
    mask: (n,) bool, which slots hold a contact.
    center: (3,) object centre of mass, m.
    task_wrenches: (k, 6) or (6,) task wrenches for delta_task.
    mu: friction coefficient (cones of the epsilons and margins of the deltas).
    num_edges: edges per friction cone (static).
    options: how the hulls are searched and the pseudoinverse computed (static, :class:`HullOptions`); None for the
      defaults.

  Returns:
    :class:`GraspQuality` of scalars; equal to calling each metric on its own.

  Example:
    >>> import jax, jax.numpy as jnp
    >>> n = jnp.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    >>> p = -0.05 * n
    >>> q = jax.jit(grasp_quality)(p, n, 3.0 * n, jnp.ones(3, bool), jnp.zeros(3), gravity_wrench(0.1))
    >>> int(q.num_contacts), bool(q.force_origin_inside), bool(q.epsilon_f > 0)
    (3, True, True)
  """
  _check_num_edges(num_edges)
  search = _hull_search(options)
  prep = _prepare(normals, mask, positions=positions, forces=forces, center=center,
                  extra=(mu, task_wrenches))
  mu = _mu(mu, prep.dtype)
  w = _as_task_wrenches(task_wrenches, prep.dtype)
  w = jnp.where(jnp.isfinite(w), w, 0)
  eps_f, eps_t, in_f, in_t, enough = _epsilons(prep, mu, num_edges, force=True, torque=True, search=search)
  d_cur = jnp.where(prep.finite, _delta(prep.unit_normals, prep.forces, prep.active, mu), 0)
  d_task = jnp.where(prep.finite, _delta_task(prep, w, mu, search.pinv), 0)
  return GraspQuality(
      epsilon_f=eps_f,
      epsilon_tau=eps_t,
      delta_cur=d_cur,
      delta_task=d_task,
      num_contacts=jnp.sum(prep.active).astype(jnp.int32),
      enough_contacts=enough,
      force_origin_inside=in_f,
      torque_origin_inside=in_t,
      finite_input=prep.finite,
  )
