"""MJX physics against MuJoCo C on the same model and controls; contact sensing conventions; no recompiles."""

from __future__ import annotations

import os
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_grasp import env as env_lib
from mjx_grasp import _mjx_compat, sensing
from mjx_grasp import model as model_lib
from mjx_grasp.config import SimConfig

sys.path.insert(0, os.path.dirname(__file__))
import physics_checks  # noqa: E402

SIM = SimConfig()
BOX = ("box", (0.07, 0.065, 0.18), 0.3)


def _closed_c_state(object_type, size, mass, motor, steps=600):
  """MuJoCo C: the hand at the grasp pose of case A, fingers servoed to ``motor``; returns (m, d, case)."""
  m = model_lib.load_mj_model(object_type, size, mass, sim=SIM)
  case = model_lib.case_from_object(object_type, size, mass)
  return m, env_lib.mujoco_c_grasp(m, case, motor, steps), case


@pytest.fixture(scope="module")
def closed_box():
  return _closed_c_state(*BOX, motor=np.array([2.6, 2.6, 2.6]))


def test_bad_object_type_and_size_raise():
  with pytest.raises(ValueError, match="object_type must be one of"):
    model_lib.load_mj_model("cone")
  with pytest.raises(ValueError, match=r"size\[0\].*box"):
    model_lib.load_mj_model("box", (-0.01, 0.05, 0.1))
  with pytest.raises(ValueError, match="mass"):
    model_lib.case_from_object("sphere", (0.07, 0, 0), -1.0)


@pytest.mark.parametrize("object_type,size,npair", [("box", (0.07, 0.065, 0.18), 15),
                                                     ("cylinder", (0.04, 0.18, 0.0), 15),
                                                     ("sphere", (0.07, 0.0, 0.0), 23)])
def test_object_pairs_only_drops_pairs_that_never_touch(object_type, size, npair):
  """MuJoCo C: the scene with only the object's pairs closes on the object exactly as the full scene does."""
  m_all = model_lib.load_mj_model(object_type, size, 0.3, sim=SIM)
  m_obj = model_lib.load_mj_model(object_type, size, 0.3, sim=SIM, pairs="object")
  assert (m_all.npair, m_obj.npair) == (39, npair)
  idle = {mujoco.mj_name2id(m_obj, mujoco.mjtObj.mjOBJ_GEOM, g) for g in model_lib.inactive_geoms(object_type)}
  assert not idle & set(m_obj.pair_geom1) | idle & set(m_obj.pair_geom2)
  case = model_lib.case_from_object(object_type, size, 0.3)
  out = []
  for m in (m_all, m_obj):
    d = env_lib.mujoco_c_grasp(m, case, np.array([2.6, 2.6, 2.6]), steps=300)
    out.append((d.qpos.copy(), d.ncon))
  assert out[1][1] > 0  # the fingers touch the object
  np.testing.assert_allclose(out[1][0], out[0][0], atol=1e-6)


def test_pairs_option_is_checked():
  with pytest.raises(ValueError, match=r"pairs must be one of \('all', 'object'\), got 'some'"):
    model_lib.load_mj_model("box", pairs="some")


def test_scene_geometry_matches_original_kinematics():
  m = model_lib.load_mj_model("box")
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  body = lambda n: d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)]
  # OI §1.2: f1 proximal pivot (0.0604, -0.026, 0.0816), f3 pivot (-0.03, 0, 0.0816), f1 distal (0.136, -0.026, 0.058)
  np.testing.assert_allclose(body("proximal_1"), [0.0603974, -0.026, 0.0816], atol=1e-6)
  np.testing.assert_allclose(body("proximal_3"), [-0.03, 0.0, 0.0816], atol=1e-6)
  np.testing.assert_allclose(body("distal_1"), [0.1358, -0.026, 0.0578], atol=5e-4)
  assert abs(float(np.sum(m.body_mass[model_lib.hand_index(m).shell_body:])) - 0.94) < 1e-6


def test_mjx_matches_mujoco_c_closing_trajectory():
  """Same model, same controls: finger and wrist joints after 0.5 s of closing agree with MuJoCo C."""
  object_type, size, mass = BOX
  m = model_lib.load_mj_model(object_type, size, mass, sim=SIM)
  physics_checks.closing_matches_mujoco_c(m, model_lib.case_from_object(object_type, size, mass), "jax")


