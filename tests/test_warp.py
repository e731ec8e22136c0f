"""MuJoCo Warp (``sim.impl = "warp"``) beside MJX-JAX: the same scene, the same env, MuJoCo C as the oracle.

MuJoCo Warp also runs on the CPU (slowly, kernels compiled for it), so these tests run wherever ``warp-lang`` is
installed (the ``warp`` extra); without it they skip. Tests that need a CUDA GPU skip without one.
"""

from __future__ import annotations

import dataclasses
import os
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_grasp import _mjx_compat, scripted
from mjx_grasp import env as env_lib
from mjx_grasp import hand as hand_lib
from mjx_grasp import config as config_lib
from mjx_grasp import model as model_lib
from mjx_grasp.config import SimConfig
from mjx_grasp.types import Stage

sys.path.insert(0, os.path.dirname(__file__))
import physics_checks  # noqa: E402

pytest.importorskip("warp", reason="MuJoCo Warp (warp-lang, the 'warp' extra) is not installed")

WARP = SimConfig(impl="warp")
BOX = ("box", (0.07, 0.065, 0.18), 0.3)
CYL = ("cylinder", (0.04, 0.16, 0.0), 0.2)


def test_warp_scene_cylinder_is_a_primitive_and_a_case_is_data():
  scene = model_lib.build(WARP, worlds=4)
  assert scene.impl == "warp" and scene.mjx_model.impl == mjx.Impl.WARP
  idx = scene.index
  g_cyl = idx.object_geoms[1]
  assert scene.mj_model.geom_type[g_cyl] == mujoco.mjtGeom.mjGEOM_CYLINDER
  assert _mjx_compat.warp_buffers(scene.warp_data) == {"naconmax": 4 * WARP.warp_contacts_per_world,
                                                       "njmax": WARP.warp_constraints_per_world}
  for object_type, size, mass in [BOX, CYL, ("sphere", (0.072, 0.0, 0.0), 0.3)]:
    case = model_lib.case_from_object(object_type, size, mass)
    mx = model_lib.apply_case(scene, case)
    m = model_lib.load_mj_model(object_type, size, mass, sim=WARP, impl="warp")
    b = idx.object_body
    np.testing.assert_allclose(np.asarray(mx.body_mass)[b], m.body_mass[b], rtol=1e-6)
    np.testing.assert_allclose(np.sort(np.asarray(mx.body_inertia)[b]), np.sort(m.body_inertia[b]), rtol=1e-5)
    t = ("box", "cylinder", "sphere").index(object_type)
    g = idx.object_geoms[t]
    used = {"box": 3, "cylinder": 2, "sphere": 1}[object_type]
    np.testing.assert_allclose(np.asarray(mx.geom_size)[g, :used], m.geom_size[g, :used], rtol=1e-6)
    # MuJoCo C's compiled bounds of the active shape: Warp's broadphase reads them.
    np.testing.assert_allclose(np.asarray(mx.geom_rbound)[g], m.geom_rbound[g], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(mx.geom_aabb)[g].reshape(-1), m.geom_aabb[g], atol=1e-6)
    # The object's inverse weights at qpos0 (the contact regularization), as MuJoCo C compiles them for the case.
    np.testing.assert_allclose(np.asarray(mx.body_invweight0)[b], m.body_invweight0[b], rtol=1e-5)
    dof = idx.object_dof
    np.testing.assert_allclose(np.asarray(mx.dof_invweight0)[dof:dof + 6], m.dof_invweight0[dof:dof + 6], rtol=1e-5)


def _low_palm_qpos(scene, qpos: np.ndarray) -> np.ndarray:
  """``qpos`` with the hand in the grasp orientation beside the object (world x 0.13 m, clear of it) and its palm's
  lower edge 26 mm above the ground, i.e. inside the sphere mount's boards where they stand."""
  q = np.array(qpos, np.float64)
  # Wrist joints: x, y, z, then yaw, pitch, roll.
  q[scene.index.wrist_qpos] = np.concatenate([[0.13, 0.2, 0.068], np.asarray(hand_lib.GRASP_RPY)[::-1]])
  return q


