"""Tests of mjx_grasp.metrics against qhull (scipy) and plain numpy versions of the paper's equations.

float64 runs happen inside ``jax.enable_x64(True)`` blocks only; a fixture checks that every test leaves the flag as
it found it, so other test modules keep JAX's float32 default.
"""

from __future__ import annotations

import dataclasses
import doctest
import functools
import itertools
import pathlib
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from mjx_grasp import metrics as M
# The hull searches' internals, checked against qhull.
from mjx_grasp.metrics import _core as MC, _hull as MH, quality as MQ

ROOT = pathlib.Path(__file__).resolve().parents[1]
SLOTS = 7


@pytest.fixture(autouse=True)
def _x64_unchanged():
  before = bool(jax.config.jax_enable_x64)
  yield
  assert bool(jax.config.jax_enable_x64) == before, "a test left jax_enable_x64 changed"


# --------------------------------------------------------------------------------------------------------------
# Independent numpy references (float64).


def ref_frames(normals: np.ndarray) -> np.ndarray:
  """(n, 3, 3) frames (n, t1, t2): the shortest-arc rotation from z to n, built by scipy from axis and angle.

  At n = -z exactly the rotation is the limit along +x (half a turn about y), the library's convention.
  """
  n = normals / np.linalg.norm(normals, axis=-1, keepdims=True)
  v = np.cross(np.array([0.0, 0.0, 1.0]), n)
  s = np.linalg.norm(v, axis=-1, keepdims=True)
  angle = np.arctan2(s[:, 0], n[:, 2])
  axis = np.where(s > 0, v / np.where(s > 0, s, 1), np.array([0.0, 1.0, 0.0]))
  rot = Rotation.from_rotvec(axis * angle[:, None]).as_matrix()
  return np.stack([rot[:, :, 2], rot[:, :, 0], rot[:, :, 1]], axis=-1)


def ref_cone_edges(normals: np.ndarray, mu: float = 1.0, m: int = 4) -> np.ndarray:
  """(n, m, 3): R (sin b cos phi, sin b sin phi, cos b) with R the shortest arc z -> n, as the paper's cone."""
  fr = ref_frames(normals)
  b = np.arctan(mu)
  phi = 2 * np.pi * np.arange(m) / m
  return (np.cos(b) * fr[:, None, :, 0] + np.sin(b) * (np.cos(phi)[None, :, None] * fr[:, None, :, 1]
                                                        + np.sin(phi)[None, :, None] * fr[:, None, :, 2]))


def qhull_epsilon(points: np.ndarray) -> float:
  """Distance from the origin to the nearest facet of conv(points); 0 if not strictly inside or qhull fails."""
  try:
    hull = ConvexHull(points)
  except (QhullError, ValueError):
    return 0.0
  offsets = hull.equations[:, 3]
  return float(-offsets.max()) if np.all(offsets < 0) else 0.0


def ref_epsilons(pos, nrm, mask, center, mu=1.0, m=4):
  """(eps_f, eps_tau, torque scale) with qhull on the reference primitives of the active contacts."""
  e = ref_cone_edges(nrm[mask], mu, m)
  tau = np.cross((pos[mask] - center)[:, None, :], e)
  scale = float(np.linalg.norm(tau, axis=-1).max()) if mask.any() else 0.0
  return qhull_epsilon(e.reshape(-1, 3)), qhull_epsilon(tau.reshape(-1, 3)), scale


def ref_delta(normals, forces, mu=1.0) -> float:
  """Paper eq. 3 with the original code's rules, contact by contact."""
  num = den = 0.0
  for n, f in zip(normals, forces):
    n_hat = n / np.linalg.norm(n)
    f_n = float(f @ n_hat)
    f_abs = float(np.linalg.norm(f))
    den += f_abs
    if f_n < 0:
      continue
    f_t = np.sqrt(max(f_abs**2 - f_n**2, 0.0))
    num += f_abs * (mu * f_n - f_t)
  return num / den if den > 0 else 0.0


def skew(r):
  return np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])


def ref_grasp_matrix(pos, nrm, center):
  fr = ref_frames(nrm)
  return np.concatenate([np.vstack([fr[i], skew(pos[i] - center) @ fr[i]]) for i in range(len(pos))], axis=1)


def ref_delta_task(pos, nrm, forces, center, wrenches, mu=1.0) -> float:
  """Paper eq. 4 with the textbook contact-frame G and numpy's pinv."""
  fr = ref_frames(nrm)
  g_pinv = np.linalg.pinv(ref_grasp_matrix(pos, nrm, center), rcond=1e-10)
  out = []
  for w in wrenches:
    lam = (g_pinv @ w).reshape(-1, 3)
    f_add = np.einsum("nij,nj->ni", fr, lam)
    out.append(ref_delta(nrm, forces + f_add, mu))
  return min(out)


# --------------------------------------------------------------------------------------------------------------
# Random grasps.


def random_grasps(seed: int, batch: int, *, kmin: int = 2, kmax: int = SLOTS, garbage: bool = True):
  """Contact sets resembling grasps (points on spheres, roughly inward normals) mixed with arbitrary ones.

  Normals have random lengths. Masked slots hold garbage: huge values, inf or NaN.
  """
  rng = np.random.default_rng(seed)
  center = rng.uniform(-0.1, 0.1, (batch, 3))
  k = rng.integers(kmin, kmax + 1, batch)
  sphere_like = rng.random(batch) < 0.6
  d = rng.normal(size=(batch, SLOTS, 3))
  d /= np.linalg.norm(d, axis=-1, keepdims=True)
  radius = rng.uniform(0.02, 0.1, (batch, 1, 1))
  pos = np.where(sphere_like[:, None, None], center[:, None] + radius * d,
                 center[:, None] + rng.uniform(-0.1, 0.1, (batch, SLOTS, 3)))
  nrm = np.where(sphere_like[:, None, None], -d + 0.4 * rng.normal(size=(batch, SLOTS, 3)),
                 rng.normal(size=(batch, SLOTS, 3)))
  nrm *= rng.uniform(0.3, 3.0, (batch, SLOTS, 1))
  # Forces: pushing within or outside the cone, some pulling, some zero.
  unit = nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)
  f_n = rng.uniform(-1.0, 8.0, (batch, SLOTS, 1))
  tang = rng.normal(size=(batch, SLOTS, 3)) * rng.uniform(0.0, 4.0, (batch, SLOTS, 1))
  forces = f_n * unit + tang - np.sum(tang * unit, -1, keepdims=True) * unit
  forces[rng.random((batch, SLOTS)) < 0.05] = 0.0
  mask = np.zeros((batch, SLOTS), bool)
  for b in range(batch):
    mask[b, rng.permutation(SLOTS)[: k[b]]] = True
  if garbage:
    junk = rng.choice(np.array([np.nan, np.inf, -np.inf, 1e30, 7.0]), size=(batch, SLOTS, 3))
    pos = np.where(mask[..., None], pos, junk)
    nrm = np.where(mask[..., None], nrm, rng.permuted(junk, axis=0))
    forces = np.where(mask[..., None], forces, junk[::-1])
  mass = rng.uniform(0.05, 1.0, batch)
  wrenches = np.zeros((batch, 2, 6))
  wrenches[:, 0, 2] = mass * 9.81
  wrenches[:, 1] = rng.normal(size=(batch, 6)) * np.array([1, 1, 1, 0.05, 0.05, 0.05])
  return dict(positions=pos, normals=nrm, forces=forces, mask=mask, center=center, wrenches=wrenches)


def as_jax(g: dict, dtype) -> tuple:
  cast = lambda x: jnp.asarray(np.asarray(x, dtype))
  return (cast(g["positions"]), cast(g["normals"]), cast(g["forces"]), jnp.asarray(g["mask"]), cast(g["center"]),
          cast(g["wrenches"]))


def rounded(g: dict, dtype) -> dict:
  """The grasp as the dtype sees it (so float32 runs compare against a reference on the same inputs)."""
  out = dict(g)
  for key in ("positions", "normals", "forces", "center", "wrenches"):
    with np.errstate(over="ignore", invalid="ignore"):
      out[key] = np.asarray(g[key], dtype).astype(np.float64)
  return out


# Compilation dominates the run time on CPU, so every test goes through the same few compiled functions: batches
# are padded to one of BUCKETS (repeating the first grasp), slots to SLOTS (masked NaN), task sets to 2 wrenches
# (repeating the first), and mu is a traced argument.
BUCKETS = (16, 1024)
METRICS = ("epsilon_f", "epsilon_tau", "delta_cur", "delta_task")


def _standardize(g: dict) -> tuple[dict, int]:
  g = dict(g)
  batch, slots = g["mask"].shape
  if slots < SLOTS:
    extra = SLOTS - slots
    for key in ("positions", "normals", "forces"):
      g[key] = np.concatenate([g[key], np.full((batch, extra, 3), np.nan)], axis=1)
    g["mask"] = np.concatenate([g["mask"], np.zeros((batch, extra), bool)], axis=1)
  if g["wrenches"].shape[1] == 1:
    g["wrenches"] = np.concatenate([g["wrenches"], g["wrenches"]], axis=1)
  size = next(b for b in BUCKETS + (batch,) if b >= batch)
  g = {k: np.concatenate([v, np.repeat(v[:1], size - batch, axis=0)]) for k, v in g.items()}
  return g, batch