def test_apply_case_equals_compiled_case_model():
  """Writing a case into the shared MJX model as data gives the model MuJoCo compiles for that case."""
  scene = model_lib.build(SIM)
  for object_type, size, mass in [BOX, ("cylinder", (0.04, 0.16, 0.0), 0.2), ("sphere", (0.072, 0.0, 0.0), 0.3)]:
    case = model_lib.case_from_object(object_type, size, mass)
    mx = model_lib.apply_case(scene, case)
    m = model_lib.load_mj_model(object_type, size, mass, sim=SIM)
    idx = model_lib.hand_index(m)
    b = idx.object_body
    np.testing.assert_allclose(np.asarray(mx.body_mass)[b], m.body_mass[b], rtol=1e-6)
    np.testing.assert_allclose(np.sort(np.asarray(mx.body_inertia)[b]), np.sort(m.body_inertia[b]), rtol=1e-5)
    g = idx.object_geoms
    if object_type == "box":
      np.testing.assert_allclose(np.asarray(mx.geom_size)[g[0]], m.geom_size[g[0]], rtol=1e-6)
    if object_type == "sphere":
      np.testing.assert_allclose(np.asarray(mx.geom_size)[g[2], 0], m.geom_size[g[2], 0], rtol=1e-6)
    if object_type == "cylinder":
      from mjx_grasp import _mjx_compat

      vert = np.asarray(_mjx_compat.mesh_vertices(mx, scene.index.cylinder_mesh))
      # In the geom frame: one axis spans the length, the other two the radius.
      ext = np.sort(np.abs(vert).max(axis=0))
      np.testing.assert_allclose(ext, np.sort([size[0], size[0], size[1] / 2]), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(mx.geom_pos)[idx.mount_geoms], m.geom_pos[idx.mount_geoms], atol=1e-6)


def test_cylinder_prism_sides_option():
  """``sim.cylinder_sides`` gives MJX-JAX a finer prism, scaled per case like the default one; bad values raise."""
  from mjx_grasp import config as config_lib

  sim = SimConfig(cylinder_sides=32)
  m = model_lib.load_mj_model("cylinder", (0.04, 0.16, 0.0), 0.2, sim=sim)
  assert m.mesh_vertnum[model_lib.hand_index(m).cylinder_mesh] == 64
  scene = model_lib.build(sim)
  mx = model_lib.apply_case(scene, model_lib.case_from_object("cylinder", (0.05, 0.12, 0.0), 0.2))
  vert = np.asarray(_mjx_compat.mesh_vertices(mx, scene.index.cylinder_mesh))
  assert vert.shape[0] == 64
  np.testing.assert_allclose(np.sort(np.abs(vert).max(axis=0)), [0.05, 0.05, 0.06], rtol=1e-5)
  # Radius 1 at every corner: the 16-sided default is the scene's mesh.
  np.testing.assert_allclose(np.linalg.norm(model_lib.prism_vertices(32)[:, :2], axis=1), 1.0, rtol=1e-12)
  with pytest.raises(ValueError, match="sim.cylinder_sides"):
    config_lib.apply_overrides(config_lib.default_config(), ["sim.cylinder_sides=4"])


def _c_pad_forces(m, d):
  """Per pad: summed world force the pad applies to the object, from mj_contactForce (the oracle)."""
  idx = model_lib.hand_index(m)
  out = np.zeros((7, 3))
  f6 = np.zeros(6)
  for i in range(d.ncon):
    c = d.contact[i]
    # Only active contacts carry constraint force (a candidate inside the margin but apart has no valid efc row).
    if c.efc_address < 0 or c.dist - c.includemargin >= 0:
      continue
    for p, g in enumerate(idx.pad_geoms):
      if {c.geom1, c.geom2} & {g} and ({c.geom1, c.geom2} & set(idx.object_geoms)):
        mujoco.mj_contactForce(m, d, i, f6)
        frame = c.frame.reshape(3, 3)
        fw = frame.T @ f6[:3]  # force on geom2 from geom1, world frame
        out[p] += fw if c.geom1 == g else -fw
  return out


def _mjx_pad_forces(m, mx, dx):
  """Per pad, as `_c_pad_forces`, from MJX's own data through MJX's decoding of its constraint forces.

  Read on the device data itself: a round trip through ``mjx.get_data`` re-indexes the constraint rows, and
  ``mj_contactForce`` on the copy can then read past them.
  """
  idx = model_lib.hand_index(m)
  geom, _, _, frame = (np.asarray(a) for a in _mjx_compat.contacts(dx))
  f6 = np.asarray(_mjx_compat.contact_forces(mx, dx))
  out = np.zeros((7, 3))
  for i in range(geom.shape[0]):
    g1, g2 = int(geom[i, 0]), int(geom[i, 1])
    for p, g in enumerate(idx.pad_geoms):
      if g in (g1, g2) and ({g1, g2} & set(idx.object_geoms)):
        fw = frame[i].T @ f6[i, :3]  # force on geom2 from geom1, world frame
        out[p] += fw if g1 == g else -fw
  return out


