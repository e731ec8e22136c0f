"""SAC training core on a tiny toy env (CPU, tiny sizes): learning, seed batching, resume, masking, logs, checkpoints.

Compiled functions are shared through module fixtures: one model-batched init and run_chunk (3 seeds), one
unbatched ``train`` and two small rollout programs.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

if not jax.config.jax_compilation_cache_dir:
  jax.config.update("jax_compilation_cache_dir",
                    os.environ.get("MJX_GRASP_JAX_CACHE", os.path.expanduser("~/.cache/mjx_grasp/jax")))

sys.path.insert(0, os.path.dirname(__file__))
from toy_env import ToyEnv  # noqa: E402

from mjx_grasp import rollout  # noqa: E402
from mjx_grasp import train as T  # noqa: E402
from mjx_grasp.config import SACConfig  # noqa: E402

NUM_SEEDS = 3
CHUNK = 64  # iterations per chunk; a run is 2 chunks
REWARD_SCALES = (1.0, 2.0, 1.0)  # a per-model env param, forwarded through the vmapped env_params path
BUDGET = 400  # policy steps per model

# Every toy episode starts with one non-acting reset step, so 100 policy iterations take more than 100 iterations.
CFG = SACConfig(
    learning_rate=1e-3, batch_size=16, discounting=0.9, tau=0.01, entropy_coef=0.01, hidden_layers=(16, 16),
    num_envs=4, grad_steps_per_iter=8, learning_starts=32, total_env_steps=BUDGET, replay_size=512,
    max_iterations=2 * CHUNK)


def _toy_env(**kw):
  return ToyEnv(uses_params=True, reset_steps=1, invalid_prob=0.05, **kw)


@pytest.fixture(scope="module")
def setup():
  env = _toy_env()
  fns = T.make_train(env, CFG)
  batched = T.make_batched(fns)
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(NUM_SEEDS))
  params = {"reward_scale": jnp.asarray(REWARD_SCALES, jnp.float32)}
  return env, fns, batched, keys, params


@pytest.fixture(scope="module")
def run(setup, tmp_path_factory):
  """Two chunks of the batched run, with a checkpoint written after the first one."""
  env, fns, batched, keys, params = setup
  state0 = batched.init(keys, params)
  state1, log1 = batched.run_chunk(state0, CHUNK, params)
  ckpt = tmp_path_factory.mktemp("ckpt") / "chunk1"
  meta = {"sac": dataclasses.asdict(CFG), "seeds": list(range(NUM_SEEDS)), "chunk": 1}
  T.save_checkpoint(ckpt, state1, meta)
  like = jax.eval_shape(batched.init, keys, params)
  state2, log2 = batched.run_chunk(state1, CHUNK, params)  # state1 is donated from here on
  return {"final": state2, "logs": [log1, log2], "ckpt": ckpt, "meta": meta, "like": like}


def _evaluate(env, fns, policy_params, key, params, num_episodes=64):
  """Per model, mean return and lift rate of finite episodes from fresh cases, for the deterministic policy and for
  uniform random actions on the same cases (one compiled program for both)."""

  def one_model(pp, k, p):
    k_reset, k_act = jax.random.split(k)
    states = rollout.reset_envs(env, k_reset, num_episodes, p)

    def episode(random):
      def body(carry, k_step):
        s, fin = carry
        if random:
          a = jax.random.uniform(k_step, (num_episodes, env.action_size), minval=-1.0, maxval=1.0)
        else:
          a = fns.policy_fn(pp, s.obs, deterministic=True)
        s2 = jax.vmap(lambda s_, a_: env.step(s_, a_, p))(s, a)
        s2 = rollout.where_envs(fin, s, s2)  # finished episodes stay frozen
        return (s2, fin | s2.done | s2.nonfinite), None

      keys = jax.random.split(k_act, env.reset_steps + env.max_steps)
      (s, _), _ = jax.lax.scan(body, (states, jnp.zeros(num_episodes, bool)), keys)
      ok = ~s.nonfinite & ~s.invalid
      return jnp.sum(jnp.where(ok, s.episode_return, 0.0)) / jnp.sum(ok), jnp.sum(s.lift_success & ok) / jnp.sum(ok)

    return episode(False), episode(True)

  return jax.tree_util.tree_map(np.asarray, jax.jit(jax.vmap(one_model))(policy_params, key, params))


def test_sac_learns_toy_task(setup, run):
  env, fns, _, _, params = setup
  final = run["final"]
  eval_keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(NUM_SEEDS) + 1000)
  (learned, lift), (rand, rand_lift) = _evaluate(env, fns, final.policy_params, eval_keys, params)
  scales = np.asarray(REWARD_SCALES)
  # Random actions earn about 0 (progress averages out, arrival is rare); a reaching policy earns about
  # scale * (initial distance + 1).
  assert np.all(learned > rand + 0.6 * scales), (learned, rand)
  assert np.all(lift > rand_lift + 0.2), (lift, rand_lift)
  assert np.all(np.isfinite(np.asarray(run["logs"][1].critic_loss)))
  # The protocol's counters: exactly the budget of policy steps, then nothing; a block of gradient steps per
  # num_envs policy steps once learning_starts transitions are stored (about 8 blocks are due before that).
  logs = run["logs"]
  assert fns.budget == BUDGET and np.all(np.asarray(final.env_steps) == BUDGET)
  assert np.all(sum(np.asarray(l.policy_step).sum(axis=(1, 2)) for l in logs) == BUDGET)
  blocks = sum(np.asarray(l.learned).sum(axis=1) for l in logs)
  np.testing.assert_array_equal(np.asarray(final.grad_steps), blocks * CFG.grad_steps_per_iter)
  assert np.all((blocks >= BUDGET // CFG.num_envs - 10) & (blocks <= BUDGET // CFG.num_envs - 7)), blocks
  # The second chunk stops after the iteration in which the last model spent its budget (before the cap of
  # 2 * CHUNK); the rows of the iterations it did not run are zeros: nothing stepped, stored, learned or ended.
  policy = np.concatenate([np.asarray(l.policy_step) for l in logs], axis=1)  # (M, 2 * CHUNK, E)
  last = int(np.flatnonzero(policy.any(axis=(0, 2)))[-1]) + 1
  assert CHUNK < last < 2 * CHUNK
  assert np.all(np.asarray(final.iteration) == last)
  tail = slice(last - CHUNK, None)
  for field in (logs[1].active, logs[1].stored, logs[1].learned, logs[1].episode.done):
    assert not np.asarray(field)[:, tail].any()
  # A model that spent its budget before the others neither stores nor learns in the iterations that follow.
  first = [int(np.flatnonzero(policy[k].any(axis=1))[-1]) + 1 for k in range(NUM_SEEDS)]
  stored = np.concatenate([np.asarray(l.stored) for l in logs], axis=1)
  learned = np.concatenate([np.asarray(l.learned) for l in logs], axis=1)
  for k in range(NUM_SEEDS):
    assert not stored[k, first[k]:].any() and not learned[k, first[k]:].any()


def test_seed_alone_equals_seed_in_batch(setup, run):
  env, fns, _, keys, params = setup
  k = 1
  alone, log_alone = jax.jit(fns.train)(keys[k], jax.tree_util.tree_map(lambda x: x[k], params))
  batched = jax.tree_util.tree_map(lambda x: x[k], run["final"])
  for name in ("policy_params", "q_params", "target_q_params"):
    jax.tree_util.tree_map(
        lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5),
        getattr(alone, name), getattr(batched, name))
  done_batched = np.concatenate([np.asarray(l.episode.done[k]) for l in run["logs"]])
  np.testing.assert_array_equal(np.asarray(log_alone.episode.done), done_batched)
  assert int(alone.buffer_state.insert_position) == int(batched.buffer_state.insert_position)


def _trains_as_the_module_run(batched, keys, params, run):
  """Two chunks of ``batched`` give the module run's networks, optimizer states, buffer keys, gradient-step counts,
  learning flags and losses; returns the number of models due in each iteration."""
  ts, logs = batched.init(keys, params), []
  for _ in range(2):
    ts, log = batched.run_chunk(ts, CHUNK, params)
    logs.append(log)
  for name in ("policy_params", "q_params", "target_q_params", "policy_opt_state", "q_opt_state"):
    jax.tree_util.tree_map(
        lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6),
        getattr(ts, name), getattr(run["final"], name))
  np.testing.assert_array_equal(np.asarray(ts.buffer_state.key), np.asarray(run["final"].buffer_state.key))
  np.testing.assert_array_equal(np.asarray(ts.grad_steps), np.asarray(run["final"].grad_steps))
  for a, b in zip(logs, run["logs"]):
    np.testing.assert_array_equal(np.asarray(a.learned), np.asarray(b.learned))
    np.testing.assert_allclose(np.asarray(a.critic_loss), np.asarray(b.critic_loss), rtol=1e-5, atol=1e-6)
  return np.concatenate([np.asarray(l.learned).sum(axis=0) for l in logs])


@pytest.mark.parametrize("capacity", [0.3, 0.5])
def test_learning_fewer_models_at_once_trains_the_same_models(setup, run, capacity):
  """With learn_capacity < 1 an iteration computes the learning blocks of at most K models when no more are due
  (gathered, stepped, scattered back), all M when more are, none when none is: every path trains each model as the
  plain select over all M does (the module's run, K = M = 3)."""
  env, _, _, keys, params = setup
  cfg = dataclasses.replace(CFG, learn_capacity=capacity)
  k = T.learn_capacity(cfg, NUM_SEEDS)
  assert k < NUM_SEEDS == T.learn_capacity(CFG, NUM_SEEDS)
  batched = T.make_batched(T.make_train(env, cfg))
  due = _trains_as_the_module_run(batched, keys, params, run)
  # Every path ran: iterations with no model due, with 1..K due (gathered) and with more than K (all M).
  assert (due == 0).any() and ((due >= 1) & (due <= k)).any() and (due > k).any(), np.bincount(due)


def test_learning_tiers_train_the_same_models(setup, run, monkeypatch):
  """With two gathered tiers (the sweep's small tier for the end of training below its capacity K), every iteration
  takes the smallest tier that holds its due models, and each path trains each model as the plain select does."""
  env, _, _, keys, params = setup
  monkeypatch.setattr(T, "learn_capacities", lambda sac_cfg, m: (1, 2))
  batched = T.make_batched(T.make_train(env, CFG))
  due = _trains_as_the_module_run(batched, keys, params, run)
  assert set(np.unique(due)) == {0, 1, 2, 3}, np.bincount(due)  # nobody, each tier, everyone


def test_learning_tiers_of_the_paper_protocol():
  caps = lambda c, m: T.learn_capacities(dataclasses.replace(CFG, learn_capacity=c), m)
  assert caps(0.8, 280) == (28, 224)  # 280 models: a small tier for the end of training
  assert caps(1.0, 280) == ()  # every iteration computes all blocks
  assert caps(0.8, 16) == (13,) and caps(0.5, 6) == (3,)  # too few models for a second tier


@pytest.mark.parametrize("capacity", [1.0, 0.5])
def test_learning_blocks_never_copy_the_queues_per_model(capacity):
  """The compiled chunk's working memory stays below one copy of all models' replay queues, on every learning path:
  a block that reads its model's rows from the shared queues must not see them broadcast to every model (M copies of
  all M queues: 1.1 TB for the paper's 280 models)."""
  models = 6
  cfg = dataclasses.replace(CFG, replay_size=16384, learn_capacity=capacity)
  batched = T.make_batched(T.make_train(_toy_env(), cfg))
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(models))
  params = {"reward_scale": jnp.ones((models,), jnp.float32)}
  state = jax.eval_shape(batched.init, keys, params)
  queues = state.buffer_state.data.size * state.buffer_state.data.dtype.itemsize
  assert queues >= 16384 * models * 4  # the queues dominate the state of these tiny networks
  mem = batched.run_chunk.lower(state, 2, params).compile().memory_analysis()
  assert mem is not None and mem.temp_size_in_bytes < queues, (mem.temp_size_in_bytes, queues)


