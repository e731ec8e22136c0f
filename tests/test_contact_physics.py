"""Contact physics (SimConfig -> MuJoCo model), its refusals, the end reasons and the in-hand slip of an episode."""

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_grasp import config as config_lib
from mjx_grasp import model as model_lib
from mjx_grasp import stages
from mjx_grasp.config import EnvConfig, SimConfig
from mjx_grasp.types import END_REASONS, Stage


def test_contact_options_are_written_into_the_model():
  sim = SimConfig(cone="elliptic", impratio=7.5, noslip_iterations=3, solref=(0.01, 0.8),
                  solimp=(0.85, 0.97, 0.002, 0.4, 3.0))
  m = model_lib.load_mj_model("sphere", sim=sim)
  assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
  assert m.opt.impratio == pytest.approx(7.5)
  assert m.opt.noslip_iterations == 3
  # Every contact is a pair, and every pair carries the configured solref / solimp.
  assert m.npair > 0
  np.testing.assert_allclose(m.pair_solref, np.tile([0.01, 0.8], (m.npair, 1)))
  np.testing.assert_allclose(m.pair_solimp, np.tile([0.85, 0.97, 0.002, 0.4, 3.0], (m.npair, 1)))


def test_no_dead_geom_solref_in_the_scene():
  # Pairs ignore the geoms' solref; the scene's geom default must not pretend otherwise.
  assert "solref" not in model_lib.scene_xml().split("<pair")[0]


def test_the_defaults_hold_friction_hard_on_every_implementation():
  sim = SimConfig()
  m = model_lib.load_mj_model("box", sim=sim)
  # MJX-JAX has no noslip solver: the default is an elliptic cone with a large impratio instead.
  assert (sim.cone, sim.noslip_iterations) == ("elliptic", 0)
  assert m.opt.impratio >= 10
  assert m.opt.iterations >= 10 and m.opt.ls_iterations >= 20


def test_overrides_parse_and_validate_contact_fields():
  cfg = config_lib.apply_overrides(config_lib.Config(), [
      "sim.impl=warp", "sim.noslip_iterations=10", "sim.impratio=2", "sim.solref=(0.005,1)",
      "sim.solimp=(0.9,0.95,0.001,0.5,2)"])
  assert cfg.sim.noslip_iterations == 10 and cfg.sim.impratio == 2.0
  assert cfg.sim.solref == (0.005, 1.0) and cfg.sim.solimp == (0.9, 0.95, 0.001, 0.5, 2.0)
  back = config_lib.from_json(config_lib.to_json(cfg))
  assert back == cfg


@pytest.mark.parametrize("overrides, field", [
    (["sim.impl=jax", "sim.noslip_iterations=10"], "sim.noslip_iterations"),
    (["sim.noslip_iterations=-1"], "sim.noslip_iterations"),
    (["sim.impratio=0"], "sim.impratio"),
    (["sim.solref=(0,1)"], "sim.solref"),
    (["sim.solref=(0.02)"], "sim.solref"),
    (["sim.solref=(0.02,abc)"], "sim.solref"),
    (["sim.solimp=(0.9,0.95)"], "sim.solimp"),
    (["sim.solimp=(0.99,0.9,0.001,0.5,2)"], "sim.solimp"),
    (["sim.cone=round"], "sim.cone"),
    (["sim.impl=jax", "sim.multiccd=true"], "sim.multiccd"),
    (["sim.multiccd=maybe"], "sim.multiccd"),
])
def test_bad_contact_settings_are_refused_naming_the_field(overrides, field):
  with pytest.raises(ValueError, match=field.replace(".", r"\.")):
    config_lib.apply_overrides(config_lib.Config(), overrides)


def test_noslip_under_mjx_jax_is_refused_at_build_and_names_the_implementation():
  # MJX-JAX has no noslip solver: refused rather than silently dropped.
  sim = SimConfig(impl="jax", noslip_iterations=5, cone="pyramidal")
  with pytest.raises(ValueError, match=r"sim\.noslip_iterations=5.*'jax'"):
    model_lib.build(sim)


def test_multiccd_is_off_by_default_and_written_into_the_model():
  off = model_lib.load_mj_model("cylinder", sim=SimConfig())
  on = model_lib.load_mj_model("cylinder", sim=SimConfig(multiccd=True))
  bit = int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
  assert off.opt.disableflags & bit and not on.opt.disableflags & bit
  assert "multiccd off" in config_lib.describe_physics(SimConfig())


def test_multiccd_under_mjx_jax_is_refused_at_build():
  with pytest.raises(ValueError, match=r"sim\.multiccd=True.*'jax'"):
    model_lib.build(SimConfig(impl="jax", multiccd=True))