def test_warp_moves_the_world_geoms_of_a_case():
  """MuJoCo Warp computes the poses of world geoms once, when data is made (from the sphere model, mount in place),
  so the env writes the case's mount pose into the data: the boards are parked under the ground for boxes and
  cylinders. MuJoCo C, the oracle, on each case's own model: a palm low beside the object touches the boards of the
  sphere's mount and nothing in a box's scene, and Warp's constraint forces on the box's state equal C's."""
  env = env_lib.GraspEnv.create(config_lib.apply_overrides(config_lib.default_config(), ["sim.impl=warp"]), worlds=1)
  scene, idx = env.scene, env.scene.index
  mount = np.asarray(idx.mount_geoms)
  fwd = jax.jit(mjx.forward)
  for object_type, size, mass in [BOX, ("sphere", (0.072, 0.0, 0.0), 0.3)]:
    case = model_lib.case_from_object(object_type, size, mass)
    state = env.reset(jax.random.PRNGKey(0), case)
    parked = object_type != "sphere"
    want = np.asarray(idx.mount_pos) - np.array([0.0, 0.0, model_lib.MOUNT_PARK_DEPTH if parked else 0.0])
    np.testing.assert_allclose(np.asarray(state.data.geom_xpos)[mount], want, atol=1e-6)

    m = model_lib.load_mj_model(object_type, size, mass, sim=env.cfg.sim, impl="warp")
    d = mujoco.MjData(m)
    d.qpos[:] = _low_palm_qpos(scene, state.data.qpos)
    mujoco.mj_forward(m, d)
    boards = {m.geom(f"mount_board_{k}").id for k in range(4)}
    palm_on_boards = [c for c in d.contact[:d.ncon] if {c.geom1, c.geom2} & boards]
    assert bool(palm_on_boards) == (not parked), object_type
    if not parked:
      continue  # the pose reaches the sphere's boards (above); what the env must get right is the parked mount
    mx = model_lib.apply_case(scene, case)
    dx = model_lib.place_world_geoms(scene, mx, scene.warp_data)
    dx = fwd(mx, dx.replace(qpos=jnp.asarray(d.qpos, jnp.float32)))
    wrist = np.asarray(idx.wrist_dof)
    np.testing.assert_allclose(np.asarray(dx.qfrc_constraint)[wrist], d.qfrc_constraint[wrist], rtol=0.02, atol=0.05)


def test_sim_impl_choices_and_auto():
  with pytest.raises(ValueError, match="sim.impl must be one of"):
    config_lib.apply_overrides(config_lib.default_config(), ["sim.impl=cuda"])
  with pytest.raises(ValueError, match="sim.warp_contacts_per_world"):
    config_lib.apply_overrides(config_lib.default_config(), ["sim.warp_contacts_per_world=0"])
  with pytest.raises(ValueError, match="impl must be one of"):
    model_lib.load_mj_model("box", impl="cpp")
  if jax.default_backend() == "cpu":
    assert model_lib.resolve_impl(SimConfig(impl="auto"), "box", 1024) == "c"  # the reference, fastest on the CPU


def test_warp_graph_mode_reaches_the_model_and_bad_values_are_refused():
  with pytest.raises(ValueError, match="sim.warp_graph_mode must be one of"):
    config_lib.apply_overrides(config_lib.default_config(), ["sim.warp_graph_mode=cuda"])
  from mujoco.mjx.warp import types as warp_types

  for name, mode in [("jax", warp_types.GraphMode.JAX), ("warp", warp_types.GraphMode.WARP),
                     ("warp_staged", warp_types.GraphMode.WARP_STAGED),
                     ("warp_staged_ex", warp_types.GraphMode.WARP_STAGED_EX), ("none", warp_types.GraphMode.NONE)]:
    scene = model_lib.build(SimConfig(impl="warp", warp_graph_mode=name), worlds=2)
    assert scene.mjx_model.opt._impl.graph_mode == mode
  # "auto" leaves the choice to MJX: JAX capture on the CPU, Warp's own graphs on a GPU.
  auto = model_lib.build(WARP, worlds=2).mjx_model.opt._impl.graph_mode
  assert auto == (warp_types.GraphMode.WARP if jax.default_backend() == "gpu" else warp_types.GraphMode.JAX)


def test_sensor_substeps_resolve_per_implementation_and_bad_values_are_refused():
  with pytest.raises(ValueError, match="sim.sensor_substeps must be one of"):
    config_lib.apply_overrides(config_lib.default_config(), ["sim.sensor_substeps=some"])
  for impl, mode, want in [("warp", "auto", "read"), ("jax", "auto", "all"), ("warp", "all", "all"),
                           ("jax", "read", "read")]:
    cfg = config_lib.apply_overrides(config_lib.default_config(), [f"sim.impl={impl}", f"sim.sensor_substeps={mode}"])
    assert env_lib.GraspEnv.create(cfg, object_type="box", worlds=2).sensor_substeps == want, (impl, mode)