def test_replay_insert_without_roll_equals_brax_queue(setup, run):
  """A queue of budget + num_envs rows is written by a plain update (brax's roll of a full queue cannot happen);
  one row smaller, brax's own insert runs, and it rolls only once the whole budget is stored, after the last
  gradient step. Both train the same models, and store the same rows."""
  env, _, _, keys, params = setup
  assert CFG.replay_size >= BUDGET + CFG.num_envs  # the module's run takes the plain update
  small = dataclasses.replace(CFG, replay_size=BUDGET + CFG.num_envs - 1)
  batched = T.make_batched(T.make_train(env, small))
  ts = batched.init(keys, params)
  for _ in range(2):
    ts, _ = batched.run_chunk(ts, CHUNK, params)
  for name in ("policy_params", "q_params", "target_q_params"):
    jax.tree_util.tree_map(
        lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6),
        getattr(ts, name), getattr(run["final"], name))
  np.testing.assert_array_equal(np.asarray(ts.env_steps), np.asarray(run["final"].env_steps))
  np.testing.assert_array_equal(np.asarray(ts.grad_steps), np.asarray(run["final"].grad_steps))
  pos = np.asarray(run["final"].buffer_state.insert_position)
  np.testing.assert_array_equal(np.asarray(ts.buffer_state.insert_position), pos)
  fast, brax_q = np.asarray(run["final"].buffer_state.data), np.asarray(ts.buffer_state.data)
  for k, p in enumerate(pos):
    if p < BUDGET:  # brax's queue has not rolled: the same rows in the same places
      np.testing.assert_array_equal(brax_q[k, :p], fast[k, :p])
  assert np.any(pos < BUDGET)  # the comparison above ran for some model