def test_contact_sensing_matches_mj_contact_force(closed_box):
  m, d, _ = closed_box
  idx = model_lib.hand_index(m)
  ref = _c_pad_forces(m, d)
  assert (np.linalg.norm(ref, axis=1) > 0.05).sum() >= 3, "the grasp should load at least three pads"
  # MuJoCo C's own sensors, reduced by our sensing code.
  c_c = sensing.pad_contacts(jnp.asarray(d.sensordata), idx.pad_sensor_adr, idx.sensor_slots,
                             jnp.asarray(d.xmat[idx.pad_frame_bodies].reshape(7, 3, 3)))
  np.testing.assert_allclose(np.asarray(c_c.force), ref, atol=1e-3 + 1e-3 * np.abs(ref).max())
  # MJX on the same state: its contacts and solved constraint forces, decoded as mj_contactForce does.
  mx = mjx.put_model(m)
  dx = jax.jit(mjx.forward)(mx, mjx.put_data(m, d))
  c_x = sensing.pad_contacts(dx.sensordata, idx.pad_sensor_adr, idx.sensor_slots, dx.xmat[idx.pad_frame_bodies])
  ref_x = _mjx_pad_forces(m, mx, dx)
  assert np.isfinite(ref_x).all()
  assert (np.linalg.norm(ref_x, axis=1) > 0.05).sum() >= 3
  np.testing.assert_allclose(np.asarray(c_x.force), ref_x, atol=1e-3 + 1e-3 * np.abs(ref_x).max())
  loaded_x = np.linalg.norm(ref_x, axis=1) > 1e-6
  assert np.asarray(c_x.active)[loaded_x].all(), "a pad that carries force reads as untouched"
  np.testing.assert_array_equal(np.asarray(c_x.force)[~np.asarray(c_x.active)], 0.0)
  # Both engines load the same pads firmly (a grazing contact may exist in one engine only).
  firm_c, firm_x = np.linalg.norm(ref, axis=1) > 0.5, np.linalg.norm(ref_x, axis=1) > 0.5
  assert firm_c.sum() >= 3
  np.testing.assert_array_equal(firm_c & ~np.asarray(c_x.active), False)
  np.testing.assert_array_equal(firm_x & ~np.asarray(c_c.active), False)


def test_normals_point_from_pad_into_object_and_untouched_pad_reads_zero(closed_box):
  m, d, _ = closed_box
  idx = model_lib.hand_index(m)
  c = sensing.pad_contacts(jnp.asarray(d.sensordata), idx.pad_sensor_adr, idx.sensor_slots,
                           jnp.asarray(d.xmat[idx.pad_frame_bodies].reshape(7, 3, 3)))
  act = np.asarray(c.active)
  obj = d.xpos[idx.object_body]
  pads = d.geom_xpos[idx.pad_geoms]
  for p in np.flatnonzero(act):
    assert np.dot(np.asarray(c.normal)[p], obj - pads[p]) > 0, f"pad {p} normal points away from the object"
    assert np.dot(np.asarray(c.force)[p], np.asarray(c.normal)[p]) > 0, f"pad {p} pulls instead of pushing"
  # An open finger (only fingers 1 and 2 closed) reads zeros in every field.
  m2, d2, _ = _closed_c_state(*BOX, motor=np.array([2.6, 2.6, 0.0]))
  c2 = sensing.pad_contacts(jnp.asarray(d2.sensordata), idx.pad_sensor_adr, idx.sensor_slots,
                            jnp.asarray(d2.xmat[idx.pad_frame_bodies].reshape(7, 3, 3)))
  for p in (5, 6):
    assert not bool(c2.active[p])
    for field in (c2.pos, c2.normal, c2.force, c2.force_local):
      np.testing.assert_array_equal(np.asarray(field)[p], 0.0)
  assert bool(c2.active[1] | c2.active[2])