def _cylinder_side_contacts(case_id: int, overrides: list[str], tighten: float):
  """The scripted grasp of one of the authors' cylinder cases in MuJoCo C: its outcome and, over every tick, the
  largest angle (degrees) between a pad's contact normal on the cylinder's side and the side's radial direction."""
  from benchmarks import contact_physics
  from mjx_grasp import cases as cases_lib
  from mjx_grasp.assets import paper_test_cases_path

  cases = cases_lib.load_test_cases(paper_test_cases_path()).to_grasp_cases(as_numpy=True)
  i = int(np.flatnonzero(cases.case_id == case_id)[0])
  assert cases.object_type[i] == 1
  half_length = float(cases.size[i][1]) / 2
  worst = []

  def on_tick(m, d):
    cyl = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object_cylinder")
    body = m.geom_bodyid[cyl]
    rot, centre = d.xmat[body].reshape(3, 3), d.xpos[body]
    for c in d.contact[:d.ncon]:
      other = c.geom1 if c.geom2 == cyl else c.geom2 if c.geom1 == cyl else None
      if other is None or not mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, other).endswith("_pad"):
        continue
      x = rot.T @ (c.pos - centre)
      if abs(x[2]) < half_length - 2e-3:  # on the side, away from the caps' rims
        radial = np.array([x[0], x[1], 0.0]) / np.hypot(x[0], x[1])
        worst.append(np.degrees(np.arccos(min(1.0, abs(float(rot.T @ c.frame[:3] @ radial))))))

  out = contact_physics.c_episode(1, np.asarray(cases.size[i], float), float(cases.mass[i]),
                                  np.asarray(cases.wrist_error[i], float), ["sim.timestep=1/240", *overrides],
                                  tighten, on_tick=on_tick)
  return out, max(worst)


def test_pad_contacts_on_a_cylinder_side_are_radial_and_it_is_held():
  # The authors' case 115 (cylinder, wrist-error case D) with a 0.3 rad squeeze, in MuJoCo C. With MuJoCo's
  # multiple-contact CCD on, a pad's edge on the cylinder's side gets the pad face's normal, up to ~90 degrees off the
  # radial one, and the squeeze pushes the cylinder out of the hand; the default (multiccd off) keeps every normal
  # radial and holds it (docs/fidelity.md row 28).
  out, worst = _cylinder_side_contacts(115, [], 0.3)
  assert worst < 5.0 and out["end_reason"] == "held", (worst, out)
  out_on, worst_on = _cylinder_side_contacts(115, ["sim.multiccd=true"], 0.3)
  assert worst_on > 45.0 and out_on["end_reason"] != "held", (worst_on, out_on)


def test_the_physics_profiles_are_valid_configurations(monkeypatch):
  import jax

  profile = lambda name: config_lib.apply_overrides(config_lib.Config(), list(config_lib.PHYSICS_PROFILES[name]))
  cfg = profile("gpu")
  assert cfg.sim.impl == "warp" and cfg.sim.timestep == pytest.approx(1 / 240) and cfg.sim.unroll == "substeps"
  assert (cfg.sim.cone, cfg.sim.impratio) == (SimConfig().cone, SimConfig().impratio)
  cpu = profile("cpu")  # MuJoCo C, the reference, at the GPU profile's dt, with the same contact physics
  assert cpu.sim.impl == "c" and cpu.sim.timestep == pytest.approx(1 / 240)
  assert dataclasses.replace(cpu.sim, impl="warp", unroll="substeps") == cfg.sim
  assert profile("jax") == config_lib.Config() and config_lib.Config().sim.impl == "jax"
  # The automatic choice: the CPU's on the CPU, MuJoCo Warp's on a GPU that has it, else MJX-JAX (MuJoCo C is host-only).
  if jax.default_backend() == "cpu":
    assert config_lib.auto_physics_profile() == "cpu"
  import importlib.util

  find_spec = importlib.util.find_spec
  for backend, has_warp, want in (("cpu", True, "cpu"), ("gpu", True, "gpu"), ("gpu", False, "jax"),
                                  ("tpu", True, "jax")):
    monkeypatch.setattr(jax, "default_backend", lambda b=backend: b)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, w=has_warp:
                        (object() if w else None) if name == "warp" else find_spec(name))
    assert config_lib.auto_physics_profile() == want, (backend, has_warp)


# ----------------------------------------------------------------------------------------------------------------
# End reasons and slip, from hand-built steps.