def test_resume_from_checkpoint_equals_uninterrupted(setup, run):
  _, _, batched, _, params = setup
  restored, meta = T.load_checkpoint(run["ckpt"], run["like"], expected_meta={"sac": CFG})
  assert meta == json.loads(json.dumps(run["meta"]))  # stored as JSON: tuples come back as lists
  compiled = batched.run_chunk._cache_size()
  resumed, log2 = batched.run_chunk(restored, CHUNK, params)
  # The restored state is placed like a fresh one, so the chunk function is reused, not compiled again.
  assert batched.run_chunk._cache_size() == compiled
  jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)),
                         resumed, run["final"])
  jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)),
                         log2, run["logs"][1])


def test_nonfinite_transitions_never_enter_buffer(run):
  final, logs = run["final"], run["logs"]
  stored = sum(np.asarray(l.stored).sum(axis=(1, 2)) for l in logs)
  nonfinite = sum(np.asarray(l.episode.nonfinite).sum(axis=(1, 2)) for l in logs)
  assert nonfinite.sum() > 0, "the toy env should have produced non-finite episodes"
  insert = np.asarray(final.buffer_state.insert_position)
  np.testing.assert_array_equal(insert, stored)
  # Each non-finite episode loses exactly its blow-up transition.
  np.testing.assert_array_equal(np.asarray(final.env_steps) - insert, nonfinite)
  data = np.asarray(final.buffer_state.data)
  obs_size = ToyEnv.observation_size
  for m in range(NUM_SEEDS):
    rows = data[m, : insert[m]]
    assert np.all(np.isfinite(rows))
    # Reset-phase (non-acting) steps move nothing; none of them may be stored as a transition.
    assert not np.any(np.all(rows[:, :obs_size] == rows[:, -obs_size:], axis=1))
  # No step outside the policy steps is stored.
  assert not any((np.asarray(l.stored) & ~np.asarray(l.policy_step)).any() for l in logs)