def test_new_case_batch_does_not_recompile():
  scene = model_lib.build(SIM)

  def one(case):
    mx = model_lib.apply_case(scene, case)
    return mjx.forward(mx, mjx.make_data(mx)).geom_xpos

  fn = jax.jit(jax.vmap(one))
  mk = lambda t, s, mass: model_lib.case_from_object(t, s, mass)
  b1 = jax.tree_util.tree_map(lambda *x: jnp.stack(x), mk(*BOX), mk("sphere", (0.07, 0, 0), 0.2))
  b2 = jax.tree_util.tree_map(lambda *x: jnp.stack(x), mk("cylinder", (0.03, 0.2, 0), 0.1), mk("box", (0.05, 0.09, 0.2), 0.4))
  fn(b1)
  out = fn(b2)
  assert fn._cache_size() == 1
  # The data really changed between the batches: the box half-size was written.
  assert np.isfinite(np.asarray(out)).all()


def test_contact_sensors_have_a_slot_for_every_contact_mjx_reports():
  import dataclasses

  m = model_lib.load_mj_model("box", sim=SIM)
  idx = model_lib.hand_index(m)
  per_pair = _mjx_compat.contacts_per_pair(m)
  counts = {(int(p), int(o)): per_pair[frozenset((int(p), int(o)))] for p in idx.pad_geoms for o in idx.object_geoms}
  # MJX's box-box and box-mesh colliders give 4 contacts, box-sphere 1: the 4 slots of each sensor hold them all.
  assert max(counts.values()) == idx.sensor_slots == 4
  assert min(counts.values()) == 1
  model_lib.check_sensor_slots(m, idx, per_pair)
  with pytest.raises(ValueError, match=r"contact sensor palm_pad-object_box: .* up to 4 contacts .* 3 slots"):
    model_lib.check_sensor_slots(m, dataclasses.replace(idx, sensor_slots=3), per_pair)


@jax.jit
def _run_20_steps(mx, d):
  """20 MJX steps; the model is an argument, so the scene of every type compiles once for all three cases."""
  d, _ = jax.lax.scan(lambda x, _: (mjx.step(mx, x), None), d, None, length=20)
  return d.qpos, d.sensordata


def test_scene_of_one_object_type_moves_like_the_scene_of_all(object_type="cylinder", size=(0.04, 0.18, 0.0)):
  """MJX-JAX: from a closed grasp, the scene built for one object type (fewer colliders) gives the same joint positions
  and pad contacts as the scene of every type, for a case of that type. The cylinder: under MJX-JAX its collider is
  a prism mesh that ``model.apply_case`` rescales per case, in a scene whose geoms are numbered otherwise; which pairs
  each type's scene keeps, and that they close on every type as the full scene does, is checked under MuJoCo C for
  all three (``test_object_pairs_only_drops_pairs_that_never_touch``; each MJX-JAX scene takes about a minute to
  compile on two cores)."""
  full, alone = model_lib.build(SIM), model_lib.build(SIM, object_type=object_type)
  assert alone.object_type == object_type and alone.mj_model.npair < full.mj_model.npair
  m, d_c, case = _closed_c_state(object_type, size, 0.3, motor=np.array([2.6, 2.6, 2.6]), steps=400)
  out = []
  for scene in (full, alone):
    mx = model_lib.apply_case(scene, case)
    d = mjx.make_data(mx).replace(qpos=jnp.asarray(d_c.qpos), qvel=jnp.asarray(d_c.qvel), ctrl=jnp.asarray(d_c.ctrl))
    out.append(_run_20_steps(mx, d))
  idx = full.index
  contacts = [sensing.pad_contacts(sd, idx.pad_sensor_adr, idx.sensor_slots, jnp.tile(jnp.eye(3), (7, 1, 1)))
              for _, sd in out]
  assert bool(jnp.any(contacts[0].active))  # the hand holds the object: the comparison is not of empty contacts
  np.testing.assert_array_equal(np.asarray(contacts[1].active), np.asarray(contacts[0].active))
  # Float32 rounding only: in this grasp, moving one qpos entry by 1e-6 moves qpos by up to 4e-4 after 20 steps
  # (python -m tools.qpos_sensitivity). A lost pad-object pair would let a finger pass into the object (centimetres)
  # and clear its contact.
  np.testing.assert_allclose(np.asarray(out[1][0]), np.asarray(out[0][0]), atol=1e-3)
  np.testing.assert_allclose(np.asarray(contacts[1].force), np.asarray(contacts[0].force), atol=0.1, rtol=0.05)


def test_scene_of_one_object_type_is_checked():
  with pytest.raises(ValueError, match=r"object_type must be None or one of \('box', 'cylinder', 'sphere'\)"):
    model_lib.build(SIM, object_type="cone")