# The hull search formulations the qhull checks run with (HullOptions.search); the helpers below take a search name,
# a whole M.HullOptions, or None for the defaults (every field "auto").
SEARCHES = ("chunked", "wrap")


def hull_options(search: str | M.HullOptions | None) -> M.HullOptions | None:
  return M.HullOptions(search=search) if isinstance(search, str) else search


# Each distinct options value is a static argument, so it has its own compiled functions.
@functools.cache
def _quality_fn(options: M.HullOptions | None = None):
  f = lambda p, n, fr, m, c, w, mu: M.grasp_quality(p, n, fr, m, c, w, mu=mu, options=options)
  return jax.jit(jax.vmap(f, in_axes=(0, 0, 0, 0, 0, 0, None)))


def _objective(pos, nrm, frc, center, wrenches, mu, mask, weights, options=None):
  q = M.grasp_quality(pos, nrm, frc, mask, center, wrenches, mu=mu, options=options)
  return weights @ jnp.stack([getattr(q, name) for name in METRICS])


@functools.cache
def _grad_fn(options: M.HullOptions | None = None):
  vg = jax.value_and_grad(functools.partial(_objective, options=options), argnums=(0, 1, 2, 3, 4, 5))
  return jax.jit(jax.vmap(vg, in_axes=(0, 0, 0, 0, 0, None, 0, None)))


def quality(g: dict, dtype=np.float32, mu: float = 1.0, search: str | M.HullOptions | None = None) -> M.GraspQuality:
  """grasp_quality of a batch of grasps (dict of numpy arrays with a leading batch axis), with the hull search
  ``search`` (a name of SEARCHES, or HullOptions)."""
  gs, batch = _standardize(g)
  p, n, f, m, c, w = as_jax(gs, dtype)
  q = _quality_fn(hull_options(search))(p, n, f, m, c, w, jnp.asarray(mu, dtype))
  return jax.tree_util.tree_map(lambda x: np.asarray(x)[:batch], q)


def gradients(g: dict, dtype=np.float32, mu: float = 1.0, weights=(1.0, 10.0, 0.1, 0.1),
              search: str | M.HullOptions | None = None):
  """(value, (d/dpositions, d/dnormals, d/dforces, d/dcenter, d/dwrenches, d/dmu)) of sum_k weights_k metric_k."""
  gs, batch = _standardize(g)
  p, n, f, m, c, w = as_jax(gs, dtype)
  val, grads = _grad_fn(hull_options(search))(p, n, f, c, w, jnp.asarray(mu, dtype), m, jnp.asarray(weights, dtype))
  grads = [np.asarray(x)[:batch] for x in grads]
  slots = g["mask"].shape[1]
  grads[:3] = [x[:, :slots] for x in grads[:3]]
  grads[4] = grads[4][:, : g["wrenches"].shape[1]]
  return np.asarray(val)[:batch], grads


def single(g: dict, b: int) -> dict:
  return {k: v[b] for k, v in g.items()}


# --------------------------------------------------------------------------------------------------------------
# Friction cones and frames.


def _unit_rows(x):
  return x / np.linalg.norm(x, axis=-1, keepdims=True)


@pytest.mark.parametrize("mu,m", [(1.0, 4), (0.5, 4), (2.0, 3), (0.3, 8), (0.0, 4), (1.0, 1)])
def test_cone_edges_form_a_true_cone(mu, m):
  rng = np.random.default_rng(1)
  nrm = np.concatenate([rng.normal(size=(200, 3)) * rng.uniform(0.1, 5, (200, 1)),
                        [[0, 0, 1.0], [0, 0, -1.0], [0, 0, -3.0], [1e-4, 0, -1], [0, 1e-7, -1], [1, 0, 0]]])
  e = np.asarray(M.friction_cone_edges(jnp.asarray(nrm, jnp.float32), mu=mu, num_edges=m), np.float64)
  n_hat = _unit_rows(nrm)
  assert e.shape == (len(nrm), m, 3)
  np.testing.assert_allclose(np.linalg.norm(e, axis=-1), 1.0, atol=2e-6)
  np.testing.assert_allclose(np.einsum("nmi,ni->nm", e, n_hat), np.cos(np.arctan(mu)), atol=2e-6)
  if m > 1 and mu > 0:
    # Consecutive edges are 2 pi / m apart around the normal (the tangential parts of a regular polygon).
    tang = _unit_rows(e - np.einsum("nmi,ni->nm", e, n_hat)[..., None] * n_hat[:, None])
    cosines = np.einsum("nmi,nmi->nm", tang, np.roll(tang, -1, axis=1))
    np.testing.assert_allclose(cosines, np.cos(2 * np.pi / m), atol=1e-5)


def test_cone_edges_equal_reference_cone_as_sets():
  g = random_grasps(2, 300, garbage=False)
  nrm = g["normals"].reshape(-1, 3)
  with jax.enable_x64(True):
    e = np.asarray(M.friction_cone_edges(jnp.asarray(nrm), mu=0.7, num_edges=4))
  r = ref_cone_edges(nrm, 0.7, 4)
  # Same edge set: every reference edge has a JAX edge at distance ~0 (order may differ).
  dist = np.linalg.norm(e[:, :, None, :] - r[:, None, :, :], axis=-1).min(axis=1)
  assert dist.max() < 1e-12


def _quat_edges(n, mu, order):
  """Replica of the original quaternion construction; order 'released' = A Rz Rx A^-1, 'intended' = A^-1 Rz Rx A."""
  n = np.asarray(n, float)
  z = np.array([0.0, 0.0, 1.0])
  axis = np.cross(n / np.linalg.norm(n), z)
  ang = np.arccos(np.clip(n @ z / np.linalg.norm(n), -1, 1))
  a = Rotation.from_rotvec(axis / np.linalg.norm(axis) * ang) if np.linalg.norm(axis) > 1e-12 else Rotation.identity()
  out = []
  for j in range(4):
    rz, rx = Rotation.from_euler("z", j * np.pi / 2), Rotation.from_euler("x", np.arctan(mu))
    q = a * rz * rx * a.inv() if order == "released" else a.inv() * rz * rx * a
    out.append(q.apply(n))
  return np.array(out)


def test_cone_edges_equal_the_original_codes_intended_rotation():
  rng = np.random.default_rng(3)
  for n in rng.normal(size=(50, 3)):
    if n[2] / np.linalg.norm(n) < -0.99:
      continue
    ours = np.asarray(M.friction_cone_edges(jnp.asarray(n[None], jnp.float32), mu=0.9)[0], np.float64)
    intended = _quat_edges(n / np.linalg.norm(n), 0.9, "intended")
    assert np.linalg.norm(ours[:, None] - intended[None], axis=-1).min(axis=0).max() < 1e-5
  # The released composition is not a cone for a normal 45 degrees from z: edges at 0, 90, 180, 90 degrees.
  n45 = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
  released = _quat_edges(n45, 1.0, "released")
  angles = np.degrees(np.arccos(np.clip(released @ n45, -1, 1)))
  np.testing.assert_allclose(np.sort(angles), [0, 90, 90, 180], atol=1e-4)


def test_contact_frames_orthonormal_right_handed_and_continuous():
  rng = np.random.default_rng(4)
  nrm = np.concatenate([rng.normal(size=(500, 3)), [[0, 0, -1.0], [1e-5, 2e-5, -1.0], [0, 0, 1.0]]])
  frames = jax.jit(M.contact_frames)
  fr = np.asarray(frames(jnp.asarray(nrm, jnp.float32)), np.float64)
  eye = np.broadcast_to(np.eye(3), fr.shape)
  np.testing.assert_allclose(np.swapaxes(fr, 1, 2) @ fr, eye, atol=1e-6)
  np.testing.assert_allclose(np.linalg.det(fr), 1.0, atol=1e-6)
  np.testing.assert_allclose(fr[..., 0], _unit_rows(nrm), atol=1e-6)
  # Lipschitz away from the pole at -z: a 1e-4 rad change of the normal moves the frame by O(1e-4).
  away = _unit_rows(nrm[:500])
  away = away[away[:, 2] > -0.9]
  step = _unit_rows(away + 1e-4 * _unit_rows(rng.normal(size=away.shape)))
  with jax.enable_x64(True):
    f0 = np.asarray(frames(jnp.asarray(away)))
    f1 = np.asarray(frames(jnp.asarray(step)))
  jump = np.abs(f1 - f0).max(axis=(1, 2)) / np.linalg.norm(step - away, axis=-1)
  assert jump.max() < 1.0 / (1 - 0.9) + 2
  # Unusable normals get a zero frame and zero cone edges.
  bad = jnp.array([[0.0, 0.0, 0.0], [np.nan, 0, 1], [np.inf, 0, 0]], jnp.float32)
  assert np.all(np.asarray(M.contact_frames(bad)) == 0)
  assert np.all(np.asarray(M.friction_cone_edges(bad)) == 0)