def test_episode_rows_match_done_flags(run):
  logs = run["logs"]
  names = ["eps_delta", "beta", "eps_delta"]
  rows = T.episode_rows(logs, seed_ids=[0, 1, 2], config_names=names)
  num_done = sum(int(np.asarray(l.episode.done).sum()) for l in logs)
  assert len(rows) == num_done > 0
  for m in range(NUM_SEEDS):
    mine = [r for r in rows if r["seed"] == m]
    assert [r["episode"] for r in mine] == list(range(len(mine)))
    assert all(r["config"] == names[m] for r in mine)
    steps = [r["env_step"] for r in mine]
    assert steps == sorted(steps) and 0 < steps[0] and steps[-1] <= CFG.total_env_steps
  assert {r["object_type"] for r in rows} == {0, 1, 2}
  bad = [r for r in rows if r["nonfinite"]]
  assert bad and not any(r["lift_success"] or r["hold_success"] for r in bad)
  invalid = [r for r in rows if r["invalid"]]
  assert invalid and all(r["length"] == 0 and not r["lift_success"] for r in invalid)
  good = [r for r in rows if not (r["nonfinite"] or r["invalid"])]
  assert all(np.isfinite(r["return"]) and 1 <= r["length"] <= 10 for r in good)
  assert all(r["hold_success"] <= r["lift_success"] for r in good)