def _advance(stage, n, **kw):
  flags = dict(moved_too_far=False, joint_limit_hit=False, lifted=True) | kw
  out = stages.advance(jnp.int32(stage), jnp.int32(n), EnvConfig(),
                       **{k: jnp.bool_(v) for k, v in flags.items()})
  return END_REASONS[int(out.reason)], bool(out.done)


@pytest.mark.parametrize("stage, n, flags, reason, done", [
    (Stage.REFINE, 3, {}, "unfinished", False),
    (Stage.REFINE, 3, {"moved_too_far": True}, "moved_in_refine", True),
    (Stage.REFINE, 3, {"joint_limit_hit": True}, "joint_limit", True),
    (Stage.REFINE, 3, {"moved_too_far": True, "joint_limit_hit": True}, "moved_in_refine", True),
    (Stage.LIFT, 2, {"lifted": False}, "unfinished", False),  # still lifting: no verdict yet
    (Stage.LIFT, 5, {"lifted": False}, "dropped_in_lift", True),
    (Stage.LIFT, 5, {}, "unfinished", False),  # lifted: the hold begins
    (Stage.HOLD, 2, {"lifted": False}, "dropped_in_hold", True),
    (Stage.HOLD, 5, {}, "held", True),
    (Stage.HOLD, 5, {"lifted": False}, "dropped_in_hold", True),
])
def test_end_reason_of_each_ending(stage, n, flags, reason, done):
  assert _advance(stage, n, **flags) == (reason, done)


def test_hold_slip_over_a_hand_built_hold():
  start, slip = jnp.zeros(3), jnp.float32(jnp.nan)
  t = lambda stage, nxt, p: stages.track_hold_slip(jnp.bool_(True), jnp.int32(stage), jnp.int32(nxt),
                                                   jnp.asarray(p, jnp.float32), start, slip)
  start, slip = t(Stage.LIFT, Stage.LIFT, [0.0, 0.0, 0.1])  # lifting: nothing recorded
  assert np.isnan(slip)
  start, slip = t(Stage.LIFT, Stage.HOLD, [0.01, 0.02, 0.10])  # the lift ends: the hold starts here
  np.testing.assert_allclose(start, [0.01, 0.02, 0.10])
  assert float(slip) == 0.0
  start, slip = t(Stage.HOLD, Stage.HOLD, [0.01, 0.02, 0.097])
  assert float(slip) == pytest.approx(0.003, abs=1e-7)
  start, slip = t(Stage.HOLD, Stage.DONE, [0.01, 0.06, 0.10])  # the last hold step (or the drop)
  assert float(slip) == pytest.approx(0.04, abs=1e-7)
  # A step that is no policy step (a reset phase) changes nothing.
  s2, slip2 = stages.track_hold_slip(jnp.bool_(False), jnp.int32(Stage.HOLD), jnp.int32(Stage.HOLD),
                                     jnp.ones(3), start, slip)
  assert float(slip2) == float(slip)


# ----------------------------------------------------------------------------------------------------------------
# A squeezed sphere under the CPU default physics (MuJoCo C, the sweep's "cpu" profile) and under MJX-JAX (the
# SimConfig default, any device), in the env.


@pytest.mark.parametrize("physics", [list(config_lib.PHYSICS_PROFILES["cpu"]), ["sim.impl=jax", "sim.timestep=1/240"]],
                         ids=["cpu-profile", "mjx-jax"])
def test_a_squeezed_sphere_is_held_under_the_cpu_default_physics(physics):
  import jax

  from mjx_grasp import cases as cases_lib
  from mjx_grasp import scripted
  from mjx_grasp.assets import paper_test_cases_path

  test_set = cases_lib.load_test_cases(paper_test_cases_path())
  all_cases = test_set.to_grasp_cases(as_numpy=True)
  # The authors' first two spheres at wrist-error cases A and B.
  rows = np.flatnonzero((all_cases.object_type == 2) & (all_cases.wrist_case <= 1))[:2]
  cases = jax.tree_util.tree_map(lambda x: x[rows], all_cases)
  # The motor command to its maximum once closing stops; the contact physics is SimConfig's (elliptic cone).
  cfg = scripted.scripted_config([*physics, "env.close_tighten=3.55"])
  assert cfg.sim.impl == physics[0].split("=")[1] and cfg.sim.cone == "elliptic"
  rows_out = scripted.run_scripted(cfg, cases, progress=False)
  assert rows_out["end_reason"].tolist() == ["held", "held"]
  assert rows_out["hold_success"].tolist() == [1, 1]
  slip = rows_out["hold_slip_mm"]
  assert np.all(np.isfinite(slip)) and np.all(slip < 30.0), slip