# --------------------------------------------------------------------------------------------------------------
# Epsilons against qhull.


def _check_epsilons_against_qhull(g, q, rtol, atol_rel, both_branches=True):
  batch = len(g["mask"])
  ref = np.array([ref_epsilons(g["positions"][b], g["normals"][b], g["mask"][b], g["center"][b])
                  for b in range(batch)])
  ref_f, ref_t, scale_t = ref.T
  pairs = ((q.epsilon_f, ref_f, np.ones(batch), q.force_origin_inside, "epsilon_f"),
           (q.epsilon_tau, ref_t, scale_t, q.torque_origin_inside, "epsilon_tau"))
  for got, want, scale, inside, name in pairs:
    # Relative to the value, plus an absolute floor relative to the size of the primitives (qhull reports 1e-18
    # where the origin lies on a facet, this library 0).
    excess = np.abs(got - want) - (rtol * want + atol_rel * scale)
    worst = int(np.argmax(excess))
    assert excess[worst] <= 0, (name, worst, got[worst], want[worst])
    # Both branches (strictly inside, not inside) occur, so the comparison exercises both.
    assert not both_branches or 0.05 < np.mean(want > 0) < 0.98, name
    assert np.all(inside[want > 1e3 * atol_rel * scale]), name
    assert np.all(got[~inside] == 0), name


@pytest.mark.parametrize("search", SEARCHES)
def test_epsilons_match_qhull_float64(search):
  g = random_grasps(10, 1000)
  with jax.enable_x64(True):
    q = quality(g, np.float64, search=search)
  assert q.epsilon_f.dtype == np.float64
  _check_epsilons_against_qhull(g, q, rtol=1e-6, atol_rel=1e-12)


@pytest.mark.parametrize("search", SEARCHES)
def test_epsilons_match_qhull_float32(search):
  g = random_grasps(11, 1000)
  q = quality(g, np.float32, search=search)
  assert q.epsilon_f.dtype == np.float32
  _check_epsilons_against_qhull(rounded(g, np.float32), q, rtol=1e-4, atol_rel=1e-6)


@pytest.mark.parametrize("search", SEARCHES)
def test_epsilons_match_qhull_near_the_basis_pole(search):
  # The tangent basis is singular at n = -z; normals 1e-7 to 0.1 rad from it (and exactly on it) must still give
  # true cones and the qhull epsilons of the reference cones.
  rng = np.random.default_rng(12)
  g = random_grasps(12, 300, kmin=3, garbage=False)
  tilt = 10.0 ** rng.uniform(-7, -1, (300, 1))
  tilt[:20] = 0.0
  az = rng.uniform(0, 2 * np.pi, (300, 1))
  g["normals"][:, 0] = np.concatenate([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)], 1)
  mask = g["mask"].copy()
  mask[:, 0] = True
  g["mask"] = mask
  q = quality(g, np.float32, search=search)
  _check_epsilons_against_qhull(rounded(g, np.float32), q, rtol=1e-4, atol_rel=1e-6, both_branches=False)


def _grasp(pos, nrm, forces=None, center=(0.0, 0.0, 0.0), mass=0.5):
  pos, nrm = np.asarray(pos, float), np.asarray(nrm, float)
  forces = 2.0 * _unit_rows(nrm) if forces is None else np.asarray(forces, float)
  return dict(positions=pos, normals=nrm, forces=forces, mask=np.ones(len(pos), bool),
              center=np.asarray(center, float), wrenches=np.array([[0, 0, 9.81 * mass, 0, 0, 0]]))


def _one(g, dtype=np.float64, mu: float = 1.0, search: str | None = None) -> M.GraspQuality:
  q = quality({k: np.asarray(v)[None] for k, v in g.items()}, dtype, mu, search=search)
  return jax.tree_util.tree_map(lambda x: x[0], q)


@pytest.mark.parametrize("search", SEARCHES)
def test_antipodal_pair(search):
  g = _grasp([[-0.05, 0, 0], [0.05, 0, 0]], [[1.0, 0, 0], [-1.0, 0, 0]])
  with jax.enable_x64(True):
    q = _one(g, search=search)
  assert q.enough_contacts and q.force_origin_inside and not q.torque_origin_inside
  e = ref_cone_edges(g["normals"])
  assert q.epsilon_f == pytest.approx(qhull_epsilon(e.reshape(-1, 3)), rel=1e-9)
  assert q.epsilon_f == pytest.approx(0.5, rel=1e-12)  # facets |y| + |z| = 1/sqrt(2)
  # Torques of an antipodal pair lie in the plane perpendicular to the grasp axis: flat hull, qhull fails, 0.
  tau = np.cross(g["positions"][:, None], e).reshape(-1, 3)
  with pytest.raises(QhullError):
    ConvexHull(tau)
  assert q.epsilon_tau == 0


@pytest.mark.parametrize("search", SEARCHES)
def test_coplanar_force_primitives_give_zero(search):
  # Without friction the primitives are the normals themselves; three coplanar normals span a flat hull.
  nrm = [[1.0, 0, 0], [-0.5, 0.866, 0], [-0.5, -0.866, 0]]
  g = _grasp(0.05 * -np.asarray(nrm), nrm)
  with pytest.raises(QhullError):
    ConvexHull(np.asarray(nrm))
  for dtype, ctx in ((np.float32, jax.enable_x64(False)), (np.float64, jax.enable_x64(True))):
    with ctx:
      q = _one(g, dtype, mu=0.0, search=search)
      q1 = _one(g, dtype, mu=1.0, search=search)
    assert q.epsilon_f == 0 and not q.force_origin_inside
    assert q1.epsilon_f > 0.1 and q1.force_origin_inside  # with friction the same contacts span 3-D


@pytest.mark.parametrize("search", SEARCHES)
def test_coplanar_contacts_with_friction_match_qhull(search):
  ang = np.array([0.0, 2.1, 4.0, 5.0])
  pos = 0.05 * np.stack([np.cos(ang), np.sin(ang), np.zeros(4)], 1)
  g = _grasp(pos, -pos + np.array([0.0, 0.0, 0.01]))
  with jax.enable_x64(True):
    q = _one(g, search=search)
  rf, rt, _ = ref_epsilons(g["positions"], g["normals"], g["mask"], g["center"])
  assert rt > 0 and rf > 0
  assert q.epsilon_f == pytest.approx(rf, rel=1e-9) and q.epsilon_tau == pytest.approx(rt, rel=1e-9)


@pytest.mark.parametrize("search", SEARCHES)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_collinear_primitives_give_zero(dtype, search):
  # mu = 0 antipodal: force primitives +-x (collinear through the origin, qhull cannot build a hull).
  g = _grasp([[-0.05, 0, 0], [0.05, 0, 0], [0.0, 0.05, 0]], [[1.0, 0, 0], [-1.0, 0, 0], [-1.0, 0, 0]])
  with jax.enable_x64(dtype == np.float64):
    q = _one(g, dtype, mu=0.0, search=search)
  assert q.epsilon_f == 0 and not q.force_origin_inside
  # Torque primitives of contacts whose normals pass through the centre are all 0: a single repeated point.
  g2 = _grasp([[-0.05, 0, 0], [0.05, 0, 0], [0, -0.05, 0], [0, 0, 0.05]],
              [[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]])
  with jax.enable_x64(dtype == np.float64):
    q2 = _one(g2, dtype, mu=0.0, search=search)
    q3 = _one(g2, dtype, mu=1.0, search=search)
  assert q2.epsilon_tau == 0 and not q2.torque_origin_inside and q2.epsilon_f == 0
  assert q3.epsilon_tau > 0 and q3.epsilon_f > 0


@pytest.mark.parametrize("search", SEARCHES)
def test_origin_outside_gives_zero(search):
  # All normals within 45 degrees of +x: every force primitive has x > 0, the origin lies outside.
  rng = np.random.default_rng(5)
  nrm = np.array([1.0, 0, 0]) + 0.3 * rng.normal(size=(5, 3))
  pos = rng.normal(size=(5, 3)) * 0.05
  g = _grasp(pos, nrm)
  e = ref_cone_edges(nrm, 0.2)
  hull = ConvexHull(e.reshape(-1, 3))
  assert np.any(hull.equations[:, 3] > 0)
  with jax.enable_x64(True):
    q = _one(g, mu=0.2, search=search)
  assert q.epsilon_f == 0 and not q.force_origin_inside and q.enough_contacts


@pytest.mark.parametrize("search", SEARCHES)
def test_repeated_contacts_change_nothing(search):
  g = random_grasps(6, 1, kmin=3, kmax=5, garbage=False)
  g1 = single(g, 0)
  idx = np.nonzero(g1["mask"])[0]
  free = np.nonzero(~g1["mask"])[0]
  g2 = dict(g1, mask=g1["mask"].copy(), positions=g1["positions"].copy(), normals=g1["normals"].copy(),
            forces=g1["forces"].copy())
  g2["mask"][free[0]] = True
  for key in ("positions", "normals"):
    g2[key][free[0]] = g2[key][idx[0]]
  g2["forces"][free[0]] = 0.0  # a duplicate without force: delta changes by neither numerator nor denominator
  with jax.enable_x64(True):
    q1, q2 = _one(g1, search=search), _one(g2, search=search)
  for name in ("epsilon_f", "epsilon_tau", "delta_cur"):
    assert getattr(q2, name) == pytest.approx(getattr(q1, name), rel=1e-10, abs=1e-14), name
  assert q2.num_contacts == q1.num_contacts + 1