def test_mismatched_checkpoint_raises(setup, run):
  env, fns, batched, keys, params = setup
  other = T.make_batched(T.make_train(env, dataclasses.replace(CFG, hidden_layers=(8, 8))))
  with pytest.raises(ValueError, match="does not match"):
    T.load_checkpoint(run["ckpt"], jax.eval_shape(other.init, keys, params))
  two = jax.tree_util.tree_map(lambda x: x[:2], (keys, params))
  with pytest.raises(ValueError, match="does not match"):
    T.load_checkpoint(run["ckpt"], jax.eval_shape(batched.init, *two))
  with pytest.raises(ValueError, match="learning_rate"):
    T.load_checkpoint(run["ckpt"], run["like"], expected_meta={"sac": dataclasses.replace(CFG, learning_rate=0.1)})
  with pytest.raises(FileNotFoundError):
    T.load_checkpoint(run["ckpt"].parent / "missing", run["like"])


def _scan_rollout(env, num_envs, num_steps, max_resets):
  """Jitted random-action rollout returning, per step, the states before/after, the transitions and the states the
  env alone would have reached (for the terminal-observation check)."""

  def go(key):
    k0, k_steps = jax.random.split(key)
    p = env.default_params()
    states = rollout.reset_envs(env, k0, num_envs, p)

    def body(s, k):
      k_a, k_r = jax.random.split(k)
      a = jax.random.uniform(k_a, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
      plain = jax.vmap(lambda s_, a_: env.step(s_, a_, p))(s, a)
      s2, tr = rollout.step_envs(env, s, a, k_r, p, max_resets=max_resets)
      return s2, (s, s2, tr, plain)

    _, out = jax.lax.scan(body, states, jax.random.split(k_steps, num_steps))
    return out

  return jax.jit(go)(jax.random.PRNGKey(7))


def test_step_envs_resets_to_fresh_cases():
  env = ToyEnv(uses_params=True, blowup_prob=0.2)
  before, after, tr, plain = jax.tree_util.tree_map(np.asarray, _scan_rollout(env, 4, 40, None))
  ended = tr.episode.done
  assert ended.sum() >= 8
  # No env ever waits, and every episode starts from a never-seen case.
  assert tr.active.all()
  targets = [tuple(t) for t in before.target.reshape(-1, 2)[before.step_count.reshape(-1) == 0]]
  starts = {t for t in targets}
  assert len(starts) == len(targets) == 4 + ended.sum() - ended[-1].sum()
  # next_obs at an episode end is the finished episode's final observation, not the reset one.
  valid = tr.valid
  np.testing.assert_allclose(tr.next_obs[valid], plain.obs[valid])
  fin = valid & ended
  assert fin.any() and not np.allclose(tr.next_obs[fin], after.obs[fin])
  np.testing.assert_array_equal(tr.discount[valid], np.where(plain.done[valid], 0.0, 1.0))
  # Non-finite steps are flagged, not valid, and carry no NaN.
  assert (tr.episode.nonfinite & ~tr.valid).sum() == tr.episode.nonfinite.sum() > 0
  assert np.all(np.isfinite(tr.next_obs)) and np.all(np.isfinite(tr.reward))


def test_step_envs_caps_resets_per_step():
  env = ToyEnv(uses_params=True, reset_steps=2, invalid_prob=0.3)
  before, after, tr, _ = jax.tree_util.tree_map(np.asarray, _scan_rollout(env, 4, 40, 1))
  pending_before = before.done | before.nonfinite
  pending_after = after.done | after.nonfinite
  fresh = (after.phase == 0) & (after.step_count == 0) & ~pending_after
  assert fresh.sum(axis=1).max() <= 1  # at most one reset per step
  assert pending_before.any(), "the cap should have made an env wait"
  # A waiting env is not stepped, yields no transition and no second episode record.
  np.testing.assert_array_equal(tr.active, ~pending_before)
  assert not (tr.valid & pending_before).any() and not (tr.episode.done & pending_before).any()
  # Every ended episode is eventually reset exactly once (or still waits at the end).
  assert tr.episode.done.sum() == fresh.sum() + pending_after[-1].sum()
  # Reset-phase steps are stepped but are no policy steps, so they never become transitions.
  np.testing.assert_array_equal(tr.policy_step, tr.active & before.acting)
  assert (tr.active & ~before.acting).any() and not (tr.valid & ~tr.policy_step).any()
  inv = tr.episode.invalid
  assert inv.any() and not (tr.episode.lift_success & inv).any() and (tr.episode.length[inv] == 0).all()


def test_env_without_params_traces():
  # Tracing only (no compile): the env_params=None path through make_batched and the rollout.
  env = ToyEnv(uses_params=False)
  batched = T.make_batched(T.make_train(env, CFG))
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(2))
  state = jax.eval_shape(batched.init, keys)
  out, log = jax.eval_shape(batched.run_chunk, state, 3)
  assert log.episode.done.shape == (2, 3, CFG.num_envs)
  assert out.buffer_state.data.shape[:2] == (2, CFG.replay_size)


