"""The metrics of one grasp: epsilon_f, epsilon_tau, the grasp matrix, delta_cur, delta_task and grasp_quality."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from mjx_grasp.metrics._core import (_HIGHEST, _PINV_ULPS, STANDARD_GRAVITY, GraspQuality, _check_mask,
                                     _check_num_edges, _check_points, _clean, _cone_edges, _float_dtype, _frames, _mu,
                                     _pow2_scale, _rows_finite, _safe_norm, _unit_normals)
from mjx_grasp.metrics._hull import _hull_margin, _hull_search, _HullSearch, _torque_points
from mjx_grasp.metrics.options import PINV_METHODS, HullOptions, resolve_options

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