@pytest.mark.parametrize("search", SEARCHES)
def test_zero_and_unnormalized_normals(search):
  g = single(random_grasps(7, 1, kmin=5, kmax=5, garbage=False), 0)
  idx = np.nonzero(g["mask"])[0]
  scaled = dict(g, normals=g["normals"] * np.random.default_rng(0).uniform(0.01, 100, (SLOTS, 1)))
  zeroed = dict(g, normals=g["normals"].copy())
  zeroed["normals"][idx[0]] = 0.0
  dropped = dict(g, mask=g["mask"].copy())
  dropped["mask"][idx[0]] = False
  with jax.enable_x64(True):
    q, qs, qz, qd = (_one(x, search=search) for x in (g, scaled, zeroed, dropped))
  for name in ("epsilon_f", "epsilon_tau", "delta_cur", "delta_task"):
    assert getattr(qs, name) == pytest.approx(getattr(q, name), rel=1e-9, abs=1e-14), name
    # A zero normal makes its slot inactive, exactly like masking it out.
    assert getattr(qz, name) == getattr(qd, name), name
  assert qz.num_contacts == 4 and qz.finite_input


@pytest.mark.parametrize("search", SEARCHES)
def test_masked_garbage_and_nan_do_not_leak(search):
  g = random_grasps(8, 16, kmin=3)
  clean = {k: v.copy() for k, v in g.items()}
  for key in ("positions", "normals", "forces"):
    clean[key][~g["mask"]] = 0.25
  q, qc = quality(g, search=search), quality(clean, search=search)
  for name in METRICS:
    np.testing.assert_array_equal(getattr(q, name), getattr(qc, name), err_msg=name)
  assert np.all(q.finite_input)
  # Gradients exist and vanish on masked slots even when they hold NaN.
  _, grads = gradients(g, search=search)
  _, grads_clean = gradients(clean, search=search)
  for gr, gc in zip(grads, grads_clean):
    assert np.all(np.isfinite(gr))
    np.testing.assert_array_equal(gr, gc)
  for gr in grads[:3]:
    assert np.all(gr[~g["mask"]] == 0) and np.any(gr[g["mask"]] != 0)


@pytest.mark.parametrize("search", SEARCHES)
def test_nan_in_an_active_slot_zeros_every_metric(search):
  g = random_grasps(9, 4, kmin=4, garbage=False)
  for b, key in enumerate(("positions", "normals", "forces", "center")):
    arr = g[key][b]
    if key == "center":
      arr[1] = np.nan
    else:
      arr[np.nonzero(g["mask"][b])[0][0], 1] = np.nan
  q = quality(g, search=search)
  assert not np.any(q.finite_input)
  for name in METRICS:
    assert np.all(getattr(q, name) == 0), name
  assert not np.any(q.force_origin_inside | q.torque_origin_inside)
  _, grads = gradients(g, search=search)
  assert all(np.all(np.isfinite(gr)) for gr in grads)


@pytest.mark.parametrize("search", SEARCHES)
def test_too_few_contacts(search):
  g = random_grasps(13, 16, kmin=0, kmax=1, garbage=True)
  q = quality(g, search=search)
  assert np.all(q.num_contacts == g["mask"].sum(1))
  assert not np.any(q.enough_contacts)
  assert np.all(q.epsilon_f == 0) and np.all(q.epsilon_tau == 0)
  none = g["mask"].sum(1) == 0
  assert none.any() and np.all(q.delta_cur[none] == 0) and np.all(q.delta_task[none] == 0)


@pytest.mark.parametrize("search", SEARCHES)
def test_degenerate_inputs_give_finite_outputs_and_gradients(search):
  n = SLOTS
  base = random_grasps(14, 1, garbage=False)
  cases = []
  for fill in (0.0, 1e-30, 1e30, np.nan, np.inf):
    cases.append(dict(positions=np.full((n, 3), fill), normals=np.full((n, 3), fill), forces=np.full((n, 3), fill),
                      mask=np.ones(n, bool), center=np.full(3, fill), wrenches=np.full((2, 6), fill)))
  same = single(base, 0)
  same = dict(same, positions=np.tile(same["positions"][:1], (n, 1)), normals=np.tile(same["normals"][:1], (n, 1)),
              mask=np.ones(n, bool))
  cases.append(same)
  g = {k: np.stack([c[k] for c in cases]) for k in cases[0]}
  for dtype, x64 in ((np.float32, False), (np.float64, True)):
    with jax.enable_x64(x64), np.errstate(all="ignore"):
      q = quality(g, dtype, search=search)
      val, grads = gradients(g, dtype, search=search)
    for name in METRICS:
      assert np.all(np.isfinite(getattr(q, name))), (name, getattr(q, name))
    assert np.all(np.isfinite(val)) and all(np.all(np.isfinite(gr)) for gr in grads)
    assert list(q.finite_input) == [True, True, True, False, False, True]
    assert np.all(q.epsilon_f == 0) and np.all(q.epsilon_tau == 0)
    # Homogeneity survives the extremes: equal normals and forces (1, 1, 1) * s give delta_cur = sqrt(3) s mu.
    np.testing.assert_allclose(q.delta_cur[:3], np.sqrt(3) * np.array([0, 1e-30, 1e30]), rtol=1e-5)


# --------------------------------------------------------------------------------------------------------------
# Force metrics against numpy.


def test_delta_cur_matches_numpy():
  g = random_grasps(20, 400)
  with jax.enable_x64(True):
    q = quality(g, np.float64)
    d = np.asarray(jax.vmap(M.delta_cur)(*[jnp.asarray(g[k]) for k in ("normals", "forces", "mask")]))
  ref = np.array([ref_delta(g["normals"][b][g["mask"][b]], g["forces"][b][g["mask"][b]]) for b in range(400)])
  np.testing.assert_allclose(q.delta_cur, ref, rtol=1e-10, atol=1e-12)
  np.testing.assert_allclose(d, q.delta_cur, rtol=1e-12, atol=1e-14)
  assert (ref < 0).any() and (ref > 0).any()
  q32 = quality(g, np.float32)
  gr = rounded(g, np.float32)
  ref32 = np.array([ref_delta(gr["normals"][b][g["mask"][b]], gr["forces"][b][g["mask"][b]]) for b in range(400)])
  np.testing.assert_allclose(q32.delta_cur, ref32, rtol=1e-4, atol=1e-4)


def test_delta_cur_hand_cases():
  n = jnp.array([[1.0, 0, 0], [-2.0, 0, 0], [0, 1.0, 0]])
  m = jnp.array([True, True, True])
  # Forces along the normals: margin mu |f| each, weighted mean of |f| by |f|.
  f = jnp.array([[3.0, 0, 0], [-1.0, 0, 0], [0, 0, 0]])
  assert float(M.delta_cur(n, f, m, mu=0.5)) == pytest.approx(0.5 * (9 + 1) / 4)
  # A pulling contact counts in the denominator only.
  f = jnp.array([[3.0, 0, 4.0], [1.0, 0, 0], [0, 0, 0]])
  assert float(M.delta_cur(n, f, m)) == pytest.approx(5 * (3 - 4) / 6)
  assert float(M.delta_cur(n, jnp.zeros((3, 3)), m)) == 0
  assert float(M.delta_cur(n, f, jnp.zeros(3, bool))) == 0


def test_delta_task_matches_numpy():
  g = random_grasps(21, 300, kmin=2)
  with jax.enable_x64(True):
    q = quality(g, np.float64)
  ref = np.array([ref_delta_task(*(g[k][b][g["mask"][b]] for k in ("positions", "normals", "forces")),
                                 g["center"][b], g["wrenches"][b]) for b in range(300)])
  np.testing.assert_allclose(q.delta_task, ref, rtol=1e-7, atol=1e-9)
  # Both task wrenches attain the minimum somewhere, so the min over T is exercised.
  one = np.array([ref_delta_task(*(g[k][b][g["mask"][b]] for k in ("positions", "normals", "forces")),
                                 g["center"][b], g["wrenches"][b][:1]) for b in range(300)])
  assert np.any(np.abs(one - ref) > 1e-3) and np.any(np.abs(one - ref) < 1e-12)
  sub = {k: v[:100] for k, v in g.items()}
  q32 = quality(sub, np.float32)
  ok = g["mask"][:100].sum(1) >= 3  # well-conditioned G (two contacts leave G exactly rank 5)
  np.testing.assert_allclose(q32.delta_task[ok], ref[:100][ok], rtol=2e-3, atol=2e-3)