def test_invalid_config_names_field():
  with pytest.raises(ValueError, match="sac.replay_size"):
    T.make_train(ToyEnv(), dataclasses.replace(CFG, replay_size=2))
  for bad in (0.0, 1.5):
    with pytest.raises(ValueError, match=r"sac.learn_capacity must be in \(0, 1\]"):
      T.make_train(ToyEnv(), dataclasses.replace(CFG, learn_capacity=bad))
  assert [T.learn_capacity(dataclasses.replace(CFG, learn_capacity=c), 280) for c in (0.8, 1.0, 1e-6)] == [224, 280, 1]


def test_env_groups_step_each_group_with_its_own_env():
  """EnvGroups: each group's rows are stepped and reset by its own env, exactly as that env alone would."""
  short, long = ToyEnv(uses_params=True, max_steps=3), ToyEnv(uses_params=True, max_steps=10, speed=0.1)
  groups = rollout.EnvGroups([short, long], rollout.split_sizes(5, 2))
  assert groups.sizes == (3, 2) and groups.num_envs == 5
  params = ToyEnv.default_params()
  key = jax.random.PRNGKey(3)
  states = rollout.reset_envs(groups, key, 5, params)
  assert isinstance(states, tuple) and rollout.observations(states).shape == (5, 4)
  # Each group's envs start from its own keys of the one split, as in an ungrouped batch of 5.
  alone = rollout.reset_envs(short, key, 5, params)
  np.testing.assert_array_equal(np.asarray(states[0].target), np.asarray(alone.target)[:3])
  actions = jax.random.uniform(jax.random.PRNGKey(4), (5, 2), minval=-1.0, maxval=1.0)
  for t in range(8):
    k = jax.random.PRNGKey(100 + t)
    nxt, tr = rollout.step_envs(groups, states, actions, k, params)
    for g, (env, (lo, hi)) in enumerate(zip(groups.envs, groups.bounds())):
      ref_states, ref_tr = rollout.step_envs(env, states[g], actions[lo:hi], jax.random.fold_in(k, g), params)
      jax.tree_util.tree_map(np.testing.assert_array_equal, nxt[g], ref_states)
      jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(np.asarray(a)[lo:hi], b), tr, ref_tr)
    np.testing.assert_array_equal(np.asarray(rollout.acting_mask(nxt)),
                                  np.concatenate([np.asarray(rollout.acting_mask(s)) for s in nxt]))
    states = nxt
  # The two groups really are different envs: only the short one ends episodes at 3 steps.
  assert int(jnp.max(states[0].step_count)) <= 3


def test_training_on_env_groups():
  groups = rollout.EnvGroups([_toy_env(max_steps=4), _toy_env()], rollout.split_sizes(CFG.num_envs, 2))
  fns = T.make_train(groups, dataclasses.replace(CFG, max_iterations=24))
  state = fns.init(jax.random.PRNGKey(0), ToyEnv.default_params())
  state, log = jax.jit(fns.run_chunk, static_argnums=1)(state, 24, ToyEnv.default_params())
  assert isinstance(state.env_states, tuple) and len(state.env_states) == 2
  assert int(state.env_steps) > 0 and int(state.grad_steps) > 0
  assert log.episode.done.shape == (24, CFG.num_envs) and bool(jnp.any(log.episode.done))


