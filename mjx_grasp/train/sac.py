"""One model's SAC iteration and chunk loop (``make_train``: acting, storing, the learning block, the log row),
composed of the replay queue (``replay``) and the learner (``learner``); their model-batched jitted versions
(``make_batched``)."""

from __future__ import annotations

import functools
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
from brax.training.agents.sac import networks as sac_networks

from mjx_grasp import rollout
from mjx_grasp.config import SACConfig
from mjx_grasp.train.networks import embed_inputs, make_networks, make_policy_fn
from mjx_grasp.train.learner import Learner
from mjx_grasp.train.protocol import finished, learn_capacities, num_iterations, step_budget, validate
from mjx_grasp.train.replay import Replay
from mjx_grasp.train.shards import per_device
from mjx_grasp.train.state import (SCOPE_ACT, SCOPE_LEARN, SCOPE_REPLAY, BatchedTrainFns, EpisodeLog, PyTree, TrainFns,
                                   TrainState)


class Acted(NamedTuple):
  """An iteration up to its learning block (``make_train``'s ``begin``): the state it started from, the next key, the
  stepped envs and their transitions, and per env whether it acted, was active, its policy step index, whether that
  step is in the budget, counted, stored; the model's gradient credit and whether it learns now."""

  ts: TrainState
  key: jax.Array
  env_states: Any
  tr: Any
  acting: jax.Array
  active: jax.Array
  env_step: jax.Array
  in_budget: jax.Array
  counted: jax.Array
  store: jax.Array
  credit: jax.Array
  do_learn: jax.Array