def test_delta_task_pinch_example_and_force_balance():
  n = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
  pos = -0.05 * n
  q = _one(dict(_grasp(pos[:2], n[:2], forces=5 * n[:2], mass=0.2)), np.float32)
  assert q.delta_task == pytest.approx(5 - 0.2 * 9.81 / 2, rel=1e-5)  # each contact lifts half the weight
  # With three contacts G has full rank: the added forces produce exactly the task wrench.
  w6 = np.array([[0.3, -0.2, 2.0, 0.01, 0.02, -0.01]])
  for method in M.PINV_METHODS:
    task_forces = jax.jit(lambda p, nn, c, w: MQ._task_forces(
        MQ._prepare(nn, np.ones(3, bool), positions=p, forces=jnp.zeros_like(p), center=c), w, method))
    with jax.enable_x64(True):
      f_add = np.asarray(task_forces(pos, n, np.zeros(3), w6))[0]
    wrench = np.concatenate([f_add.sum(0), np.cross(pos, f_add).sum(0)])
    np.testing.assert_allclose(wrench, w6[0], atol=1e-12, err_msg=method)


@pytest.mark.parametrize("method", [m for m in M.PINV_METHODS if m != "svd"])
def test_pinv_methods_match_numpy_and_svd_values_and_gradients(method):
  """Every pseudoinverse method gives numpy's pinv (rank 0, 3, 5 and 6 grasp matrices), delta_task's values and its
  gradients as the SVD does, finite on rank-deficient G."""
  from benchmarks.pinv import grasp_batch

  g, _ = grasp_batch(240, 7, seed=61)  # 0..7 active contacts
  ranks = np.linalg.matrix_rank(g)
  assert set(ranks) == {0, 3, 5, 6}
  ref = np.linalg.pinv(g, rcond=1e-10)
  for dtype, x64, tol in ((np.float64, True, 1e-12), (np.float32, False, 2e-5)):
    with jax.enable_x64(x64):
      rtol = MC._PINV_ULPS * float(jnp.finfo(dtype).eps)
      got = np.asarray(jax.jit(jax.vmap(lambda x: M.grasp_pinv(x, rtol=rtol, method=method)))(g.astype(dtype)))
    scale = np.abs(ref).max(axis=(1, 2), keepdims=True) + 1e-30
    assert np.all(np.abs(got - ref) <= tol * scale), (dtype, np.max(np.abs(got - ref) / scale))
  with pytest.raises(ValueError, match="method must be one of"):
    M.grasp_pinv(jnp.zeros((6, 9)), rtol=1e-6, method="lu")
  # delta_task through HullOptions.pinv: the same values and gradients as the SVD, finite everywhere.
  grasps = random_grasps(62, 40, kmin=1, garbage=False)
  out = {}
  for m in ("svd", method):
    options = M.HullOptions(pinv=m)
    f = jax.jit(jax.vmap(jax.value_and_grad(
        lambda p, nn, fr, msk, c, w: M.delta_task(p, nn, fr, msk, c, w, options=options), argnums=(0, 1, 2, 4, 5)),
        in_axes=(0, 0, 0, 0, 0, 0)))
    gs, b = _standardize(grasps)
    with jax.enable_x64(True):
      p, nn, fr, msk, c, w = as_jax(gs, np.float64)
      val, grads = f(p, nn, fr, msk, c, w)
    out[m] = [np.asarray(val)[:b]] + [np.asarray(x)[:b] for x in grads]
  assert np.mean(out["svd"][0] != 0) > 0.5
  for a, b_ in zip(out["svd"], out[method]):
    assert np.all(np.isfinite(b_))
    np.testing.assert_allclose(b_, a, rtol=1e-7, atol=1e-9)


def test_gravity_wrench():
  w = np.asarray(M.gravity_wrench(2.0))
  assert w.shape == (1, 6)
  np.testing.assert_allclose(w, [[0, 0, 19.62, 0, 0, 0]], rtol=1e-6)
  assert M.gravity_wrench(jnp.ones(5)).shape == (5, 1, 6)
  assert float(M.gravity_wrench(1.0, g=10.0)[0, 2]) == 10.0


def test_grasp_matrix_matches_textbook_and_maps_forces_to_wrenches():
  g = single(random_grasps(22, 1, kmin=SLOTS, garbage=False), 0)
  with jax.enable_x64(True):
    G = np.asarray(M.grasp_matrix(g["positions"], g["normals"], g["center"]))
    frames = np.asarray(M.contact_frames(g["normals"]))
    Gm = np.asarray(M.grasp_matrix(g["positions"], g["normals"], g["center"], mask=np.arange(SLOTS) != 2))
  assert G.shape == (6, 3 * SLOTS)
  # Same as the reference up to the (free) rotation of the tangent basis: G_i R_i^T is frame independent.
  blocks = G.reshape(6, SLOTS, 3).transpose(1, 0, 2)
  ref_blocks = ref_grasp_matrix(g["positions"], g["normals"], g["center"]).reshape(6, SLOTS, 3).transpose(1, 0, 2)
  np.testing.assert_allclose(blocks @ np.swapaxes(frames, 1, 2),
                             ref_blocks @ np.swapaxes(ref_frames(g["normals"]), 1, 2), atol=1e-12)
  np.testing.assert_allclose(blocks[:, :, 0], np.concatenate([
      _unit_rows(g["normals"]), np.cross(g["positions"] - g["center"], _unit_rows(g["normals"]))], 1), atol=1e-12)
  # G (R_i^T f_i) is the net wrench of the world forces f_i about the centre.
  lam = np.einsum("nji,nj->ni", frames, g["forces"]).reshape(-1)
  r = g["positions"] - g["center"]
  np.testing.assert_allclose(G @ lam, np.concatenate([g["forces"].sum(0), np.cross(r, g["forces"]).sum(0)]),
                             atol=1e-10)
  assert np.all(Gm[:, 6:9] == 0) and np.array_equal(np.delete(Gm, np.s_[6:9], 1), np.delete(G, np.s_[6:9], 1))


# --------------------------------------------------------------------------------------------------------------
# Gradients, invariances, API.


@pytest.mark.parametrize("search", SEARCHES)
def test_gradients_match_finite_differences(search):
  g = random_grasps(30, 12, kmin=4, garbage=False)
  rng = np.random.default_rng(30)
  keys = ("positions", "normals", "forces", "center", "wrenches")
  dirs = {k: rng.normal(size=g[k].shape) for k in keys}
  dmu, h = 0.3, 1e-6
  with jax.enable_x64(True):
    q = quality(g, np.float64, mu=0.8, search=search)
    assert np.mean(q.force_origin_inside) > 0.5 and np.mean(q.torque_origin_inside) > 0.5
    for i, name in enumerate(METRICS):
      weights = np.eye(4)[i]
      value, grads = gradients(g, np.float64, mu=0.8, weights=weights, search=search)
      shifted = lambda s: gradients({**g, **{k: g[k] + s * h * dirs[k] for k in keys}}, np.float64,
                                    mu=0.8 + s * h * dmu, weights=weights, search=search)[0]
      fd = (shifted(1) - shifted(-1)) / (2 * h)
      an = sum((gr * dirs[k]).reshape(len(gr), -1).sum(1) for gr, k in zip(grads, keys)) + grads[5] * dmu
      live = value != 0
      assert live.sum() >= 6, name
      np.testing.assert_allclose(an, fd, rtol=1e-5, atol=1e-7, err_msg=name)


@pytest.mark.parametrize("search", SEARCHES)
def test_invariance_to_slot_order_and_padding(search):
  g = random_grasps(40, 16)
  rng = np.random.default_rng(40)
  perm = np.stack([rng.permutation(SLOTS) for _ in range(16)])
  take = lambda x: np.take_along_axis(x, perm[..., None] if x.ndim == 3 else perm, axis=1)
  gp = dict(g, **{k: take(g[k]) for k in ("positions", "normals", "forces", "mask")})
  # Padding: 5 extra masked slots of garbage (a different static size, a different compiled function).
  pad = lambda x, v: np.concatenate([x, np.full(x.shape[:1] + (5,) + x.shape[2:], v)], axis=1)
  gpad = dict(g, **{k: pad(g[k], np.nan) for k in ("positions", "normals", "forces")}, mask=pad(g["mask"], False))
  with jax.enable_x64(True):
    q, qp, qpad = (quality(x, np.float64, search=search) for x in (g, gp, gpad))
  for name in ("epsilon_f", "epsilon_tau", "delta_cur", "delta_task", "num_contacts", "force_origin_inside",
               "torque_origin_inside"):
    np.testing.assert_allclose(getattr(qp, name), getattr(q, name), rtol=1e-9, atol=1e-13, err_msg=name)
    np.testing.assert_allclose(getattr(qpad, name), getattr(q, name), rtol=1e-9, atol=1e-13, err_msg=name)