def test_env_groups_are_checked():
  with pytest.raises(ValueError, match="disagree on observation_size"):
    other = ToyEnv()
    other.observation_size = 5
    rollout.EnvGroups([ToyEnv(), other], (2, 2))
  with pytest.raises(ValueError, match="one size >= 1 per env"):
    rollout.EnvGroups([ToyEnv()], (0,))
  with pytest.raises(ValueError, match=r"num_envs \(2\) must be at least the number of groups \(3\)"):
    rollout.split_sizes(2, 3)
  with pytest.raises(ValueError, match=r"num_envs \(5\) must equal the groups' total 4"):
    rollout.reset_envs(rollout.EnvGroups([ToyEnv(), ToyEnv()], (2, 2)), jax.random.PRNGKey(0), 5)


def _first_kernels(params):
  """The first-layer kernels of the actor and of each critic: (policy, [critic, ...])."""
  p = params["params"]
  if "MLP_0" in p:
    return [p[k]["hidden_0"]["kernel"] for k in sorted(p)]
  return p["hidden_0"]["kernel"]


def test_padded_observation_trains_as_its_unpadded_network():
  """A model that observes part of a padded observation (the toy env's variant 1 reads 0 for ``pos``) starts from the
  networks of its own 2 inputs, its other first-layer rows stay exactly 0 through real gradient steps, and it trains
  as the model of the unpadded 2-value observation does, to float rounding."""
  cfg = dataclasses.replace(CFG, max_iterations=24)
  padded, small = _toy_env(padded=True), _toy_env(observe_pos=False)
  fns, fns_small = T.make_train(padded, cfg), T.make_train(small, cfg)
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(2) + 11)
  params = {"reward_scale": jnp.ones(2, jnp.float32), "variant": jnp.asarray([0, 1], jnp.int32)}
  batched = T.make_batched(fns)
  state0 = batched.init(keys, params)
  host0 = jax.tree_util.tree_map(np.array, (state0.policy_params, state0.q_params, state0.target_q_params))
  one = {"reward_scale": jnp.float32(1.0), "variant": jnp.int32(1)}
  alone0 = jax.jit(fns_small.init)(keys[1], one)
  plain0 = jax.jit(T.make_train(_toy_env(), cfg).init)(keys[0], {"reward_scale": jnp.float32(1.0)})
  act = ToyEnv.action_size
  for name, got in zip(("policy_params", "q_params"), host0):
    # Variant 0 observes everything: its networks are the plain ones of the 4-value observation.
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(a[0], b), got, getattr(plain0, name))
    # Variant 1: the very networks of the 2-value observation, their first-layer rows at the observed positions.
    want, have = _first_kernels(getattr(alone0, name)), _first_kernels(got)
    for w, h in (zip(want, have) if name == "q_params" else [(want, have)]):
      h, w = h[1], np.asarray(w)
      np.testing.assert_array_equal(h[:2], w[:2])
      np.testing.assert_array_equal(h[2:4], 0.0)
      np.testing.assert_array_equal(h[4:], w[2:])  # the critics' action inputs
      assert h.shape[0] == 4 + (act if name == "q_params" else 0)

  state, _ = batched.run_chunk(state0, 24, params)
  alone, _ = jax.jit(fns_small.run_chunk, static_argnums=1)(alone0, 24, one)
  assert int(alone.grad_steps) > 0 and int(state.grad_steps[1]) == int(alone.grad_steps)
  assert int(state.episodes[1]) == int(alone.episodes)
  listed = lambda k: k if isinstance(k, list) else [k]
  for name, tree0 in zip(("policy_params", "q_params", "target_q_params"), host0):
    tree = getattr(state, name)
    start = listed(_first_kernels(tree0))
    for k, k0 in zip(listed(_first_kernels(tree)), start):
      k = np.asarray(k)
      np.testing.assert_array_equal(k[1, 2:4], 0.0)
      assert np.any(k[0, 2:4] != k0[0, 2:4]), "the model that observes pos learned on those rows"
    # Variant 1 learned what the unpadded model learned (its padded rows removed).
    small_tree = jax.tree_util.tree_map(lambda x: np.asarray(x)[1], tree)
    ref = jax.tree_util.tree_map(np.asarray, getattr(alone, name))

    def strip(s, r):
      if s.shape == r.shape:
        return s
      return np.concatenate([s[:2], s[4:]])

    jax.tree_util.tree_map(lambda s, r: np.testing.assert_allclose(strip(s, r), r, rtol=1e-4, atol=1e-5),
                           small_tree, ref)
  # Adam never moved the padded rows: their moments are 0 too.
  for opt, rows in ((state.policy_opt_state, 4), (state.q_opt_state, 4 + act)):
    firsts = [np.asarray(x) for x in jax.tree_util.tree_leaves(opt) if np.ndim(x) == 3 and np.shape(x)[1] == rows]
    assert len(firsts) == (2 if rows == 4 else 4)  # mu and nu of each first-layer kernel
    for leaf in firsts:
      np.testing.assert_array_equal(leaf[1, 2:4], 0.0)