def test_sensors_only_where_read_give_the_same_episode():
  """``sim.sensor_substeps = "read"`` (Warp's default) runs every substep that the env does not read with MuJoCo's
  sensor stage disabled. Through the approach, closing, settling and into the refinement, the episode equals the one
  with sensors at every substep: motion, sensor readings, observations and stages bit for bit; rewards to float32
  rounding (the reward samples reach the metrics through a differently compiled program)."""
  cases = jax.tree_util.tree_map(lambda *x: jnp.stack(x), model_lib.case_from_object(*BOX),
                                 model_lib.case_from_object(*CYL))
  runs = {}
  for mode in ("all", "read"):
    cfg = config_lib.apply_overrides(config_lib.default_config(),
                                     ["sim.impl=warp", f"sim.sensor_substeps={mode}", "sim.timestep=1/120"])
    env = env_lib.GraspEnv.create(cfg, worlds=2)
    params = env.default_params()
    step = jax.jit(jax.vmap(env.step, in_axes=(0, None, None)))
    state = jax.jit(jax.vmap(env.reset, in_axes=(0, 0, None)))(jax.random.split(jax.random.PRNGKey(0), 2), cases,
                                                               params)
    history = [state]
    for _ in range(9):
      history.append(step(history[-1], jnp.zeros(9), params))
    runs[mode] = (env, history)
  (_, full), (env, read) = runs["all"], runs["read"]
  stages_seen = {int(s) for h in full for s in np.asarray(h.stage)}
  assert {Stage.APPROACH, Stage.CLOSE, Stage.SETTLE, Stage.REFINE} <= stages_seen
  assert float(np.abs(np.asarray(full[-1].reward)).max()) > 0  # refining: rewards to compare
  for a, b in zip(full, read):
    for name in ("data.qpos", "data.qvel", "data.sensordata", "obs", "stage", "phase_tick", "acting", "motor"):
      x, y = a, b
      for part in name.split("."):
        x, y = getattr(x, part), getattr(y, part)
      np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)
    np.testing.assert_allclose(np.asarray(a.reward_terms), np.asarray(b.reward_terms), rtol=1e-6, atol=1e-6)

  # The flag does act: from a state in contact, a step of the quiet model computes no sensor (MuJoCo Warp zeroes
  # sensordata, MuJoCo C would leave it as it was), while a full step computes them (so the equality above is not
  # that of two identical programs).
  state = read[-1]

  def one_step(s, quiet):
    mx = model_lib.apply_case(env.scene, s.case)
    return mjx.step(env_lib.without_sensors(mx) if quiet else mx, s.data).sensordata

  quiet = jax.jit(jax.vmap(lambda s: one_step(s, True)))(state)
  loud = jax.jit(jax.vmap(lambda s: one_step(s, False)))(state)
  quiet, loud, before = np.asarray(quiet), np.asarray(loud), np.asarray(state.data.sensordata)
  assert ((quiet == 0) | (quiet == before)).all()
  assert np.count_nonzero(loud) > 2 * 7  # the pads' contact readings at least
  assert not np.array_equal(quiet, loud)


def test_auto_picks_the_faster_measured_implementation(monkeypatch):
  table = {"rates": {"box": {"jax": {"1024": 1.0, "8192": 5.0}, "warp": {"1024": 2.0, "8192": 4.0}},
                     "all": {"jax": {"8192": 1.0}, "warp": {"8192": 3.0}}}}
  monkeypatch.setattr(model_lib, "impl_table", lambda: table)
  assert model_lib.faster_impl("box", 900) == "warp"
  assert model_lib.faster_impl("box", 10_000) == "jax"
  assert model_lib.faster_impl(None, 100) == "warp"
  assert model_lib.faster_impl("sphere", 100) == "warp"  # not measured alone: the scene of every type decides
  monkeypatch.setattr(model_lib, "impl_table", lambda: {"rates": {}})
  assert model_lib.faster_impl("sphere", 100) == "jax"  # nothing measured: the default
  assert model_lib.faster_impl("box", 10_000, ("warp",)) == "warp"  # one candidate: itself
  with pytest.raises(ValueError, match="impls"):
    model_lib.faster_impl("box", 100, ())