@pytest.mark.parametrize("search", SEARCHES)
def test_scalar_vmap_and_jit_agree(search):
  g = random_grasps(41, 1, kmin=3)
  vm = quality(g, search=search)
  one = [a[0] for a in as_jax(g, np.float32)]
  opts = hull_options(search)
  eager = M.grasp_quality(*one, options=opts)
  jitted = jax.jit(lambda *a: M.grasp_quality(*a, options=opts))(*one)
  pos, nrm, frc, mask, c, w = one
  standalone = dict(epsilon_f=M.epsilon_f(nrm, mask, options=opts),
                    epsilon_tau=M.epsilon_tau(pos, nrm, mask, c, options=opts),
                    delta_cur=M.delta_cur(nrm, frc, mask),
                    delta_task=M.delta_task(pos, nrm, frc, mask, c, w, options=opts))
  assert vm.epsilon_f[0] > 0 and vm.epsilon_tau[0] > 0
  for name in METRICS + ("num_contacts", "force_origin_inside", "torque_origin_inside"):
    ref = getattr(vm, name)[0]
    assert np.allclose(float(getattr(eager, name)), ref, rtol=1e-6, atol=1e-7), name
    assert np.allclose(float(getattr(jitted, name)), ref, rtol=1e-6, atol=1e-7), name
    if name in standalone:
      assert np.allclose(float(standalone[name]), ref, rtol=1e-6, atol=1e-7), name


def test_gather_and_matmul_triple_selection_agree():
  # The selection applies to the triple searches (the wrap search forms no triples).
  g = random_grasps(42, 50)
  args = as_jax(g, np.float32)
  out = {}
  for mode in ("gather", "matmul"):
    options = M.HullOptions(search="chunked", select=mode)
    eps_tau = lambda p, n, m, c: M.epsilon_tau(p, n, m, c, options=options)
    out[mode] = np.asarray(jax.jit(jax.vmap(eps_tau))(args[0], args[1], args[3], args[4]))
  assert np.mean(out["matmul"] > 0) > 0.2
  np.testing.assert_allclose(out["gather"], out["matmul"], rtol=1e-6, atol=1e-9)


def _padded(g: dict) -> dict:
  """One grasp of fewer slots as a batch of one with SLOTS slots (the extra ones masked out and NaN)."""
  extra = SLOTS - len(g["mask"])
  pad = lambda x: np.concatenate([np.asarray(x, float), np.full((extra, 3), np.nan)])
  return dict(positions=pad(g["positions"]), normals=pad(g["normals"]), mask=np.r_[g["mask"], np.zeros(extra, bool)],
              center=np.asarray(g["center"], float))


def _search_test_grasps() -> dict:
  """Random grasps (masked garbage slots included) plus degenerate and symmetric ones (exact ties between triples)."""
  g = random_grasps(44, 40)
  g = {k: g[k] for k in ("positions", "normals", "mask", "center")}
  ang = np.array([0.0, 2.0944, 4.1888])
  ring = 0.05 * np.stack([np.cos(ang), np.sin(ang), np.zeros(3)], 1)
  cases = [
      _grasp([[-0.05, 0, 0], [0.05, 0, 0]], [[1.0, 0, 0], [-1.0, 0, 0]]),  # antipodal: flat torque hull, ties
      _grasp(ring, -ring),  # symmetric three-finger grasp
      _grasp(np.r_[ring, ring], np.r_[-ring, -ring]),  # every contact twice: duplicate points, exact ties
      _grasp([[-0.05, 0, 0], [0.05, 0, 0], [0, 0.05, 0]], [[1.0, 0, 0], [-1.0, 0, 0], [-1.0, 0, 0]]),
      _grasp(np.zeros((4, 3)), np.tile([[0.0, 0, 1]], (4, 1))),  # one repeated point, zero torques
      _grasp([[0.05, 0, 0]], [[-1.0, 0, 0]]),  # too few contacts
      _grasp(np.full((3, 3), 1e30), np.full((3, 3), 1e-30)),  # extremes
      _grasp(np.full((3, 3), np.nan), np.ones((3, 3))),  # non-finite active slots
  ]
  cases = [_padded(c) for c in cases]
  return {k: np.concatenate([g[k], np.stack([c[k] for c in cases])]) for k in g}


def test_chunked_search_picks_argmins_triple():
  # The search helpers themselves: the chunked scan must return exactly the value, triple and side of
  # argmin(cand), ties (duplicate points) and all-degenerate hulls (inf, t = 0) included, for block sizes that do
  # and do not divide T = 3276 (7 and 100 leave a padded last block; 4096 > T is one block).
  rng = np.random.default_rng(45)
  b, n = 24, 28
  pts = rng.normal(size=(b, n, 3)).astype(np.float32)
  pts[:8, 14:] = pts[:8, :14]  # duplicates
  pts[8:12] = np.round(pts[8:12])  # coarse lattice: many equal candidates
  pts[12:14, :, 2] = 0.0  # planar
  pts[14:16] = pts[14:16, :1] * np.linspace(-1, 1, n)[None, :, None]  # collinear: every triple degenerate
  valid = rng.random((b, n)) < 0.7
  valid[16] = False
  valid[16, :2] = True  # two points: no triple at all
  pts, valid = jnp.asarray(pts), jnp.asarray(valid)
  scale = jnp.max(jnp.linalg.norm(pts, axis=-1), axis=-1)
  for matmul in (False, True):
    cand, use_hi = jax.jit(jax.vmap(lambda p, v, s: MH._facet_candidates(p, v, s, matmul)))(pts, valid, scale)
    t = np.argmin(np.asarray(cand), axis=1)
    want = (np.take_along_axis(np.asarray(cand), t[:, None], 1)[:, 0], t,
            np.take_along_axis(np.asarray(use_hi), t[:, None], 1)[:, 0])
    assert np.any(np.isinf(want[0])) and np.all(t[np.isinf(want[0])] == 0)
    for chunk, two_pass in ((1, True), (7, False), (100, True), (100, False), (4096, False)):
      fn = jax.jit(jax.vmap(lambda p, v, s: MH._search_chunked(p, v, s, matmul, chunk, two_pass)))
      got = [np.asarray(x) for x in fn(pts, valid, scale)]
      has = np.isfinite(want[0])  # without a candidate the side is never read
      for w, x in zip(want[:2] + (want[2][has],), got[:2] + [got[2][has]]):
        np.testing.assert_array_equal(x, w, err_msg=f"matmul={matmul} chunk={chunk} two_pass={two_pass}")


def test_first_min_reductions_follow_argmin():
  rng = np.random.default_rng(46)
  v = rng.integers(0, 4, (64, 37)).astype(np.float32)  # many ties
  v[:8] = np.inf
  v[8:16, 5] = np.nan
  v[12:16, 30] = np.nan  # two NaNs: the first one wins
  v[16:24, -1] = -np.inf
  keys = 2 * np.arange(37, dtype=np.int32)[None] + rng.integers(0, 2, (64, 37), dtype=np.int32)
  t = np.argmin(v, axis=1)  # numpy and jnp agree: first NaN, else first minimum
  assert np.array_equal(t, np.asarray(jnp.argmin(jnp.asarray(v), axis=1)))
  for fn in (MH._first_min_one_pass, MH._first_min_two_pass):
    m, k = (np.asarray(x) for x in jax.jit(fn)(jnp.asarray(v), jnp.asarray(keys)))
    np.testing.assert_array_equal(m, np.take_along_axis(v, t[:, None], 1)[:, 0])
    np.testing.assert_array_equal(k, np.take_along_axis(keys, t[:, None], 1)[:, 0])


def _epsilon_value_and_grad(options: M.HullOptions | None):
  def f(pos, nrm, mask, center, mu):
    return (M.epsilon_f(nrm, mask, mu=mu, options=options)
            + 10 * M.epsilon_tau(pos, nrm, mask, center, mu=mu, options=options))

  def both(pos, nrm, mask, center, mu):
    vals = (M.epsilon_f(nrm, mask, mu=mu, options=options),
            M.epsilon_tau(pos, nrm, mask, center, mu=mu, options=options))
    return vals, jax.grad(f, argnums=(0, 1, 3, 4))(pos, nrm, mask, center, mu)

  return jax.jit(jax.vmap(both, in_axes=(0, 0, 0, 0, None)))