def test_padded_init_keeps_each_frameworks_fan_in():
  """brax's SAC networks draw kernels lecun-uniform, U(-sqrt(3 / fan_in), sqrt(3 / fan_in)), so a padded first layer
  would start narrower than its model's own. A "none" model of the paper's padded layout (70 values, of which it
  observes 7) starts from the networks of its 7 inputs, drawn from the same keys: fan-in 7 for the actor and 7 + 9 for
  the critics, zeros in the other rows, and the same outputs on its padded observations; a "full" model keeps the
  70-input networks."""
  from mjx_grasp import sensing
  from mjx_grasp.config import SensingConfig
  from mjx_grasp.types import SENSING_FRAMEWORKS

  layout = sensing.layout(SensingConfig(layout_frameworks=SENSING_FRAMEWORKS))

  class Padded:
    observation_size, action_size = layout.obs_size, 9
    observation_maps = tuple(layout.index_map(f) for f in layout.frameworks)

    def observation_variant(self, params):
      return layout.variant(params)

  sac = SACConfig()
  fns = T.make_train(Padded(), sac)
  k_policy = jax.random.split(jax.random.PRNGKey(3), 2)
  k_q = jax.random.split(jax.random.PRNGKey(4), 2)
  ids = jnp.asarray([SENSING_FRAMEWORKS.index("full"), SENSING_FRAMEWORKS.index("none")], jnp.int32)
  policy, q = jax.tree_util.tree_map(np.asarray, jax.jit(jax.vmap(fns.init_networks))(k_policy, k_q, ids))
  small, full = T.make_networks(7, 9, sac), T.make_networks(70, 9, sac)
  ps, qs = small.policy_network.init(k_policy[1]), small.q_network.init(k_q[1])
  # The full model: the plain networks of 70 inputs.
  jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(a[0], b), policy,
                         full.policy_network.init(k_policy[0]))
  bound = lambda fan_in: np.sqrt(3.0 / fan_in)
  w = policy["params"]["hidden_0"]["kernel"]
  assert bound(70) * 0.99 < np.abs(w[0]).max() <= bound(70)
  # The none model: fan-in 7 (actor) and 16 (critics) on its rows, 0 elsewhere, the same draws as its own network.
  assert bound(7) * 0.99 < np.abs(w[1, :7]).max() <= bound(7)
  np.testing.assert_allclose(w[1, :7].std(), bound(7) / np.sqrt(3.0), rtol=0.05)
  np.testing.assert_array_equal(w[1, 7:], 0.0)
  np.testing.assert_array_equal(w[1, :7], ps["params"]["hidden_0"]["kernel"])
  for critic in ("MLP_0", "MLP_1"):
    wq = q["params"][critic]["hidden_0"]["kernel"][1]
    used = np.r_[0:7, 70:79]
    assert bound(16) * 0.99 < np.abs(wq[used]).max() <= bound(16)
    np.testing.assert_array_equal(wq[7:70], 0.0)
    np.testing.assert_array_equal(wq[used], qs["params"][critic]["hidden_0"]["kernel"])
  # Outputs on padded observations (0 off the model's entries) equal the 7-input networks' on its own observation.
  obs = np.array(jax.random.uniform(jax.random.PRNGKey(5), (16, 70)))
  obs[:, 7:] = 0.0
  act = np.asarray(jax.random.uniform(jax.random.PRNGKey(6), (16, 9), minval=-1.0, maxval=1.0))
  mine = lambda tree: jax.tree_util.tree_map(lambda x: x[1], tree)
  np.testing.assert_allclose(full.policy_network.apply(None, mine(policy), obs),
                             small.policy_network.apply(None, ps, obs[:, :7]), rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(full.q_network.apply(None, mine(q), obs, act),
                             small.q_network.apply(None, qs, obs[:, :7], act), rtol=1e-5, atol=1e-6)