def test_auto_follows_the_agreement_with_mujoco_c(monkeypatch):
  """On a GPU "auto" chooses only among implementations that agree with MuJoCo C on at least 95% of hold outcomes for
  the object type (MJX-JAX: boxes 91.2%, cylinders 88.8%), then the faster; on the CPU it is MuJoCo C itself."""
  assert model_lib.agreeing_impls("box") == ("warp",) and model_lib.agreeing_impls("cylinder") == ("warp",)
  assert model_lib.agreeing_impls("sphere") == ("jax", "warp") and model_lib.agreeing_impls(None) == ("warp",)
  table = {"rates": {"all": {"jax": {"8192": 9.0}, "warp": {"8192": 1.0}}}}  # MJX-JAX "faster" everywhere
  monkeypatch.setattr(model_lib, "impl_table", lambda: table)
  monkeypatch.setattr(model_lib, "warp_available", lambda: True)
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  auto = SimConfig(impl="auto")
  assert model_lib.resolve_impl(auto, "box", 8192) == "warp"  # MJX-JAX falls short for boxes
  assert model_lib.resolve_impl(auto, None, 8192) == "warp"
  assert model_lib.resolve_impl(auto, "sphere", 8192) == "jax"  # both agree: the faster
  monkeypatch.setattr(model_lib, "warp_available", lambda: False)
  assert model_lib.resolve_impl(auto, "box", 8192) == "jax"  # the one GPU implementation there is
  monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
  assert model_lib.resolve_impl(auto, "sphere", 8192) == "c"


def test_the_package_table_is_well_formed_when_present():
  table = model_lib.impl_table()
  if not table.get("rates"):
    pytest.skip("no measured table in the package")
  assert "all" in table["rates"] and table.get("card")
  for scene, rates in table["rates"].items():
    assert scene in ("all",) + tuple(model_lib.OBJECT_TYPES), scene
    assert set(rates) == {"jax", "warp"}, scene
    assert all(float(v) > 0 and int(b) > 0 for impl in rates.values() for b, v in impl.items())
  assert model_lib.faster_impl("box", 8192) in model_lib.PHYSICS_IMPLS


def _batched_data(n):
  scene = model_lib.build(WARP, worlds=n)
  return scene, jax.vmap(lambda q: scene.warp_data.replace(qpos=q))(
      jnp.tile(scene.warp_data.qpos, (n, 1)) + jnp.arange(n, dtype=jnp.float32)[:, None])


def test_per_env_select_and_slice_leave_the_shared_warp_buffers_alone():
  scene, d = _batched_data(4)
  naconmax = 4 * WARP.warp_contacts_per_world
  assert d.qpos.shape == (4, scene.mj_model.nq)
  assert d._impl.contact__pos.shape == (naconmax, 3)  # one buffer for all worlds
  other = d.replace(qpos=-d.qpos)
  mask = jnp.array([True, False, True, False])
  out = _mjx_compat.where(mask, other, d)
  np.testing.assert_array_equal(np.asarray(out.qpos[:, 0]), np.asarray(jnp.where(mask, -d.qpos[:, 0], d.qpos[:, 0])))
  assert out._impl.contact__pos.shape == (naconmax, 3)
  head = _mjx_compat.map_batched(lambda x: x[:2], d)
  assert head.qpos.shape[0] == 2 and head._impl.contact__pos.shape == (naconmax, 3)
  # Inside a vmap, the mask is a scalar per env.
  inner = jax.vmap(lambda m, a, b: _mjx_compat.where(m, a, b))(mask, other, d)
  np.testing.assert_array_equal(np.asarray(inner.qpos), np.asarray(out.qpos))


def test_models_taken_for_a_smaller_call_get_its_shared_buffers_and_go_back_whole():
  """train.take_models / put_models on Warp data (the tail program's gather and scatter): the gathered worlds take
  the shared contact buffer of a scene sized for them; the scatter leaves the full call's buffer in place."""
  from mjx_grasp import train

  scene, d = _batched_data(4)
  small = model_lib.build(WARP, worlds=2)
  index = jnp.array([3, 1], jnp.int32)
  sub = train.take_models({"data": d}, index, small.warp_data)["data"]
  np.testing.assert_array_equal(np.asarray(sub.qpos), np.asarray(d.qpos[index]))
  assert sub._impl.contact__pos.shape == (2 * WARP.warp_contacts_per_world, 3)
  assert sub._impl.naconmax == 2 * WARP.warp_contacts_per_world  # the sizes too, not the arrays alone
  back = train.put_models({"data": d}, index, {"data": sub.replace(qpos=-sub.qpos)})["data"]
  assert back._impl.contact__pos.shape == (4 * WARP.warp_contacts_per_world, 3)
  assert back._impl.naconmax == 4 * WARP.warp_contacts_per_world
  want = np.asarray(d.qpos).copy()
  want[[3, 1]] *= -1
  np.testing.assert_array_equal(np.asarray(back.qpos), want)