def test_search_layouts_and_formulations_agree():
  # Every triple layout picks the same triple as "all" (first minimum of the same values), so values and gradients
  # agree to rounding everywhere. The wrap search reaches the same nearest facet through another triple of its
  # points: the same values, and the same gradients where that facet and its points are unique. Not so for the
  # symmetric hand-built grasps (several nearest facets, each with its own one-sided gradient), nor for d/dmu at
  # mu = 0 (the m edges of a cone coincide, but move apart in different directions as mu grows).
  g = _search_test_grasps()
  random_rows = slice(0, 40)
  args = [jnp.asarray(np.asarray(g[k], np.float32)) if k != "mask" else jnp.asarray(g[k])
          for k in ("positions", "normals", "mask", "center")]
  H = M.HullOptions
  configs = {
      "all": H(select="matmul", search="all"),
      "all-gather": H(select="gather", search="all"),
      "chunked-default": H(search="chunked"),
      "matmul-100-two": H(select="matmul", search="chunked", chunk=100, reduce="two_pass"),  # 100 does not divide 3276
      "gather-100-one": H(select="gather", search="chunked", chunk=100, reduce="one_pass"),
      "gather-5000-two": H(select="gather", search="chunked", chunk=5000, reduce="two_pass"),  # more than T: one block
      "default": None,
      "wrap": H(search="wrap"),
      "wrap-100-one": H(search="wrap", reduce="one_pass", wrap_chunk=100),  # 100 does not divide C(28, 2) = 378
      "wrap-100-two": H(search="wrap", reduce="two_pass", wrap_chunk=100),
  }
  out, wrap, fns = {}, {}, {}
  for mu in (1.0, 0.0):  # mu = 0: the force primitives are the normals, flat and degenerate hulls
    for label, options in configs.items():
      resolved = M.resolve_options(options)
      wrap[label] = resolved.search == "wrap"
      # One program per distinct resolved option set (built from the first label's options, None for "default"),
      # for both values of mu (a traced argument).
      if resolved not in fns:
        fns[resolved] = _epsilon_value_and_grad(options)
      (ef, et), grads = fns[resolved](*args, jnp.float32(mu))
      out[label, mu] = [np.asarray(x) for x in (ef, et, *grads)]
    ref = out["all", mu]
    assert np.mean(ref[0] > 0) > 0.3 and np.mean(ref[1] > 0) > 0.3 if mu else np.any(ref[0] == 0)
    for label in configs:
      got = out[label, mu]
      for q, (x, r) in enumerate(zip(got, ref)):
        assert np.all(np.isfinite(x)), (label, mu, q)
        tol = dict(rtol=1e-6, atol=1e-7) if q < 2 else dict(rtol=1e-5, atol=1e-6)
        if q >= 2 and wrap[label]:
          if q == 5 and mu == 0:
            continue
          x, r = x[random_rows], r[random_rows]
        np.testing.assert_allclose(x, r, **tol, err_msg=f"{label} mu={mu} output {q}")
      np.testing.assert_array_equal(got[0] > 0, ref[0] > 0)
      np.testing.assert_array_equal(got[1] > 0, ref[1] > 0)
  assert wrap["wrap"] and not wrap["chunked-default"]
  assert len(fns) == len(configs) - 1  # "default" is one of the others, resolved for this backend


