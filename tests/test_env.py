"""The episode: stage schedule, observations, rewards, shell-frame positions, no recompiles, a whole episode."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
import numpy as np
import pytest

from mjx_grasp import config as config_lib
from mjx_grasp import env as env_lib
from mjx_grasp import model as model_lib
from mjx_grasp import rewards, sensing, stages
from mjx_grasp.config import EnvConfig, RewardConfig, SensingConfig
from mjx_grasp.types import SENSING_FRAMEWORKS, Contacts, ObjectType, Stage


def _run_schedule(cfg: EnvConfig, lifted_per_step, early_at=None):
  stage, n, log = jnp.int32(Stage.REFINE), jnp.int32(0), []
  for t, lifted in enumerate(lifted_per_step):
    out = stages.advance(stage, n, cfg, moved_too_far=jnp.bool_(t == early_at), joint_limit_hit=jnp.bool_(False),
                         lifted=jnp.bool_(lifted))
    log.append((int(stage), bool(out.done), bool(out.lift_success), bool(out.hold_success)))
    stage, n = out.stage, out.stage_step
    if out.done:
      break
  return log


def test_stage_schedule_15_6_6():
  log = _run_schedule(EnvConfig(), [False] * 15 + [True] * 12)
  assert [s for s, *_ in log] == [Stage.REFINE] * 15 + [Stage.LIFT] * 6 + [Stage.HOLD] * 6
  assert log[20][2] and not any(x[2] for x in log[:20])  # lift success at the last lift step only
  assert log[-1] == (Stage.HOLD, True, False, True)


def test_early_termination_and_no_hold_after_a_drop():
  log = _run_schedule(EnvConfig(), [False] * 30, early_at=4)
  assert len(log) == 5 and log[-1][1] and not log[-1][3]
  # Object on the ground at the end of the lift: the episode ends there, no hold stage.
  log = _run_schedule(EnvConfig(), [False] * 30)
  assert len(log) == 21 and log[-1][0] == Stage.LIFT and log[-1][1] and not log[-1][2]
  # Dropped during the hold: ends at that hold step.
  log = _run_schedule(EnvConfig(), [False] * 15 + [True] * 8 + [False] * 5)
  assert len(log) == 24 and log[-1][0] == Stage.HOLD and not log[-1][3]


def _contacts(active):
  rng = np.random.default_rng(0)
  act = np.asarray(active, bool)
  pos = rng.uniform(-0.05, 0.15, (7, 3)) * act[:, None]
  nrm = rng.normal(size=(7, 3))
  nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True) * act[:, None]
  f = rng.uniform(-25, 25, (7, 3)) * act[:, None]
  j = lambda x: jnp.asarray(x, jnp.float32)
  return Contacts(pos=j(pos), normal=j(nrm), force=j(f), force_local=j(f), active=jnp.asarray(act))


@pytest.mark.parametrize("framework,size", [("full", 70), ("normal", 56), ("binary", 56), ("none", 7)])
def test_observation_sizes_order_and_scaling(framework, size):
  ch = sensing.channels(SensingConfig(framework=framework))
  assert ch.obs_size == size
  c = _contacts([1, 1, 0, 1, 0, 0, 1])
  joints = jnp.array([1.5, 0.295, 0.0, 0.6, 3.0, -0.01, np.pi / 4])
  obs = np.asarray(sensing.observation(ch, joints, c))
  assert obs.shape == (size,) and obs.min() >= 0 and obs.max() <= 1
  np.testing.assert_allclose(obs[:7], [(1.5 + 0.01) / 3.01, 0.5, 0.01 / 3.01, 1.0, 1.0, 0.0, 0.5], atol=1e-6)
  if framework == "none":
    return
  blocks = obs[7:].reshape(7, -1)
  for p in (2, 4, 5):
    np.testing.assert_array_equal(blocks[p], 0.0)  # an untouched pad reads 0 in every field
  n, x = np.asarray(c.normal), np.asarray(c.pos)
  # Finger pad 1 (f1 prox): normal in [-1, 1] -> [0, 1], then position with the finger bounds.
  np.testing.assert_allclose(blocks[1][:3], (n[1] + 1) / 2, atol=1e-6)
  lo, hi = sensing.FINGER_POS_BOUNDS
  np.testing.assert_allclose(blocks[1][3:6], (np.clip(x[1], lo, hi) - lo) / (hi - lo), atol=1e-6)
  # Palm normal z uses [0, 1].
  np.testing.assert_allclose(blocks[0][2], np.clip(n[0, 2], 0, 1), atol=1e-6)
  f = np.asarray(c.force_local)
  if framework == "full":
    np.testing.assert_allclose(blocks[1][6:], (np.clip(f[1], -20, 20) + 20) / 40, atol=1e-6)
  elif framework == "normal":
    np.testing.assert_allclose(blocks[1][6], (np.clip(f[1, 0], -20, 20) + 20) / 40, atol=1e-6)
  else:
    assert blocks[1][6] == 1.0 and blocks[3][6] == 1.0


def test_declarative_channels():
  assert sensing.channels(SensingConfig(framework="full", positions=False)).obs_size == 7 + 7 * 6
  assert sensing.channels(SensingConfig(framework="binary", normals=False)).obs_size == 7 + 7 * 4
  ch = sensing.channels(SensingConfig(framework="full", position_quantization=0.01))
  c = _contacts([1] * 7)
  obs = np.asarray(sensing.observation(ch, jnp.zeros(7), c)).reshape(-1)[7:].reshape(7, 9)
  lo, hi = sensing.FINGER_POS_BOUNDS
  q = np.round(np.asarray(c.pos)[3] / 0.01) * 0.01
  np.testing.assert_allclose(obs[3][3:6], (np.clip(q, lo, hi) - lo) / (hi - lo), atol=1e-6)
  noisy = sensing.channels(SensingConfig(framework="normal", force_noise_std=1.0))
  a = sensing.observation(noisy, jnp.zeros(7), c, jax.random.PRNGKey(0))
  b = sensing.observation(sensing.channels(SensingConfig(framework="normal")), jnp.zeros(7), c)
  assert float(jnp.max(jnp.abs(a - b))) > 0


def test_reward_equals_hand_computation():
  cfg = RewardConfig()
  ef, et, dc, dt = 0.35, 0.012, 3.0, 18.0
  for name, refining in [("eps_delta", True), ("eps_delta", False), ("eps", True), ("delta", False), ("beta", True)]:
    r, terms = rewards.sample_reward(rewards.reward_weights(name, cfg), ef, et, dc, dt, jnp.bool_(refining), cfg)
    eps = (ef / 0.7 + 5 * et / 0.03) / 6
    delta = min(max(dt if refining else dc, 0), 12) / 12
    want = {"eps_delta": (eps + 0.5 * delta) / 1.5, "eps": eps, "delta": delta, "beta": 0.0}[name]
    assert float(r) == pytest.approx(want, rel=1e-6)
    assert float(terms[-1]) == pytest.approx(want, rel=1e-6)
  for name in ("eps_delta", "eps", "delta", "beta"):
    w = rewards.reward_weights(name, cfg)
    assert float(rewards.terminal_bonus(w, jnp.bool_(True))) == (1.0 if name == "beta" else 0.0)
    assert float(rewards.terminal_bonus(w, jnp.bool_(False))) == 0.0
  with pytest.raises(ValueError, match=r"env.reward.framework must be one of eps_delta, eps, delta, beta; got 'gamma'"):
    rewards.reward_weights("gamma", cfg)


def test_shell_frame_positions_of_every_pad():
  """A contact point expressed in the shell frame maps back onto its pad's box in MuJoCo C's geometry."""
  m = model_lib.load_mj_model("box", (0.07, 0.065, 0.18), 0.3)
  d = mujoco.MjData(m)
  idx = model_lib.hand_index(m)
  rng = np.random.default_rng(1)
  d.qpos[idx.wrist_qpos] = [0.05, -0.1, 0.2, 0.3, -0.2, -1.2]
  d.qpos[idx.finger_qpos.reshape(-1)] = rng.uniform(0, 0.5, 9)
  mujoco.mj_forward(m, d)
  gpos, gmat = d.geom_xpos[idx.pad_geoms], d.geom_xmat[idx.pad_geoms].reshape(7, 3, 3)
  half = m.geom_size[idx.pad_geoms]
  local = rng.uniform(-1, 1, (7, 3)) * half
  world = gpos + np.einsum("pij,pj->pi", gmat, local)
  c = Contacts(pos=jnp.asarray(world), normal=jnp.asarray(gmat[:, :, 2]), force=jnp.zeros((7, 3)),
               force_local=jnp.zeros((7, 3)), active=jnp.ones(7, bool))
  sb = idx.shell_body
  cs = sensing.to_shell_frame(c, jnp.asarray(d.xpos[sb]), jnp.asarray(d.xmat[sb].reshape(3, 3)))
  back = d.xpos[sb] + np.asarray(cs.pos) @ d.xmat[sb].reshape(3, 3).T
  np.testing.assert_allclose(back, world, atol=1e-6)
  # Against MuJoCo's own frame transform: mju_mulMatTVec of the shell pose.
  for p in range(7):
    want = np.zeros(3)
    mujoco.mju_mulMatTVec(want, d.xmat[sb].reshape(3, 3), world[p] - d.xpos[sb])
    np.testing.assert_allclose(np.asarray(cs.pos)[p], want, atol=1e-6)


@pytest.fixture(scope="module")
def episode():
  """One box and one cylinder at case A, scripted (zero actions), stepped to the end by a jitted batched step."""
  cfg = config_lib.default_config()
  env = env_lib.GraspEnv.create(cfg)
  cases = jax.tree_util.tree_map(lambda *x: jnp.stack(x), model_lib.case_from_object("box", (0.07, 0.065, 0.18), 0.3),
                                 model_lib.case_from_object("cylinder", (0.04, 0.16, 0), 0.25))
  reset = jax.jit(jax.vmap(env.reset, in_axes=(0, 0, None)))
  step = jax.jit(jax.vmap(env.step, in_axes=(0, None, None)))
  params = env.default_params()
  state = reset(jax.random.split(jax.random.PRNGKey(0), 2), cases, params)
  history = [state]
  for _ in range(45):
    state = step(state, jnp.zeros(9), params)
    history.append(state)
    if bool(jnp.all(state.done)):
      break
  return env, step, reset, params, cases, history


def test_whole_episode_schedule_and_success(episode):
  _, _, _, _, _, history = episode
  stages_seen = np.array([np.asarray(s.stage) for s in history])  # (T, 2)
  acting = np.array([np.asarray(s.acting) for s in history])
  for e in range(2):
    seq = stages_seen[:, e]
    assert seq[0] == Stage.APPROACH
    first_refine = int(np.argmax(seq == Stage.REFINE))
    assert set(seq[:first_refine]) <= {Stage.APPROACH, Stage.CLOSE, Stage.SETTLE}
    pol = seq[first_refine:]
    done_at = int(np.argmax(pol == Stage.DONE))
    assert list(pol[:done_at]) == [Stage.REFINE] * 15 + [Stage.LIFT] * 6 + [Stage.HOLD] * 6
    assert acting[first_refine:first_refine + 27, e].all() and not acting[:first_refine, e].any()
  last = history[-1]
  assert not bool(jnp.any(last.nonfinite))
  assert int(last.step_count[0]) == 27
  # Case A box and cylinder: the scripted grasp holds them; the observation and reward are in range.
  assert bool(last.lift_success[1]) and bool(last.hold_success[1])
  assert 0.0 <= float(jnp.min(last.obs)) and float(jnp.max(last.obs)) <= 1.0
  refine_rewards = np.array([float(s.reward[1]) for s in history[first_refine + 1:first_refine + 16]])
  assert (refine_rewards > 0).all()


def test_mujoco_c_physics_runs_the_same_episode(episode):
  """``sim.impl=c``: the episode of the fixture with MuJoCo C stepping each case's C model (the env's code above the
  physics unchanged) goes through the same stages period by period as under MJX-JAX, with the same outcomes, no
  non-finite state, and the object within 3 mm of its MJX-JAX position at every period (measured 2026-12-24: at most
  1.5 mm for the box, 0.7 mm for the cylinder, which MJX-JAX collides as a 16-sided prism and C as a cylinder)."""
  env, _, _, params, cases, history = episode
  c_env = env_lib.GraspEnv.create(config_lib.apply_overrides(env.cfg, ["sim.impl=c"]))
  assert c_env.scene.impl == "c" and c_env.scene.c_physics is not None
  reset = jax.jit(jax.vmap(c_env.reset, in_axes=(0, 0, None)))
  step = jax.jit(jax.vmap(c_env.step, in_axes=(0, None, None)))
  state = reset(jax.random.split(jax.random.PRNGKey(0), 2), cases, params)
  obj = slice(env.scene.index.object_qpos, env.scene.index.object_qpos + 3)
  for t, want in enumerate(history):
    if t:
      state = step(state, jnp.zeros(9), params)
    np.testing.assert_array_equal(np.asarray(state.stage), np.asarray(want.stage), err_msg=f"period {t}")
    shift = np.linalg.norm(np.asarray(state.data.qpos[:, obj]) - np.asarray(want.data.qpos[:, obj]), axis=-1)
    assert (shift < 3e-3).all(), (t, shift)
  last = history[-1]
  for name in ("lift_success", "hold_success", "end_reason", "nonfinite", "step_count"):
    np.testing.assert_array_equal(np.asarray(getattr(state, name)), np.asarray(getattr(last, name)), err_msg=name)


def test_mujoco_c_physics_honours_the_contact_options_and_refuses_a_gpu(monkeypatch):
  """Each case's C model carries the scene's contact options (noslip included, which MJX-JAX refuses), the case's
  object, its size and mass; off the CPU ``sim.impl=c`` is refused with the field named."""
  cfg = config_lib.apply_overrides(config_lib.default_config(), ["sim.impl=c", "sim.noslip_iterations=7",
                                                                 "sim.impratio=3"])
  scene = model_lib.build(cfg.sim)
  m = scene.c_physics.model(ObjectType.CYLINDER, (0.04, 0.16, 0.0), 0.25)
  assert m.opt.noslip_iterations == 7 and m.opt.impratio == pytest.approx(3.0)
  cyl = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object_cylinder")
  assert m.geom_type[cyl] == mujoco.mjtGeom.mjGEOM_CYLINDER
  np.testing.assert_allclose(m.geom_size[cyl][:2], (0.04, 0.08))
  body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
  assert m.body_mass[body] == pytest.approx(0.25)
  assert scene.c_physics.model(ObjectType.CYLINDER, (0.04, 0.16, 0.0), 0.25) is m  # cached per case
  with pytest.raises(ValueError, match="cannot be honoured by sim.impl=.jax."):
    model_lib.build(config_lib.apply_overrides(config_lib.default_config(), ["sim.noslip_iterations=7"]).sim)
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  with pytest.raises(ValueError, match=r"sim.impl='c' runs MuJoCo C on the CPU only"):
    model_lib.build(cfg.sim)


def test_reset_without_forward_gives_the_forwarded_episode(episode):
  """The reset leaves the derived quantities to the episode's first mjx.step: the states of the episode equal, bit
  for bit, those from a reset whose physics state was forwarded."""
  env, step, _, params, cases, history = episode

  class ForwardedReset(env_lib.GraspEnv):
    def _initial_data(self, mx, case, pose):
      return mjx.forward(mx, super()._initial_data(mx, case, pose))

  fwd = ForwardedReset(cfg=env.cfg, scene=env.scene)
  state = jax.jit(jax.vmap(fwd.reset, in_axes=(0, 0, None)))(jax.random.split(jax.random.PRNGKey(0), 2), cases,
                                                              params)
  # The forward did compute what the reset leaves out (so the comparison below can fail).
  assert not np.array_equal(np.asarray(state.data.xpos), np.asarray(history[0].data.xpos))
  for t in range(1, 7):  # through the approach and into the closing
    state = step(state, jnp.zeros(9), params)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)), state,
                           history[t])


def test_unroll_writes_the_loops_out():
  """``sim.unroll`` reaches the env's loops: the lowered step holds fewer loops with "substeps" (each tick's physics
  steps written out) and fewer still with "period" (no loop of ticks either). A scan's unrolling is a rewrite of the
  program, the same operations in the same order."""
  def loops(unroll):
    cfg = config_lib.apply_overrides(config_lib.default_config(), ["sim.timestep=1/120", f"sim.unroll={unroll}"])
    env = env_lib.GraspEnv.create(cfg)
    case = model_lib.case_from_object("box", (0.07, 0.065, 0.18), 0.3)
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0), case)
    text = jax.jit(env.step).lower(state, jnp.zeros(9)).as_text()
    return text.count("stablehlo.while")

  none, substeps, period = loops("none"), loops("substeps"), loops("period")
  assert none > substeps > period, (none, substeps, period)


def test_no_recompile_across_stages_and_new_cases(episode):
  env, step, reset, params, cases, history = episode
  # The same compiled step ran states in every stage; a new batch of cases needs no recompile either.
  other = jax.tree_util.tree_map(lambda *x: jnp.stack(x), model_lib.case_from_object("sphere", (0.07, 0, 0), 0.2),
                                 model_lib.case_from_object("box", (0.05, 0.09, 0.2), 0.4))
  s = reset(jax.random.split(jax.random.PRNGKey(3), 2), other, params)
  s = step(s, jnp.zeros(9), params)
  assert step._cache_size() == 1 and reset._cache_size() == 1
  assert np.isfinite(np.asarray(s.data.qpos)).all()


def _layout(frameworks, **kw):
  cfg = SensingConfig(framework=frameworks[0], layout_frameworks=tuple(frameworks), **kw)
  return cfg, sensing.layout(cfg)


@pytest.mark.parametrize("frameworks,size", [(("full", "normal", "binary", "none"), 70), (("full", "none"), 70),
                                             (("normal", "binary", "none"), 56), (("binary", "none"), 56)])
def test_padded_observation_holds_each_unpadded_observation(frameworks, size):
  """padded[index_map(f)] == f's own observation exactly, with the same force noise and quantized positions, and every
  other entry is 0; under jit and vmap over a traced per-model framework index."""
  cfg, layout = _layout(frameworks, force_noise_std=2.0, position_quantization=0.01)
  assert layout.obs_size == size
  c = _contacts([1, 1, 0, 1, 0, 1, 1])
  joints = jnp.array([1.5, 0.295, 0.0, 0.6, 3.0, -0.01, np.pi / 4])
  key = jax.random.PRNGKey(5)
  ids = jnp.asarray([SENSING_FRAMEWORKS.index(f) for f in frameworks], jnp.int32)
  padded = np.asarray(jax.jit(jax.vmap(layout.observation, in_axes=(0, None, None, None)))(ids, joints, c, key))
  for f, obs in zip(frameworks, padded):
    ch = sensing.channels(dataclasses.replace(cfg, framework=f))
    want = np.asarray(sensing.observation(ch, joints, c, key))
    idx = layout.index_map(f)
    assert obs.shape == (size,) and idx.shape == want.shape == (ch.obs_size,)
    assert len(set(idx.tolist())) == len(idx) and np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(obs[idx], want)
    rest = np.ones(size, bool)
    rest[idx] = False
    np.testing.assert_array_equal(obs[rest], 0.0)
  # The noise is there (the same draw for every framework) and the positions are quantized.
  exact = sensing.observation(sensing.channels(dataclasses.replace(cfg, framework=frameworks[0], force_noise_std=0.0)),
                              joints, c, key)
  if frameworks[0] in ("full", "normal"):
    assert float(jnp.max(jnp.abs(exact - padded[0]))) > 0


def test_padded_layout_slots():
  _, layout = _layout(("full", "normal", "binary", "none"))
  np.testing.assert_array_equal(layout.index_map("full"), np.arange(70))
  np.testing.assert_array_equal(layout.index_map("none"), np.arange(7))
  blocks = 7 + np.arange(7)[:, None] * 9
  one_force = np.concatenate([np.arange(7), (blocks + np.arange(7)).reshape(-1)])  # normal, position, force slot 0
  np.testing.assert_array_equal(layout.index_map("normal"), one_force)
  np.testing.assert_array_equal(layout.index_map("binary"), one_force)
  # Channel switches apply to every framework of the layout; "none" then still has no channel.
  _, no_pos = _layout(("full", "binary", "none"), positions=False)
  assert no_pos.obs_size == 7 + 7 * 6 and len(no_pos.index_map("binary")) == 7 + 7 * 4
  assert sensing.layout(SensingConfig()) is None
  with pytest.raises(ValueError, match="not in the observation layout"):
    _layout(("binary", "none"))[1].index_map("full")


def test_layout_frameworks_config():
  cfg = config_lib.apply_overrides(config_lib.default_config(sensing="none"),
                                   ["env.sensing.layout_frameworks=full,none"])
  assert cfg.env.sensing.layout_frameworks == ("full", "none")
  assert config_lib.from_json(config_lib.to_json(cfg)) == cfg
  for bad in ("full,nonsense", "full,full,none"):
    with pytest.raises(ValueError, match=r"env.sensing.layout_frameworks must hold distinct values from"):
      config_lib.apply_overrides(config_lib.default_config(), [f"env.sensing.layout_frameworks={bad}"])
  with pytest.raises(ValueError, match=r"layout_frameworks must be empty or hold env.sensing.framework \('full'\)"):
    config_lib.apply_overrides(config_lib.default_config(), ["env.sensing.layout_frameworks=normal,none"])


def test_padded_env_sizes_and_params():
  """An env with layout_frameworks observes the padded layout; without, sizes and params are as before."""
  plain = env_lib.GraspEnv.create(config_lib.default_config(sensing="none"))
  assert plain.observation_size == 7 and plain.observation_maps is None
  assert int(plain.default_params().sensing_framework) == SENSING_FRAMEWORKS.index("none")
  with pytest.raises(ValueError, match="needs a padded observation"):
    plain.make_params(sensing_framework="full")
  cfg = config_lib.apply_overrides(config_lib.default_config(), ["env.sensing.layout_frameworks=full,normal,none"])
  env = env_lib.GraspEnv.create(cfg)
  assert env.observation_size == 70
  assert [len(m) for m in env.observation_maps] == [70, 56, 7]
  p = env.make_params("beta", "none")
  assert tuple(map(float, p.reward)) == (0.0, 0.0, 1.0, 1.0) and int(p.sensing_framework) == 3
  assert int(env.observation_variant(p)) == 2 and int(env.observation_variant(None)) == 0
  with pytest.raises(ValueError, match="not in the observation layout"):
    env.make_params(sensing_framework="binary")


def test_reward_window_must_hold_a_sample():
  with pytest.raises(ValueError, match=r"env.reward.window_fraction must be a number in \[0.05, 1\]"):
    config_lib.apply_overrides(config_lib.default_config(), ["env.reward.window_fraction=0.01"])
