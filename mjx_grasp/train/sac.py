"""One model's SAC: acting, the replay buffer, the learner and the chunk loop (``make_train``); their model-batched
jitted versions (``make_batched``)."""

from __future__ import annotations

import functools
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import optax
from brax.training import gradients
from brax.training import replay_buffers
from brax.training import types as brax_types
from brax.training.agents.sac import losses as sac_losses
from brax.training.agents.sac import networks as sac_networks

from mjx_grasp import _mjx_compat, rollout
from mjx_grasp.config import SACConfig
from mjx_grasp.train.networks import embed_inputs, make_networks, make_policy_fn
from mjx_grasp.train.protocol import finished, learn_capacities, num_iterations, step_budget, validate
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

  policy_optimizer = optax.adam(sac_cfg.learning_rate)
  q_optimizer = optax.adam(sac_cfg.learning_rate)
  _, critic_loss, actor_loss = sac_losses.make_losses(
      networks, reward_scaling=sac_cfg.reward_scaling, discounting=sac_cfg.discounting, action_size=act_size)
  critic_update = gradients.gradient_update_fn(critic_loss, q_optimizer, pmap_axis_name=None)
  actor_update = gradients.gradient_update_fn(actor_loss, policy_optimizer, pmap_axis_name=None)
  # Fixed entropy coefficient (OI §5.1: ent_coef = 0.01, not learned), so brax's alpha loss is not used.
  alpha = jnp.asarray(sac_cfg.entropy_coef, jnp.float32)
  tau = sac_cfg.tau

  dummy = brax_types.Transition(
      observation=jnp.zeros((obs_size,), jnp.float32),
      action=jnp.zeros((act_size,), jnp.float32),
      reward=jnp.zeros((), jnp.float32),
      discount=jnp.zeros((), jnp.float32),
      next_observation=jnp.zeros((obs_size,), jnp.float32),
  )
  replay = replay_buffers.UniformSamplingQueue(
      max_replay_size=sac_cfg.replay_size, dummy_data_sample=dummy, sample_batch_size=sac_cfg.batch_size)
  learn_threshold = max(sac_cfg.learning_starts, 1)
  # Rows are stored only within the budget, and an insert writes num_envs rows from the queue's end.
  never_wraps = sac_cfg.replay_size >= budget + num_envs
  flatten_rows = jax.vmap(lambda x: jax.flatten_util.ravel_pytree(x)[0])  # brax's layout of a stored row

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
        policy_opt_state=policy_optimizer.init(policy_params),
        q_opt_state=q_optimizer.init(q_params),
        buffer_state=replay.init(k_buffer),
        env_states=rollout.reset_envs(env, k_env, num_envs, env_params),
        key=k_run,
        env_steps=jnp.zeros((), jnp.int32),
        grad_steps=jnp.zeros((), jnp.int32),
        grad_credit=jnp.zeros((), jnp.int32),
        iteration=jnp.zeros((), jnp.int32),
        episodes=jnp.zeros((), jnp.int32),
    )

  def insert(buffer_state: replay_buffers.ReplayBufferState, tr: rollout.Transitions, store: jax.Array):
    """Append only the rows where ``store`` (E,) is set: they are moved to the front and the queue end advances by
    their count, so the rows past it are never sampled and are overwritten next time."""
    order = jnp.argsort(~store, stable=True)
    keep = store[order][:, None]
    rows = brax_types.Transition(
        observation=jnp.where(keep, tr.obs[order], 0.0), action=jnp.where(keep, tr.action[order], 0.0),
        reward=jnp.where(keep[:, 0], tr.reward[order], 0.0), discount=tr.discount[order],
        next_observation=jnp.where(keep, tr.next_obs[order], 0.0))
    num_valid = jnp.sum(store).astype(jnp.int32)
    if never_wraps:
      # The queue holds the whole budget plus one iteration's rows, so brax's roll of a full queue never happens;
      # under the model vmap its cond would still compute that roll of every model's buffer in every iteration.
      data = jax.lax.dynamic_update_slice_in_dim(buffer_state.data, flatten_rows(rows), buffer_state.insert_position,
                                                 axis=0)
      return buffer_state.replace(data=data, insert_position=buffer_state.insert_position + num_valid)
    out = replay.insert_internal(buffer_state, rows)
    return out.replace(insert_position=out.insert_position - (num_envs - num_valid))

  # brax's row layout of the replay queue, and its uniform sampling (UniformSamplingQueue.sample_internal) with the
  # rows fetched by a function: a model's own queue, or (``models_iteration``) its rows of every model's queue.
  unflatten_rows = jax.vmap(jax.flatten_util.ravel_pytree(dummy)[1])

  def sample(buffer_key, sample_position, insert_position, rows):
    buffer_key, k_sample = jax.random.split(buffer_key)
    idx = jax.random.randint(k_sample, (sac_cfg.batch_size,), minval=sample_position, maxval=insert_position)
    return buffer_key, unflatten_rows(rows(idx))

  def grad_step(rows, carry, key):
    policy_params, q_params, target_q_params, p_opt, q_opt, buffer_state = carry
    buffer_key, batch = sample(buffer_state.key, buffer_state.sample_position, buffer_state.insert_position, rows)
    buffer_state = buffer_state.replace(key=buffer_key)
    # No time-limit truncation exists in this task, so brax's truncation mask is all zeros.
    batch = batch._replace(extras={"state_extras": {"truncation": jnp.zeros_like(batch.reward)}, "policy_extras": {}})
    k_critic, k_actor = jax.random.split(key)
    c_loss, q_params, q_opt = critic_update(
        q_params, policy_params, None, target_q_params, alpha, batch, k_critic, optimizer_state=q_opt)
    a_loss, policy_params, p_opt = actor_update(
        policy_params, None, q_params, alpha, batch, k_actor, optimizer_state=p_opt)
    target_q_params = jax.tree_util.tree_map(lambda t, q: t * (1.0 - tau) + q * tau, target_q_params, q_params)
    return (policy_params, q_params, target_q_params, p_opt, q_opt, buffer_state), (c_loss, a_loss)

  def learn_rows(rows, carry, key):
    """One learning block (``grad_steps_per_iter`` gradient steps); ``carry``'s buffer state is read only for its
    sampling key and positions, its rows come from ``rows(idx)``."""
    keys = jax.random.split(key, sac_cfg.grad_steps_per_iter)
    carry, (c_losses, a_losses) = jax.lax.scan(functools.partial(grad_step, rows), carry, keys)
    return carry, jnp.mean(c_losses), jnp.mean(a_losses)

  def learn(carry, key):
    if sac_cfg.grad_steps_per_iter == 0:
      return skip(carry, key)
    data = carry[-1].data
    return learn_rows(lambda idx: jnp.take(data, idx, axis=0, mode="wrap"), carry, key)

  def skip(carry, key):
    del key
    return carry, jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32)

  def learn_models(carry, do_learn, keys, capacities):
    """The learning blocks of M models (leading axis of every leaf) where ``do_learn`` (M,) is set.

    Under the model vmap a cond is a select: every model would compute a block. ``capacities`` are the gathered
    tiers, model counts below M (``learn_capacities``). When at most K of a tier are due this iteration (the smallest
    such K), their blocks are computed for K models only: the due ones (and, to fill K, some that are not, whose
    results are dropped), gathered, stepped and scattered back; each reads its own rows of the queues in place. When
    more are due than the largest tier holds (always, with no tier), all M compute one (the select); when none is
    (and there is a tier), nothing is computed. A model's block is the same in every case (to float rounding): which
    models learn together never changes what one learns.
    """
    m = do_learn.shape[0]
    zeros = jnp.zeros((m,), jnp.float32)
    if sac_cfg.grad_steps_per_iter == 0:
      return carry, zeros, zeros
    # The queues' rows are only read: they stay out of the carry the branches step and return (no copy of them).
    *nets, buffer_state = carry
    data = buffer_state.data
    n_rows = data.shape[1]
    carry = (*nets, buffer_state.replace(data=jnp.zeros((m,), data.dtype)))

    # Learning blocks of a batch of models (carries, model indices, keys), each reading its own rows of the queues.
    blocks = jax.vmap(lambda c, model, k: learn_rows(lambda idx: data[model, jnp.mod(idx, n_rows)], c, k))

    def everyone(carry):
      # Every model computes a block and the due ones keep theirs: what a cond under the vmap would do, without its
      # select over the branches' operands, which would broadcast the queues (closed over, unbatched) to every
      # model: M copies of all M models' queues (1.1 TB for the paper's 280).
      new, c_loss, a_loss = blocks(carry, jnp.arange(m), keys)
      return _mjx_compat.where(do_learn, new, carry), jnp.where(do_learn, c_loss, 0), jnp.where(do_learn, a_loss, 0)

    def some(capacity, carry):
      *nets, rest = carry
      sel = jnp.argsort(~do_learn, stable=True)[:capacity]  # the due models first, in model order
      use = do_learn[sel]
      sub = jax.tree_util.tree_map(lambda x: x[sel], (*nets, rest))
      new, c_loss, a_loss = blocks(sub, sel, keys[sel])
      out = jax.tree_util.tree_map(lambda full, x: full.at[sel].set(x), (*nets, rest), _mjx_compat.where(use, new, sub))
      return out, zeros.at[sel].set(jnp.where(use, c_loss, 0)), zeros.at[sel].set(jnp.where(use, a_loss, 0))

    def nobody(carry):
      return carry, zeros, zeros

    tiers = sorted({int(k) for k in capacities if 1 <= k < m})
    if not tiers:
      (*nets, rest), c_loss, a_loss = everyone(carry)
    else:
      count = jnp.sum(do_learn)
      # 0: none due; j + 1: the j-th tier is the smallest that holds them all; len(tiers) + 1: more than any holds.
      branch = jnp.where(count == 0, 0, 1 + sum((count > k).astype(jnp.int32) for k in tiers))
      branches = (nobody, *(functools.partial(some, k) for k in tiers), everyone)
      (*nets, rest), c_loss, a_loss = jax.lax.switch(branch, branches, carry)
    return (*nets, rest.replace(data=data)), c_loss, a_loss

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
      buffer_state = insert(ts.buffer_state, tr, store)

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
      carry, c_loss, a_loss = jax.lax.cond(do_learn, learn, skip, carry, k_learn)
    return end(mid, carry, c_loss, a_loss)

  def models_iteration(ts: TrainState, env_params: PyTree, capacities: Sequence[int]
                       ) -> tuple[TrainState, EpisodeLog]:
    """``iteration`` of M models (leading axis of ``ts`` and ``env_params``), their learning blocks computed for the
    smallest tier of ``capacities`` (model counts) that holds the models due (``learn_models``); the same results as
    ``jax.vmap(iteration)``."""
    mid, carry, do_learn, k_learn = jax.vmap(begin)(ts, env_params)
    with jax.named_scope(SCOPE_LEARN):
      carry, c_loss, a_loss = learn_models(carry, do_learn, k_learn, capacities)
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