def _hull_test_points(seed: int, batch: int, num: int = 28) -> tuple[np.ndarray, np.ndarray]:
  """Point sets for the hull search alone, (batch, num, 3) and a validity mask: points in a ball plus friction-cone
  edges (so many points are not hull vertices), sets shifted until the origin is near a facet or outside, flat slabs,
  lattices (coplanar points, duplicates, exact ties), planar and collinear sets."""
  rng = np.random.default_rng(seed)
  kind = np.arange(batch) % 8
  ball = rng.normal(size=(batch, num, 3))
  ball *= rng.uniform(0, 1, (batch, num, 1)) ** (1 / 3) / np.linalg.norm(ball, axis=-1, keepdims=True)
  edges = M.friction_cone_edges(rng.normal(size=(batch * num // 4, 3)), mu=0.8)
  cones = np.asarray(edges, np.float64).reshape(batch, num, 3)
  pts = np.where((kind % 2 == 0)[:, None, None], ball, cones)
  take = rng.random((batch, num)) < 0.5
  pts = np.where(take[..., None] & (kind >= 4)[:, None, None], 0.5 * ball, pts)  # cone edges plus interior points
  shift = rng.normal(size=(batch, 1, 3))
  shift *= rng.uniform(0.2, 1.5, (batch, 1, 1)) / np.linalg.norm(shift, axis=-1, keepdims=True)
  pts = pts + np.where((kind % 4 == 1)[:, None, None], shift, 0)  # origin near a facet or outside
  pts[kind == 2] *= np.array([1, 1, 1e-3])  # thin slab
  pts[kind == 3] = np.round(3 * pts[kind == 3]) / 3  # lattice
  pts[kind == 6, :, 2] = 0.1  # planar, off the origin
  line = rng.normal(size=(batch, 1, 3))
  pts[kind == 7] = (line * rng.normal(size=(batch, num, 1)) + 0.3 * rng.normal(size=(batch, 1, 3)))[kind == 7]
  valid = rng.random((batch, num)) < 0.85
  valid[:, :4] = True
  return pts, valid


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_wrap_search_agrees_with_triple_search(dtype):
  pts, valid = _hull_test_points(47, 800)
  kind = np.arange(len(pts)) % 8
  with jax.enable_x64(dtype == np.float64):
    x = jnp.asarray(pts.astype(dtype))
    searches = {"chunked": MH._HullSearch(True, 64, True), "wrap": MH._HullSearch(True, 0, True, True),
                "wrap-blocks-one-pass": MH._HullSearch(False, 100, False, True)}
    out = {name: [np.asarray(v) for v in jax.jit(jax.vmap(
        lambda p, v, s=s: MH._hull_margin(p, v, s)))(x, jnp.asarray(valid))] for name, s in searches.items()}
  pts = pts.astype(dtype).astype(np.float64)
  scale = np.max(np.where(valid, np.linalg.norm(pts, axis=-1), 0), axis=1)
  ref = np.array([qhull_epsilon(p[v]) for p, v in zip(pts, valid)])
  eps = np.finfo(dtype).eps
  m_tri, in_tri = out["chunked"]
  for name in ("wrap", "wrap-blocks-one-pass"):
    m, inside = out[name]
    np.testing.assert_array_equal(inside, in_tri, err_msg=name)
    # Same nearest facet where the origin is inside; where it is not, both are <= 0 up to rounding.
    np.testing.assert_allclose(m[in_tri], m_tri[in_tri], rtol=0, atol=16 * eps * scale.max(), err_msg=name)
    assert np.all(m[~inside] <= MC._INSIDE_ULPS * eps * scale[~inside]), name
    np.testing.assert_allclose(m[ref > 0], ref[ref > 0], rtol=0, atol=16 * eps * scale.max(), err_msg=name)
  # Both branches, and every kind of set, occur.
  assert 0.2 < np.mean(in_tri) < 0.8
  assert np.any(in_tri[kind == 1]) and np.any(~in_tri[kind == 1]) and np.any(in_tri[kind >= 4])
  assert not np.any(in_tri[kind >= 6])


def test_wrap_search_blocks_find_the_minimum():
  # The blocked wrap search returns the value and pair of argmin over all pairs' candidates (+inf and pair 0 when no
  # pair has a candidate), for block sizes that do and do not divide the C(10, 2) = 45 pairs, with both reductions.
  pts, valid = _hull_test_points(48, 64, num=10)
  pts[:8, 5:] = pts[:8, :5]  # duplicates: exact ties
  valid[8] = False
  valid[8, :2] = True  # two points: no candidate
  pts, valid = jnp.asarray(pts, jnp.float32), jnp.asarray(valid)
  scale = jnp.max(jnp.linalg.norm(pts, axis=-1), axis=-1)

  def all_pairs(p, v, s):
    g = MH._centroid(p, v)
    n_pairs = len(MH._pairs(10)[0])
    pa, pb = MH._pair_points(p.T, n_pairs)
    va, vb = MH._pair_points(v, n_pairs)
    return MH._wrap_candidates(p.T, g, pa, pb, va & vb, s)

  cand = np.asarray(jax.jit(jax.vmap(all_pairs))(pts, valid, scale))
  t = np.argmin(cand, axis=1)
  want = (np.take_along_axis(cand, t[:, None], 1)[:, 0], t)
  assert np.any(np.isinf(want[0])) and np.all(t[np.isinf(want[0])] == 0)
  for chunk, two_pass in ((7, False), (7, True), (20, True), (45, False), (100, True)):
    fn = jax.jit(jax.vmap(lambda p, v, s: MH._search_wrap(p, v, MH._centroid(p, v), s, chunk, two_pass)))
    best, pair = (np.asarray(x) for x in fn(pts, valid, scale))
    # The same value (to rounding: the compiler fuses each block on its own) and a pair attaining it (each facet is
    # found through each of its edges, so the minimum is rarely unique).
    label = f"chunk={chunk} two_pass={two_pass}"
    np.testing.assert_allclose(best, want[0], rtol=1e-6, atol=1e-6, err_msg=label)
    np.testing.assert_allclose(np.take_along_axis(cand, pair[:, None], 1)[:, 0], want[0], rtol=1e-6, atol=1e-6,
                               err_msg=label)
    assert np.all(pair[np.isinf(want[0])] == 0), label


def test_pairs_cover_every_pair_once():
  for n in (3, 4, 7, 10, 28, 29):
    i, j = MH._pairs(n)
    assert sorted(map(tuple, np.sort(np.stack([i, j], 1), 1).tolist())) == list(itertools.combinations(range(n), 2))
    x = np.arange(n, dtype=np.float32)[None] * np.ones((3, 1), np.float32)
    pa, pb = (np.asarray(y) for y in MH._pair_points(jnp.asarray(x), len(i) + 2))
    np.testing.assert_array_equal(pa[:, :len(i)], x[:, i])
    np.testing.assert_array_equal(pb[:, :len(i)], x[:, j])
    assert np.all(pa[:, len(i):] == x[:, :1]) and np.all(pb[:, len(i):] == x[:, :1])


@pytest.mark.parametrize("field,value,allowed", [
    ("search", "bogus", "('auto', 'all', 'chunked', 'wrap')"),
    ("search", None, "('auto', 'all', 'chunked', 'wrap')"),
    ("select", "bogus", "('auto', 'gather', 'matmul')"),
    ("reduce", "bogus", "('auto', 'one_pass', 'two_pass')"),
    ("pinv", "lu", "('auto', 'svd', 'qr')"),
    ("chunk", 0, "a positive int or None"),
    ("chunk", 2.5, "a positive int or None"),
    ("chunk", True, "a positive int or None"),
    ("wrap_chunk", -3, "a positive int or None"),
    ("wrap_chunk", "all", "a positive int or None"),
])
def test_hull_options_reject_bad_values(field, value, allowed):
  with pytest.raises(ValueError, match=re.escape(f"HullOptions.{field} must be ") + ".*" + re.escape(allowed)):
    M.HullOptions(**{field: value})
  # The error comes before any tracing, whichever function the options were meant for.
  with pytest.raises(ValueError, match=f"HullOptions.{field}"):
    M.HullOptions(search="chunked").replace(**{field: value})


def test_hull_options_are_keyword_only_frozen_and_checked_as_arguments():
  with pytest.raises(TypeError):
    M.HullOptions("wrap")  # the fields are keyword-only
  o = M.HullOptions(search="chunked", chunk=np.int64(128))
  assert o.chunk == 128 and type(o.chunk) is int
  with pytest.raises(dataclasses.FrozenInstanceError):
    o.chunk = 64
  assert M.HullOptions() == M.HullOptions(search="auto", select="auto", chunk=None, wrap_chunk=None, reduce="auto",
                                          pinv="auto")
  n, m = jnp.ones((3, 3)), jnp.ones(3, bool)
  with pytest.raises(TypeError, match="options must be a HullOptions or None"):
    M.epsilon_f(n, m, options="wrap")
  with pytest.raises(TypeError, match="options must be a HullOptions or None"):
    M.resolve_options({"search": "wrap"})


def test_resolve_options_tables():
  cpu = M.HullOptions(search="wrap", select="matmul", chunk=64, wrap_chunk=None, reduce="two_pass", pinv="svd")
  other = M.HullOptions(search="wrap", select="gather", chunk=256, wrap_chunk=None, reduce="one_pass", pinv="qr")
  assert M.resolve_options(None, "cpu") == M.resolve_options(M.HullOptions(), backend="cpu") == cpu
  for backend in ("gpu", "tpu"):
    assert M.resolve_options(None, backend) == other
  assert M.resolve_options() == M.resolve_options(None, jax.default_backend())
  # Explicit values stay; resolving is idempotent on every backend.
  explicit = M.HullOptions(search="chunked", select="gather", chunk=100, wrap_chunk=7, reduce="one_pass", pinv="qr")
  for backend in ("cpu", "gpu"):
    assert M.resolve_options(explicit, backend) == explicit
    for o in (cpu, other, M.resolve_options(M.HullOptions(search="all"), backend)):
      assert M.resolve_options(o, "cpu") == M.resolve_options(o, "gpu") == o
  assert M.resolve_options(M.HullOptions(pinv="qr"), "cpu") == cpu.replace(pinv="qr")
  # The internal search of the resolved options: chunk 0 for the all-at-once search and for the wrap search's one
  # block of all pairs.
  assert MH._hull_search(M.HullOptions(search="all", chunk=5)).chunk == 0
  s = MH._hull_search(M.HullOptions(search="wrap"))
  assert s.wrap and s.chunk == 0
  assert MH._hull_search(M.HullOptions(search="wrap", wrap_chunk=126)).chunk == 126
  assert MH._hull_search(M.HullOptions(search="chunked", chunk=32)) == MH._HullSearch(
      M.resolve_options().select == "matmul", 32, M.resolve_options().reduce == "two_pass", False,
      M.resolve_options().pinv)


def test_default_options_equal_what_auto_resolves_to_here():
  # None, HullOptions() and the explicit options that "auto" resolves to on this backend compile the same program:
  # the same numbers, bit for bit.
  g = random_grasps(50, 16)
  explicit = M.resolve_options()
  assert "auto" not in dataclasses.astuple(explicit)
  q_none, q_explicit = quality(g, search=None), quality(g, search=explicit)
  for name in METRICS + ("force_origin_inside", "torque_origin_inside"):
    np.testing.assert_array_equal(getattr(q_explicit, name), getattr(q_none, name), err_msg=name)
  assert np.mean(q_none.epsilon_f > 0) > 0.2 and np.mean(q_none.epsilon_tau > 0) > 0.2
  # Eager calls of one grasp, with None, HullOptions() and the resolved options.
  _, nrm, _, mask, _, _ = as_jax(_standardize(g)[0], np.float32)
  b = int(np.argmax(q_none.epsilon_f > 0))
  values = [M.epsilon_f(nrm[b], mask[b], options=o) for o in (None, M.HullOptions(), explicit)]
  assert values[0] > 0 and values[0] == values[1] == values[2]


def test_options_are_hashable_static_jit_arguments():
  a = M.HullOptions(search="chunked", chunk=128)
  assert hash(a) == hash(M.HullOptions(search="chunked", chunk=128)) and a == M.HullOptions(search="chunked", chunk=128)
  assert len({a, M.HullOptions(search="chunked", chunk=128), M.HullOptions(search="wrap"), M.HullOptions()}) == 3
  traces = []

  def eps(n, m, options):
    traces.append(options)
    return M.epsilon_f(n, m, options=options)

  fn = jax.jit(jax.vmap(eps, in_axes=(0, 0, None)), static_argnums=2)
  g = random_grasps(51, 16)
  n, m = jnp.asarray(g["normals"], jnp.float32), jnp.asarray(g["mask"])
  x = np.asarray(fn(n, m, a))
  y = np.asarray(fn(n, m, M.HullOptions(search="chunked", chunk=128)))  # an equal value: no new trace
  z = np.asarray(fn(n, m, M.HullOptions(search="wrap")))
  assert traces == [a, M.HullOptions(search="wrap")]
  np.testing.assert_array_equal(x, y)
  assert np.mean(x > 0) > 0.2
  np.testing.assert_allclose(z, x, rtol=1e-6, atol=1e-7)  # the two searches agree to rounding


def test_grasp_quality_is_a_typed_pytree():
  g, _ = _standardize(random_grasps(43, 3))
  q = _quality_fn()(*as_jax(g, np.float32), 1.0)
  assert isinstance(q, M.GraspQuality)
  assert len(jax.tree_util.tree_leaves(q)) == 9
  assert q.epsilon_f.shape == (16,) and q.num_contacts.dtype == jnp.int32 and q.finite_input.dtype == jnp.bool_
  r = q.replace(delta_task=jnp.zeros(16))
  assert isinstance(r, M.GraspQuality) and np.all(np.asarray(r.delta_task) == 0)
  assert np.array_equal(np.asarray(r.epsilon_f), np.asarray(q.epsilon_f))


def test_input_validation():
  n = jnp.ones((3, 3))
  with pytest.raises(ValueError, match="normals"):
    M.epsilon_f(jnp.ones((3, 2)), jnp.ones(3, bool))
  with pytest.raises(ValueError, match="mask"):
    M.epsilon_f(n, jnp.ones(4, bool))
  with pytest.raises(ValueError, match="num_edges"):
    M.epsilon_f(n, jnp.ones(3, bool), num_edges=0)
  with pytest.raises(ValueError, match="positions"):
    M.epsilon_tau(jnp.ones((2, 3)), n, jnp.ones(3, bool), jnp.zeros(3))
  with pytest.raises(ValueError, match="center"):
    M.epsilon_tau(n, n, jnp.ones(3, bool), jnp.zeros(2))
  with pytest.raises(ValueError, match="task_wrenches"):
    M.delta_task(n, n, n, jnp.ones(3, bool), jnp.zeros(3), jnp.zeros((1, 3)))
  with pytest.raises(ValueError, match="mu"):
    M.delta_cur(n, n, jnp.ones(3, bool), mu=jnp.ones(2))


def test_hull_primitive_count():
  assert M.hull_primitive_count(7, 4) == {"points": 28, "triples": 3276, "flops_per_hull": 3 * 28 * 3276,
                                          "pairs": 378}
  assert M.hull_primitive_count(7, 4)["pairs"] == len(MH._pairs(28)[0])


def test_docstring_examples_run():
  # The package's modules: the examples sit with the functions (metrics.quality, metrics._core, ...).
  import importlib
  import pkgutil

  attempted = failed = 0
  for mod in pkgutil.iter_modules(M.__path__):
    result = doctest.testmod(importlib.import_module(f"{M.__name__}.{mod.name}"), optionflags=doctest.ELLIPSIS)
    attempted, failed = attempted + result.attempted, failed + result.failed
  assert attempted >= 8 and failed == 0


def test_docs_examples_run():
  doc = ROOT / "docs" / "metrics.md"
  if not doc.exists():
    pytest.skip("docs/metrics.md not present")
  blocks = re.findall(r"```python\n(.*?)```", doc.read_text(), flags=re.S)
  assert len(blocks) >= 5
  namespace: dict = {}
  for block in blocks:
    exec(compile(block, str(doc), "exec"), namespace)  # noqa: S102 - the project's own documentation