_TAIL_SCRIPT = """
import json, sys
import jax
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
from mjx_grasp import sweep
from mjx_grasp.study.programs import ProgramCache
cache = ProgramCache()  # the tail share is no part of a program's key: the second sweep compiles nothing new
for name, argv in json.loads(sys.argv[2]):
  print("=== sweep " + name, flush=True)
  print("=== exit %s %d" % (name, sweep.main(argv, cache=cache)), flush=True)
"""


def test_a_warp_sweep_trains_its_last_models_in_the_tail_program(tmp_path):
  """The test sweep (6 models, here 10 policy steps each in chunks of 2 iterations, physics at dt 1/60: one step per
  tick, since MuJoCo Warp on the CPU takes tens of milliseconds per step whatever the batch: 186 s for both sweeps
  against 255 s at 1/120, measured alone on the 2-core machine) under MuJoCo Warp with a
  3-model tail program (``sac.tail_share=0.34``) against the same sweep without one: the tail program (its own Warp
  buffers, the gathered worlds on them) compiles and runs the group's last chunks, and the results are the same: test
  results exactly (so the tail's learning steps are the full program's), episodes exactly but for float32 rounding of
  the reward-term means (the reward's metrics compiled for 3 models instead of 6), episodes that end in the tail's
  chunks included (at dt 1/60 two of them do; at 1/120 none did). tests/test_sweep.py checks the same under MuJoCo C.

  Both sweeps run through ``sweep.main`` in one fresh process (the tail sweep first; the other then reuses its
  group programs from the same ``ProgramCache``), with XLA's own messages kept. In the process of the whole test
  suite, XLA aborted the process (SIGABRT) while compiling this sweep's Warp CPU tail program, in a thread and in
  the calling thread alike, after the suite's other tests had run; the same test passed alone (conftest's
  ``_release_compiled_programs`` says more)."""
  import csv
  import json
  import re
  import subprocess

  from tiny_sweep import ARGS, GROUP

  sweeps = [(name, [*ARGS, "--set", "sim.impl=warp", "--set", "sim.timestep=1/60", "--set", f"sac.tail_share={share}",
                    "--steps", "10", "--set", "sac.checkpoint_every_iters=2", "--checkpoint-every", "1e9",
                    "--out", str(tmp_path / name)])
            for name, share in (("tail", "0.34"), ("base", "0"))]
  proc = subprocess.run([sys.executable, "-c", _TAIL_SCRIPT, jax.config.jax_compilation_cache_dir, json.dumps(sweeps)],
                        capture_output=True, text=True, timeout=2400,
                        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  assert proc.returncode == 0, f"sweeps exited {proc.returncode}:\n{proc.stdout[-4000:]}\n{proc.stderr[-8000:]}"
  printed = dict(re.findall(r"^=== sweep (\w+)\n(.*?)^=== exit \1 0$", proc.stdout, re.M | re.S))
  assert sorted(printed) == ["base", "tail"], f"a sweep failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-8000:]}"
  runs = {name: (tmp_path / name, printed[name], json.loads((tmp_path / name / "DONE").read_text())["groups"][GROUP])
          for name, _ in sweeps}
  (tail, printed, done), (base, _, base_done) = runs["tail"], runs["base"]
  assert "failed to compile" not in printed and "(tail program of 3 models)" in printed
  assert done["tail_models"] == 3 and 0 < done["tail_chunks"] < done["chunks"] and base_done["tail_chunks"] == 0
  assert done["unfinished_models"] == [] and done["env_steps"] == 6 * 10 and done["physics"] == "MuJoCo Warp"
  assert (tail / "test_results.csv").read_text() == (base / "test_results.csv").read_text()

  def rows(run):
    with open(run / "train_episodes.csv", newline="") as f:
      return list(csv.DictReader(f))

  got, want = rows(tail), rows(base)
  assert len(got) == len(want) == done["episodes"]
  rounded = lambda k: k.startswith("mean_") or k == "hold_slip_mm"  # float32 sums and norms
  for g, w in zip(got, want):
    assert {k: v for k, v in g.items() if not rounded(k)} == {k: v for k, v in w.items() if not rounded(k)}
    np.testing.assert_allclose([float(g[k]) for k in g if rounded(k)], [float(w[k]) for k in w if rounded(k)],
                               rtol=1e-5, atol=1e-7)


def test_warp_matches_mujoco_c_closing_trajectory():
  """MuJoCo C is the oracle: same model (the Warp scene), same controls, 0.5 s of closing on a box."""
  object_type, size, mass = BOX
  m = model_lib.load_mj_model(object_type, size, mass, sim=WARP, impl="warp")
  case = model_lib.case_from_object(object_type, size, mass)
  dx = physics_checks.closing_matches_mujoco_c(m, case, "warp", naconmax=64, njmax=WARP.warp_constraints_per_world)
  assert not bool(_mjx_compat.buffer_overflow(dx))


@pytest.fixture(scope="module")
def scripted_runs(paper_cases_path):
  """Scripted episodes of a few paper cases under MuJoCo C (the reference physics, the CPU default:
  ``PHYSICS_PROFILES["cpu"]``, dt 1/240) and MuJoCo Warp (the GPU default: ``PHYSICS_PROFILES["gpu"]``, the same dt),
  and under Warp with a contact buffer too small for them (two of the cases: every episode overflows at its first
  contact)."""
  ts = scripted.load_cases(str(paper_cases_path))
  rows = np.array([0, 9, 80, 89, 160, 169])  # box, cylinder, sphere; wrist cases A and B
  cases = jax.tree_util.tree_map(lambda x: x[rows], ts)
  gpu = list(config_lib.PHYSICS_PROFILES["gpu"])
  out = {}
  for name, sets, n in [("c", list(config_lib.PHYSICS_PROFILES["cpu"]), len(rows)), ("warp", gpu, len(rows)),
                        ("tiny", [*gpu, "sim.warp_contacts_per_world=1"], 2)]:
    cfg = scripted.scripted_config(sets)
    out[name] = scripted.run_scripted(cfg, jax.tree_util.tree_map(lambda x: x[:n], cases), progress=False)
  return out


def test_scripted_outcomes_agree_with_mujoco_c(scripted_runs):
  c, wp = scripted_runs["c"], scripted_runs["warp"]
  assert wp["nonfinite"].sum() == 0 and wp["overflow"].sum() == 0 and c["nonfinite"].sum() == 0
  assert wp["finished"].all() and c["finished"].all()
  # Case A of the box and the cylinder is held under both; the whole small set agrees on at least 5 of 6.
  assert (wp["hold_success"] == c["hold_success"]).sum() >= 5
  assert wp["lift_success"].sum() > 0


def test_a_contact_buffer_overflow_is_flagged_never_scored(scripted_runs):
  tiny = scripted_runs["tiny"]
  assert tiny["overflow"].all()
  assert tiny["nonfinite"].all()  # excluded from every success rate
  assert tiny["hold_success"].sum() == 0 and tiny["lift_success"].sum() == 0
  assert "MuJoCo Warp buffer overflows" in scripted.summary_table(tiny)


@pytest.mark.skipif(jax.default_backend() != "gpu", reason="needs a CUDA GPU")
def test_auto_uses_the_table_on_a_gpu():
  table = model_lib.impl_table()
  if not table.get("rates"):
    pytest.skip("no measured table in the package")
  assert model_lib.resolve_impl(SimConfig(impl="auto"), "box", 8192) == model_lib.faster_impl(
      "box", 8192, model_lib.agreeing_impls("box"))


def test_solver_conditional_is_written_into_the_warp_model():
  """``sim.warp_solver_conditional``: MuJoCo Warp's ``opt.graph_conditional`` as set (on by default); MJX-JAX's model
  has no such field and is left alone; a value that is not a boolean names the field."""
  on = model_lib.build(WARP, worlds=2).mjx_model
  off = model_lib.build(dataclasses.replace(WARP, warp_solver_conditional=False), worlds=2).mjx_model
  assert _mjx_compat.warp_solver_conditional(on) and not _mjx_compat.warp_solver_conditional(off)
  jax_model = model_lib.build(config_lib.SimConfig()).mjx_model
  assert _mjx_compat.with_solver_conditional(jax_model, False) is jax_model
  with pytest.raises(ValueError, match="sim.warp_solver_conditional"):
    config_lib.apply_overrides(config_lib.default_config(), ["sim.warp_solver_conditional=maybe"])
