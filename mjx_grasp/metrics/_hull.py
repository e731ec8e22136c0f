"""Exact distance from the origin to the nearest facet of a 3-D convex hull: the searches behind epsilon_f and
epsilon_tau."""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from mjx_grasp.metrics._core import _DEGENERATE_ULPS, _HIGHEST, _INSIDE_ULPS, _pow2_scale, _safe_norm
from mjx_grasp.metrics.options import HullOptions, resolve_options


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