def make_train(env: Any, sac_cfg: SACConfig) -> TrainFns:
  """Build one model's SAC training functions for ``env`` (interface: ``mjx_grasp.rollout``).

  Args:
    env: the env; ``env_params`` given to the returned functions reach ``env.reset``/``env.step`` when the env
      declares ``uses_params = True``. An env with ``observation_maps`` (a padded observation whose models observe
      different parts) has each model's networks start as those of its unpadded observation (``init``).
    sac_cfg: hyperparameters and protocol.

  Returns:
    TrainFns for ONE model (no model axis); jit them, or vmap them with ``make_batched``.
  """
  validate(sac_cfg)
  obs_size, act_size = int(env.observation_size), int(env.action_size)
  num_envs = sac_cfg.num_envs
  max_resets = sac_cfg.resets_per_step or None
  total_iters = num_iterations(sac_cfg)
  budget = step_budget(sac_cfg)
  networks = make_networks(obs_size, act_size, sac_cfg)
  policy_fn = make_policy_fn(networks)
  make_policy = sac_networks.make_inference_fn(networks)

  replay = Replay(obs_size, act_size, sac_cfg, budget)
  learner = Learner(networks, act_size, sac_cfg, replay)
  learn_threshold = max(sac_cfg.learning_starts, 1)

  maps = rollout.observation_maps(env)
  # A padded observation's variants: the networks of each variant's unpadded observation (see init_networks).
  variant_networks = None if maps is None else [make_networks(len(m), act_size, sac_cfg) for m in maps]

  def init_networks(k_policy: jax.Array, k_q: jax.Array, env_params: PyTree = None) -> tuple[PyTree, PyTree]:
    """Initial actor and critic parameters.

    With a padded observation (``observation_maps``) a model starts from the networks of its own unpadded
    observation, drawn from the same keys, with their first-layer rows moved to the positions that the padded
    observation gives those inputs and zeros in the other rows (``embed_inputs``): the very parameters that a model
    of the unpadded observation starts from. Its padded inputs are always 0, so their gradients, Adam's moments and
    hence their first-layer rows stay 0, and the model trains as that unpadded model does (to float rounding).
    """
    policy_params = networks.policy_network.init(k_policy)
    q_params = networks.q_network.init(k_q)
    if maps is None:
      return policy_params, q_params
    variants = [(embed_inputs(n.policy_network.init(k_policy), policy_params, m, obs_size),
                 embed_inputs(n.q_network.init(k_q), q_params, m, obs_size))
                for n, m in zip(variant_networks, maps)]
    if len(variants) == 1:
      return variants[0]
    v = rollout.observation_variant(env, env_params)
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs)[v], *variants)

  def init(key: jax.Array, env_params: PyTree = None) -> TrainState:
    """Fresh TrainState of one model from its (2,) key alone."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
      key = jax.random.key_data(key)  # raw uint32 keys keep the state a plain array pytree (checkpointable)
    k_policy, k_q, k_buffer, k_env, k_run = jax.random.split(key, 5)
    policy_params, q_params = init_networks(k_policy, k_q, env_params)
    return TrainState(
        policy_params=policy_params,
        q_params=q_params,
        target_q_params=q_params,
        policy_opt_state=learner.policy_optimizer.init(policy_params),
        q_opt_state=learner.q_optimizer.init(q_params),
        buffer_state=replay.init(k_buffer),
        env_states=rollout.reset_envs(env, k_env, num_envs, env_params),
        key=k_run,
        env_steps=jnp.zeros((), jnp.int32),
        grad_steps=jnp.zeros((), jnp.int32),
        grad_credit=jnp.zeros((), jnp.int32),
        iteration=jnp.zeros((), jnp.int32),
        episodes=jnp.zeros((), jnp.int32),
    )

  def begin(ts: TrainState, env_params: PyTree):
    """An iteration up to its learning block: act, step the envs, store. Returns (what ``end`` needs, the learner's
    carry, whether this model learns now, the block's key)."""
    key, k_policy, k_random, k_reset, k_learn = jax.random.split(ts.key, 5)
    active = ~rollout.pending_mask(ts.env_states)
    acting = rollout.acting_mask(ts.env_states)
    # A waiting env may hold a non-finite terminal observation; its action is discarded, but keep NaN out anyway.
    obs = jnp.where(active[:, None], rollout.observations(ts.env_states), 0.0)
    with jax.named_scope(SCOPE_ACT):
      policy_actions, _ = make_policy((None, ts.policy_params), deterministic=False)(obs, k_policy)
    random_actions = jax.random.uniform(k_random, (num_envs, act_size), jnp.float32, -1.0, 1.0)
    # 1-based index of each env's policy step in this model's sequence (envs in index order within an iteration).
    env_step = ts.env_steps + jnp.cumsum(acting.astype(jnp.int32))
    warmup = env_step <= sac_cfg.learning_starts
    actions = jnp.where(warmup[:, None], random_actions, policy_actions)

    env_states, tr = rollout.step_envs(env, ts.env_states, actions, k_reset, env_params, max_resets=max_resets)
    # Past the budget a model neither counts, stores, learns nor logs (its envs keep stepping, unused).
    in_budget = jnp.where(acting, env_step <= budget, ts.env_steps < budget)
    counted = acting & in_budget
    store = tr.valid & in_budget
    with jax.named_scope(SCOPE_REPLAY):
      buffer_state = replay.insert(ts.buffer_state, tr, store)

    # Gradient steps are due once per num_envs policy steps (every iteration when every env acts); blocks due before
    # the buffer holds learning_starts transitions are skipped, as SB3 skips its train calls then.
    credit = ts.grad_credit + jnp.sum(counted).astype(jnp.int32)
    due = credit >= num_envs
    credit = jnp.where(due, credit - num_envs, credit)
    do_learn = due & (replay.size(buffer_state) >= learn_threshold) & (sac_cfg.grad_steps_per_iter > 0)
    carry = (ts.policy_params, ts.q_params, ts.target_q_params, ts.policy_opt_state, ts.q_opt_state, buffer_state)
    mid = Acted(ts=ts, key=key, env_states=env_states, tr=tr, acting=acting, active=active, env_step=env_step,
                in_budget=in_budget, counted=counted, store=store, credit=credit, do_learn=do_learn)
    return mid, carry, do_learn, k_learn

  def end(mid: Acted, carry, c_loss, a_loss) -> tuple[TrainState, EpisodeLog]:
    """The rest of an iteration once its learning block (or none) has run: the new TrainState and its log row."""
    ts, key, env_states, tr = mid.ts, mid.key, mid.env_states, mid.tr
    acting, active, env_step, in_budget = mid.acting, mid.active, mid.env_step, mid.in_budget
    counted, store, credit, do_learn = mid.counted, mid.store, mid.credit, mid.do_learn
    policy_params, q_params, target_q_params, p_opt, q_opt, buffer_state = carry

    denom = jnp.maximum(jnp.sum(store), 1).astype(jnp.float32)
    terms_mean = jax.tree_util.tree_map(
        lambda x: jnp.sum(jnp.where(jnp.reshape(store, store.shape + (1,) * (x.ndim - 1)), x, 0), axis=0) / denom,
        tr.reward_terms)
    ep = tr.episode
    done = ep.done & in_budget
    ep = ep.replace(done=done, nonfinite=ep.nonfinite & done, invalid=ep.invalid & done,
                    lift_success=ep.lift_success & done, hold_success=ep.hold_success & done)
    log = EpisodeLog(
        episode=ep, env_step=jnp.where(acting, jnp.minimum(env_step, budget), ts.env_steps).astype(jnp.int32),
        stored=store, policy_step=counted, active=active, critic_loss=c_loss, actor_loss=a_loss, learned=do_learn,
        reward_terms=terms_mean)
    ts = TrainState(
        policy_params=policy_params, q_params=q_params, target_q_params=target_q_params,
        policy_opt_state=p_opt, q_opt_state=q_opt, buffer_state=buffer_state, env_states=env_states, key=key,
        env_steps=ts.env_steps + jnp.sum(counted).astype(jnp.int32),
        grad_steps=ts.grad_steps + jnp.where(do_learn, sac_cfg.grad_steps_per_iter, 0).astype(jnp.int32),
        grad_credit=credit.astype(jnp.int32),
        iteration=ts.iteration + 1,
        episodes=ts.episodes + jnp.sum(done).astype(jnp.int32))
    return ts, log

  def iteration(ts: TrainState, env_params: PyTree) -> tuple[TrainState, EpisodeLog]:
    mid, carry, do_learn, k_learn = begin(ts, env_params)
    # Alone this cond skips the warmup's blocks; under a model vmap it is a select (see models_iteration).
    with jax.named_scope(SCOPE_LEARN):
      carry, c_loss, a_loss = jax.lax.cond(do_learn, learner.learn, learner.skip, carry, k_learn)
    return end(mid, carry, c_loss, a_loss)

  def models_iteration(ts: TrainState, env_params: PyTree, capacities: Sequence[int]
                       ) -> tuple[TrainState, EpisodeLog]:
    """``iteration`` of M models (leading axis of ``ts`` and ``env_params``), their learning blocks computed for the
    smallest tier of ``capacities`` (model counts) that holds the models due (``learn_models``); the same results as
    ``jax.vmap(iteration)``."""
    mid, carry, do_learn, k_learn = jax.vmap(begin)(ts, env_params)
    with jax.named_scope(SCOPE_LEARN):
      carry, c_loss, a_loss = learner.learn_models(carry, do_learn, k_learn, capacities)
    return jax.vmap(end)(mid, carry, c_loss, a_loss)

  def run_chunk(train_state: TrainState, num_iters: int, env_params: PyTree = None):
    """Run ``num_iters`` (static) iterations; returns the new state and the (num_iters, ...) stacked log."""
    return jax.lax.scan(lambda ts, _: iteration(ts, env_params), train_state, None, length=num_iters)

  def train(key: jax.Array, env_params: PyTree = None):
    """A whole run of one model: ``init`` then ``total_iters`` iterations."""
    return run_chunk(init(key, env_params), total_iters, env_params)

  return TrainFns(init=init, run_chunk=run_chunk, train=train, policy_fn=policy_fn, total_iters=total_iters,
                  budget=budget, networks=networks, sac_cfg=sac_cfg, iteration=iteration,
                  init_networks=init_networks, models_iteration=models_iteration)


def make_batched(fns: TrainFns, mesh: jax.sharding.Mesh | None = None) -> BatchedTrainFns:
  """Jit ``fns`` vmapped over a leading model axis (seeds, and configurations with equal shapes).

  ``env_params`` (when given) must carry the same leading (M,) axis as the keys or states. ``run_chunk`` donates its
  input train state so the replay buffers are updated in place.

  Args:
    fns: one model's functions.
    mesh: a one-axis mesh from ``model_mesh``, or None for one device. With a mesh, every argument and result is
      partitioned along its leading model axis (``P(MODEL_AXIS)``): each device holds and steps M / D models, and
      the models never exchange data, so M must be a multiple of the device count D (see ``pad_models``). A model's
      results do not depend on D beyond float rounding of the local batch size.
  """

  def init(keys, env_params=None):
    return per_device(jax.vmap(fns.init), mesh)(keys, env_params)

  def run_chunk(train_state, num_iters, env_params=None):
    return per_device(functools.partial(_run_until_finished, fns, num_iters), mesh)(train_state, env_params)

  def train(keys, env_params=None):
    return per_device(jax.vmap(fns.train), mesh)(keys, env_params)

  return BatchedTrainFns(
      init=jax.jit(init),
      run_chunk=jax.jit(run_chunk, static_argnums=1, donate_argnums=0),
      train=jax.jit(train),
  )


def _run_until_finished(fns: TrainFns, num_iters: int, train_state: TrainState, env_params: PyTree
                        ) -> tuple[TrainState, EpisodeLog]:
  """Up to ``num_iters`` iterations of M vmapped models, stopping once every model has spent its budget.

  Past its budget a model neither counts, stores, learns nor logs, so the iterations after the last model's budget
  is spent would change nothing a run reports; a chunk that ends a group's training (where a few models lag behind
  because more of their env periods went to resets) stops there instead of running to ``num_iters``. The log is
  (M, num_iters, ...) as from a scan; the rows of iterations not run are zeros.
  """
  step = functools.partial(fns.models_iteration,
                           capacities=learn_capacities(fns.sac_cfg, train_state.env_steps.shape[0]))
  row = jax.eval_shape(step, train_state, env_params)[1]
  logs = jax.tree_util.tree_map(lambda s: jnp.zeros((num_iters,) + s.shape, s.dtype), row)

  def cond(carry):
    i, ts, _ = carry
    return (i < num_iters) & ~jnp.all(finished(ts, fns.sac_cfg))

  def body(carry):
    i, ts, logs = carry
    ts, log = step(ts, env_params)
    return i + 1, ts, jax.tree_util.tree_map(lambda a, x: a.at[i].set(x), logs, log)

  _, train_state, logs = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), train_state, logs))
  return train_state, jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, 1), logs)
