"""SAC for one model as jittable pure functions, built from brax.training pieces; vmapped over models by the sweep.

Pieces reused from brax: ``agents.sac.networks`` (tanh-Gaussian actor, twin Q critics, inference function),
``agents.sac.losses`` (critic and actor losses), ``gradients.gradient_update_fn`` and
``replay_buffers.UniformSamplingQueue`` (used through its jit-safe ``*_internal`` methods; the public ``insert`` and
``sample`` keep host-side counters and cannot run under jit or vmap).

Vectorized protocol (SPEC §7): a model steps E = ``num_envs`` envs; one iteration is one batched env step (up to E
policy transitions) followed, whenever another E policy steps have been collected, by ``grad_steps_per_iter``
gradient steps, which start once the buffer holds ``learning_starts`` transitions (SB3's ``train_freq`` /
``gradient_steps`` / ``learning_starts``, with E in place of 32). Until ``learning_starts`` policy steps, actions are
uniform in [-1, 1] (SB3's warmup, decided per transition index). A model's budget is
``ceil(total_env_steps / num_envs) * num_envs`` policy steps; after it the model neither stores nor learns. With the
paper preset (E = 32, 32 gradient steps, learning starts at 100, 25,000 steps) and an env whose every step is a policy
step, the run is 782 iterations, 25,024 env steps and 24,928 gradient steps, the counts of the authors' stored models
(OI §5.1). An env that runs reset phases inside ``step`` (``state.acting`` False) needs ``max_iterations`` beyond 782
to fill the budget; such steps are neither stored nor counted.

Each gradient step follows SB3's SAC with a fixed entropy coefficient: one batch, critic update (targets from the
target critics and a fresh next-action sample), then actor update against the just-updated critics, then a Polyak
update of the target critics with ``tau``.

Every function here is for ONE model. ``make_batched`` returns the jitted versions vmapped over a leading model axis
(seeds and configurations of equal shapes), the train-vmap site of the design. A model's randomness derives only
from its own key, so a seed gives the same result alone and inside a batch. Given a device mesh (``model_mesh``),
``make_batched`` partitions the model axis over the devices: each device runs the vmapped program on its own
models, with no communication between devices (``pad_models``, ``shard_models`` and ``gather_models`` move
model-batched trees to and from the devices).

Example:
  >>> fns = make_train(env, SACConfig())                          # doctest: +SKIP
  >>> batched = make_batched(fns)                                 # doctest: +SKIP
  >>> state, log = batched.train(jax.vmap(jax.random.PRNGKey)(jnp.arange(40)))  # doctest: +SKIP
  >>> rows = episode_rows(log, seed_ids=list(range(40)), config_names=["eps_delta"] * 40)  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import shutil
import uuid
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax
from brax.training import gradients
from brax.training import replay_buffers
from brax.training import types as brax_types
from brax.training.agents.sac import losses as sac_losses
from brax.training.agents.sac import networks as sac_networks
from flax import linen
from flax import struct

from mjx_grasp import _mjx_compat, rollout
from mjx_grasp.config import SACConfig
from mjx_grasp.types import END_REASONS, OBJECT_TYPES

PyTree = Any

#: Name scopes of an iteration's learner parts (they label their device time in profiles).
SCOPE_ACT = "train.act"
SCOPE_REPLAY = "train.replay"
SCOPE_LEARN = "train.learn"


@struct.dataclass
class TrainState:
  """Everything one model's training carries between iterations (add a leading (M,) axis when batched).

  Attributes:
    policy_params: actor network parameters.
    q_params: twin critic parameters.
    target_q_params: Polyak-averaged copy of ``q_params``.
    policy_opt_state: Adam state of the actor.
    q_opt_state: Adam state of the critics.
    buffer_state: brax ReplayBufferState; ``data`` is (replay_size, D) float32 of flattened transitions.
    env_states: batched env state, leading axis (E,).
    key: (2,) uint32 PRNG key of this model.
    env_steps: () int32, policy steps taken so far within the budget (including discarded non-finite ones).
    grad_steps: () int32, gradient steps taken so far.
    grad_credit: () int32, policy steps collected since the last block of gradient steps was due (< num_envs).
    iteration: () int32, iterations completed.
    episodes: () int32, episodes ended so far within the budget (non-finite and invalid ones included).
  """

  policy_params: PyTree
  q_params: PyTree
  target_q_params: PyTree
  policy_opt_state: PyTree
  q_opt_state: PyTree
  buffer_state: replay_buffers.ReplayBufferState
  env_states: PyTree
  key: jax.Array
  env_steps: jax.Array
  grad_steps: jax.Array
  grad_credit: jax.Array
  iteration: jax.Array
  episodes: jax.Array


@struct.dataclass
class EpisodeLog:
  """Per-iteration log of one model; ``lax.scan`` stacks it to (T, ...), ``make_batched`` adds (M, ...) in front.

  Per-env fields are (E,) per iteration. ``episode`` holds the episodes that ended in this iteration, one per set
  ``episode.done`` flag (``episode_rows`` turns them into table rows); its outcome flags are cleared wherever
  ``done`` is not set. Episodes that end after the model's budget is spent are not logged.

  Attributes:
    episode: ``rollout.EpisodeEnd`` of this iteration's batched step (done, nonfinite, invalid, lift_success,
      hold_success, object_type, episode_return, length, episode_terms), restricted to the model's budget.
    env_step: (E,) int32, the model's policy-step count including this env's step of this iteration.
    stored: (E,) bool, this iteration's transition of the env entered the replay buffer.
    policy_step: (E,) bool, the env's step was a policy step counted in the budget.
    active: (E,) bool, the env was stepped (False only while it waited for a reset slot).
    critic_loss: () float32, mean critic loss over this iteration's gradient steps (0 when none ran).
    actor_loss: () float32, mean actor loss over this iteration's gradient steps (0 when none ran).
    learned: () bool, gradient steps ran in this iteration.
    reward_terms: pytree of per-step reward terms averaged over this iteration's stored transitions.
  """

  episode: rollout.EpisodeEnd
  env_step: jax.Array
  stored: jax.Array
  policy_step: jax.Array
  active: jax.Array
  critic_loss: jax.Array
  actor_loss: jax.Array
  learned: jax.Array
  reward_terms: PyTree


class TrainFns(NamedTuple):
  """One model's training functions (pure, jittable; see ``make_train``).

  Attributes:
    init: ``init(key, env_params=None) -> TrainState``.
    run_chunk: ``run_chunk(train_state, num_iters, env_params=None) -> (TrainState, EpisodeLog)``; ``num_iters``
      must be static under jit.
    train: ``train(key, env_params=None) -> (TrainState, EpisodeLog)``: init plus all ``total_iters`` iterations.
    policy_fn: ``policy_fn(policy_params, obs, deterministic=True, key=None) -> action``.
    total_iters: iterations of ``train``: ``max_iterations``, or ``ceil(total_env_steps / num_envs)`` when 0.
    budget: policy steps per model, ``ceil(total_env_steps / num_envs) * num_envs``.
    networks: the brax SACNetworks.
    sac_cfg: the SACConfig these functions were built from.
    iteration: ``iteration(train_state, env_params) -> (TrainState, EpisodeLog)``: one iteration (the body of
      ``run_chunk``).
    init_networks: ``init_networks(k_policy, k_q, env_params=None) -> (policy_params, q_params)``: the initial
      networks that ``init`` draws from its keys (a model of a padded observation starts from those of its own).
    models_iteration: ``models_iteration(train_state, env_params, capacities) -> (TrainState, EpisodeLog)``: one
      iteration of M models (leading axis), the same as ``jax.vmap(iteration)`` but with the learning blocks
      computed for the smallest tier of ``capacities`` (model counts: ``learn_capacities``) that holds the models
      due.
  """

  init: Callable[..., TrainState]
  run_chunk: Callable[..., tuple[TrainState, EpisodeLog]]
  train: Callable[..., tuple[TrainState, EpisodeLog]]
  policy_fn: Callable[..., jax.Array]
  total_iters: int
  budget: int
  networks: sac_networks.SACNetworks
  sac_cfg: SACConfig
  iteration: Callable[..., tuple[TrainState, EpisodeLog]]
  init_networks: Callable[..., tuple[PyTree, PyTree]]
  models_iteration: Callable[..., tuple[TrainState, EpisodeLog]]


class BatchedTrainFns(NamedTuple):
  """Jitted versions of TrainFns vmapped over a leading model axis M.

  Attributes:
    init: ``init(keys (M, 2), env_params=None) -> TrainState[M]``; ``env_params`` leaves carry a leading (M,) axis.
    run_chunk: ``run_chunk(train_state[M], num_iters, env_params=None) -> (TrainState[M], EpisodeLog[M, T])``; the
      input train state is donated (its buffers are reused; do not touch it afterwards). It stops early, after the
      first iteration at whose end every model (of a device) has spent its budget; the log rows of the iterations
      not run are all zeros (no episode ends, nothing stored or counted), and ``TrainState.iteration`` counts only
      the iterations run.
    train: ``train(keys (M, 2), env_params=None) -> (TrainState[M], EpisodeLog[M, T])``.
  """

  init: Callable[..., TrainState]
  run_chunk: Callable[..., tuple[TrainState, EpisodeLog]]
  train: Callable[..., tuple[TrainState, EpisodeLog]]


def num_iterations(sac_cfg: SACConfig) -> int:
  """Iterations of a full run: ``max_iterations``, or ``ceil(total_env_steps / num_envs)`` when that is 0."""
  return sac_cfg.max_iterations or math.ceil(sac_cfg.total_env_steps / sac_cfg.num_envs)


def step_budget(sac_cfg: SACConfig) -> int:
  """Policy steps of one model's run: ``ceil(total_env_steps / num_envs) * num_envs`` (SB3 rounds up likewise)."""
  return math.ceil(sac_cfg.total_env_steps / sac_cfg.num_envs) * sac_cfg.num_envs


def finished(train_state: TrainState, sac_cfg: SACConfig) -> jax.Array:
  """Whether the model(s) spent their policy-step budget; () or (M,) bool."""
  return train_state.env_steps >= step_budget(sac_cfg)


def learn_capacity(sac_cfg: SACConfig, num_models: int) -> int:
  """Models whose learning blocks one batched iteration computes when no more are due: ``ceil(learn_capacity * M)``,
  at least 1 (see ``SACConfig.learn_capacity``)."""
  return max(1, min(num_models, math.ceil(sac_cfg.learn_capacity * num_models - 1e-9)))


#: With a capacity K below M of at least twice this many models, a second, smaller tier of ceil(K / SMALL_TIER_DIVISOR)
#: models serves the iterations with that few models due: the end of a group's training, when most models have spent
#: their budget and the last few still learn (about 100 of the paper protocol's about 1,200 iterations).
SMALL_TIER_DIVISOR = 8


def learn_capacities(sac_cfg: SACConfig, num_models: int) -> tuple[int, ...]:
  """The gathered tiers of ``learn_models`` for M models, ascending (empty when K = M: every iteration computes all
  M blocks): K = ``learn_capacity(sac_cfg, M)``, and below it ceil(K / SMALL_TIER_DIVISOR) when K is at least
  2 * SMALL_TIER_DIVISOR."""
  k = learn_capacity(sac_cfg, num_models)
  if k >= num_models:
    return ()
  small = math.ceil(k / SMALL_TIER_DIVISOR)
  return (small, k) if k >= 2 * SMALL_TIER_DIVISOR else (k,)


def tail_size(sac_cfg: SACConfig, num_models: int) -> int:
  """Models of a group's tail program (``SACConfig.tail_share``): ``ceil(tail_share * M)``, or 0 (no tail program)
  when the share is 0 or the group has fewer than ``2 / tail_share`` models (a tail of fewer than 2 models)."""
  share = sac_cfg.tail_share
  if share <= 0.0 or share * num_models < 2.0 - 1e-9:
    return 0
  return min(num_models, math.ceil(share * num_models - 1e-9))


def _validate(sac_cfg: SACConfig) -> None:
  """Raise ValueError naming the first SACConfig field outside its allowed range."""
  rules = (
      ("num_envs", sac_cfg.num_envs >= 1, ">= 1"),
      ("batch_size", sac_cfg.batch_size >= 1, ">= 1"),
      ("grad_steps_per_iter", sac_cfg.grad_steps_per_iter >= 0, ">= 0"),
      ("learning_starts", sac_cfg.learning_starts >= 0, ">= 0"),
      ("learn_capacity", 0.0 < sac_cfg.learn_capacity <= 1.0, "in (0, 1]"),
      ("tail_share", 0.0 <= sac_cfg.tail_share < 1.0, "in [0, 1) (0: no tail program)"),
      ("total_env_steps", sac_cfg.total_env_steps >= 1, ">= 1"),
      ("replay_size", sac_cfg.replay_size >= sac_cfg.num_envs, f">= num_envs ({sac_cfg.num_envs})"),
      ("hidden_layers", len(sac_cfg.hidden_layers) >= 1 and all(h >= 1 for h in sac_cfg.hidden_layers),
       "a non-empty tuple of positive widths"),
      ("resets_per_step", sac_cfg.resets_per_step >= 0, ">= 0 (0: reset every ended env at once)"),
      ("max_iterations", sac_cfg.max_iterations >= 0, ">= 0 (0: ceil(total_env_steps / num_envs))"),
      ("tau", 0.0 <= sac_cfg.tau <= 1.0, "in [0, 1]"),
  )
  for name, ok, allowed in rules:
    if not ok:
      raise ValueError(f"sac.{name} must be {allowed}, got {getattr(sac_cfg, name)!r}")


def make_networks(observation_size: int, action_size: int, sac_cfg: SACConfig) -> sac_networks.SACNetworks:
  """brax SAC networks: tanh-Gaussian actor and twin Q critics, MLPs of ``hidden_layers`` with ReLU."""
  return sac_networks.make_sac_networks(
      observation_size=observation_size,
      action_size=action_size,
      hidden_layer_sizes=tuple(sac_cfg.hidden_layers),
      activation=linen.relu,
  )


def embed_inputs(params: PyTree, padded_like: PyTree, index_map: np.ndarray, obs_size: int) -> PyTree:
  """Parameters of a network of an n-input observation as those of the same network of a padded observation.

  The two trees differ only in the first layer's kernel, (n + a, H) against (obs_size + a, H), where the a inputs
  after the observation (the critics' action, a = 0 for the actor) are the same. Its row i moves to row
  ``index_map[i]`` (an observation input) or ``obs_size + i - n`` (one after it); every other row is 0. Every other
  leaf is kept as it is, so on a padded observation that is 0 off ``index_map`` the network computes what the
  n-input network computes on ``padded[index_map]``.

  Args:
    params: parameters of the network of the n = len(index_map) inputs.
    padded_like: parameters (or shapes) of the network of the padded observation.
    index_map: (n,) positions of the n inputs in the padded observation.
    obs_size: size of the padded observation.

  Raises:
    ValueError: the trees differ in another way.
  """
  n = len(index_map)

  def embed(small, like):
    if tuple(small.shape) == tuple(like.shape):
      return small
    extra = small.shape[0] - n
    if small.ndim != 2 or tuple(small.shape[1:]) != tuple(like.shape[1:]) or extra < 0 or \
        like.shape[0] != obs_size + extra:
      raise ValueError(f"embed_inputs: a leaf of shape {tuple(small.shape)} cannot become {tuple(like.shape)} "
                       f"({n} of {obs_size} observation inputs)")
    rows = np.concatenate([np.asarray(index_map, np.int64), obs_size + np.arange(extra)])
    return jnp.zeros(like.shape, small.dtype).at[rows].set(small)

  return jax.tree_util.tree_map(embed, params, padded_like)


def make_policy_fn(networks: sac_networks.SACNetworks) -> Callable[..., jax.Array]:
  """Action function for evaluation and acting.

  Returns:
    ``policy_fn(policy_params, obs, deterministic=True, key=None) -> action``: ``obs`` is (..., O) float32 and the
    action (..., A) float32 in [-1, 1]; deterministic means tanh of the Gaussian mean; a stochastic action needs
    ``key``.
  """
  make_policy = sac_networks.make_inference_fn(networks)

  def policy_fn(policy_params: PyTree, obs: jax.Array, deterministic: bool = True,
                key: jax.Array | None = None) -> jax.Array:
    if not deterministic and key is None:
      raise ValueError("policy_fn: a stochastic action (deterministic=False) needs a key")
    key = jax.random.PRNGKey(0) if key is None else key  # unused by the deterministic mode
    # brax networks take (normalizer_params, params); observations are not normalized (OI §5.1), hence None.
    action, _ = make_policy((None, policy_params), deterministic=deterministic)(obs, key)
    return action

  return policy_fn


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
  _validate(sac_cfg)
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
    mid = dict(ts=ts, key=key, env_states=env_states, tr=tr, acting=acting, active=active, env_step=env_step,
               in_budget=in_budget, counted=counted, store=store, credit=credit, do_learn=do_learn)
    return mid, carry, do_learn, k_learn

  def end(mid, carry, c_loss, a_loss) -> tuple[TrainState, EpisodeLog]:
    """The rest of an iteration once its learning block (or none) has run: the new TrainState and its log row."""
    ts, key, env_states, tr = mid["ts"], mid["key"], mid["env_states"], mid["tr"]
    acting, active, env_step, in_budget = mid["acting"], mid["active"], mid["env_step"], mid["in_budget"]
    counted, store, credit, do_learn = mid["counted"], mid["store"], mid["credit"], mid["do_learn"]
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
    return _per_device(jax.vmap(fns.init), mesh)(keys, env_params)

  def run_chunk(train_state, num_iters, env_params=None):
    return _per_device(functools.partial(_run_until_finished, fns, num_iters), mesh)(train_state, env_params)

  def train(keys, env_params=None):
    return _per_device(jax.vmap(fns.train), mesh)(keys, env_params)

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


# ----------------------------------------------------------------------------------------------------------------
# Devices: the model axis partitioned over a mesh.

#: Name of the mesh axis that the model axis is partitioned over.
MODEL_AXIS = "models"


def model_mesh(devices: Sequence[jax.Device]) -> jax.sharding.Mesh:
  """A one-axis mesh (axis :data:`MODEL_AXIS`) over ``devices``, in the given order."""
  return jax.sharding.Mesh(np.asarray(list(devices), dtype=object), (MODEL_AXIS,))


def model_sharding(mesh: jax.sharding.Mesh) -> jax.sharding.NamedSharding:
  """Sharding of an array whose leading axis is the model axis: that axis split over the mesh, the rest whole."""
  return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(MODEL_AXIS))


def replicated_sharding(mesh: jax.sharding.Mesh) -> jax.sharding.NamedSharding:
  """Sharding of an array every device needs whole (e.g. test cases shared by all models)."""
  return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())


def _per_device(fn: Callable, mesh: jax.sharding.Mesh | None) -> Callable:
  """``fn`` (vmapped over the leading model axis of every argument and result) run on each device's models."""
  if mesh is None:
    return fn
  spec = jax.sharding.PartitionSpec(MODEL_AXIS)
  # No collectives inside: each device's block of models is an independent vmapped program.
  return jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)


def padded_size(num_models: int, num_devices: int) -> int:
  """Smallest multiple of ``num_devices`` that holds ``num_models`` models."""
  return -(-num_models // num_devices) * num_devices


def pad_models(tree: PyTree, size: int) -> PyTree:
  """Host copy of a model-batched tree with its model axis padded to ``size`` by repeating the last model.

  A padding model is a copy of the last real one (same key, same parameters), so it computes the same thing as that
  model and never influences any other; drop it from every result (``gather_models(..., num_models)``).
  """

  def pad(x):
    x = np.asarray(x)
    extra = size - x.shape[0]
    if extra < 0:
      raise ValueError(f"pad_models: {x.shape[0]} models do not fit {size}")
    return x if extra == 0 else np.concatenate([x, np.repeat(x[-1:], extra, axis=0)], axis=0)

  # MuJoCo Warp's shared buffers have no model axis: they stay as they are.
  return _mjx_compat.map_batched(pad, tree)


def take_models(tree: PyTree, index: jax.Array, shared: Any = None) -> PyTree:
  """Models ``index`` (an int array) of a model-batched tree, gathered along the model axis.

  MuJoCo Warp's shared buffers (one contact buffer for every world of a call, no model axis) stay ``tree``'s when
  ``shared`` is None; otherwise every Warp data of the result takes them from ``shared``, Warp data whose buffers
  are sized for the ``len(index)`` models' worlds (the template of the scene that will step them)."""
  sub = _mjx_compat.map_batched(lambda x: x[index], tree)
  return sub if shared is None else _mjx_compat.with_shared(sub, shared)


def put_models(tree: PyTree, index: jax.Array, sub: PyTree) -> PyTree:
  """``tree`` with its models ``index`` replaced by the models of ``sub`` (a scatter along the model axis; the
  inverse of ``take_models``). Warp's shared buffers and sizes stay ``tree``'s."""
  leaves, treedef = jax.tree_util.tree_flatten(tree)
  sub_leaves, mask = jax.tree_util.tree_leaves(sub), _mjx_compat.shared_mask(tree)
  if not len(leaves) == len(sub_leaves) == len(mask):
    raise ValueError(f"put_models: the trees differ ({len(leaves)} and {len(sub_leaves)} leaves)")
  return treedef.unflatten([x if shared else jnp.asarray(x).at[index].set(s)
                            for x, s, shared in zip(leaves, sub_leaves, mask)])


def _place(x: np.ndarray, sharding: jax.sharding.Sharding) -> jax.Array:
  # Every process builds only its own shards from the (identical) host array, so this also serves several hosts.
  x = np.asarray(x)
  return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def shard_models(tree: PyTree, mesh: jax.sharding.Mesh) -> PyTree:
  """Place a model-batched tree (host or device arrays, model axis a multiple of the mesh size) on the mesh."""
  sharding = model_sharding(mesh)
  return jax.tree_util.tree_map(lambda x: _place(np.asarray(x), sharding), tree)


def replicate(tree: PyTree, mesh: jax.sharding.Mesh) -> PyTree:
  """Place a tree whole on every device of the mesh."""
  sharding = replicated_sharding(mesh)
  return jax.tree_util.tree_map(lambda x: _place(np.asarray(x), sharding), tree)


def gather_models(tree: PyTree, num_models: int | None = None) -> PyTree:
  """Host (numpy) copy of a model-batched tree, keeping the first ``num_models`` models (padding dropped).

  With several processes (``jax.distributed``) every process must call this together: the models held by other
  hosts are gathered to each of them.
  """
  if jax.process_count() > 1:
    from jax.experimental import multihost_utils

    host = multihost_utils.process_allgather(tree, tiled=True)
  else:
    host = jax.device_get(tree)
  host = jax.tree_util.tree_map(np.asarray, host)
  if num_models is None:
    return host
  return _mjx_compat.map_batched(lambda x: x[:num_models], host)


# ----------------------------------------------------------------------------------------------------------------
# Host side: episode table.


def _concat_logs(log: EpisodeLog | Sequence[EpisodeLog]) -> EpisodeLog:
  """One log from one or several chunks' logs, each (M, T_i, ...), joined along the iteration axis."""
  if isinstance(log, EpisodeLog):
    return jax.tree_util.tree_map(np.asarray, log)
  logs = [jax.tree_util.tree_map(np.asarray, l) for l in log]
  return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=1), *logs)


def episode_rows(log: EpisodeLog | Sequence[EpisodeLog], seed_ids: Sequence[int],
                 config_names: Sequence[str], term_names: Sequence[str] = ()) -> list[dict]:
  """One row per finished episode, in the order the episodes ended.

  Args:
    log: EpisodeLog with leading axes (M, T, E) as ``BatchedTrainFns`` returns it, or a sequence of such logs of
      consecutive chunks (joined along T).
    seed_ids: (M,) seed of each model.
    config_names: (M,) configuration name of each model.
    term_names: names of the env's K reward terms (``log.episode.episode_terms``); each gives a column ``mean_<name>``,
      the term's mean over the episode's policy steps. Left out when empty.

  Returns:
    Rows with keys ``config``, ``seed``, ``episode`` (0-based index among the model's episodes), ``env_step``,
    ``object_type`` (int), ``object`` (name), ``lift_success``, ``hold_success``, ``return``, ``length``,
    ``nonfinite``, ``invalid``, ``end_reason`` (a name of ``types.END_REASONS``) and ``hold_slip_mm`` (the in-hand
    slip over the hold, NaN without a hold). Episodes ended by a non-finite physics state or declared invalid by the env are
    kept (flagged, with both successes False) so that they are counted and reported, never silently scored; drop
    rows with ``row['nonfinite'] or row['invalid']`` before computing success rates.
  """
  log = _concat_logs(log)
  ep = log.episode
  done = ep.done
  if done.ndim != 3:
    raise ValueError(f"episode_rows expects a log with axes (models, iterations, envs), got done.shape={done.shape}")
  num_models = done.shape[0]
  if len(seed_ids) != num_models or len(config_names) != num_models:
    raise ValueError(f"episode_rows: {num_models} models in the log but {len(seed_ids)} seed_ids and "
                     f"{len(config_names)} config_names")
  if term_names and ep.episode_terms.shape[-1] != len(term_names):
    raise ValueError(f"episode_rows: {len(term_names)} term_names for {ep.episode_terms.shape[-1]} logged terms")
  rows = []
  for m in range(num_models):
    # Row-major (iteration, env) order is the order in which the model's episodes ended.
    t_idx, e_idx = np.nonzero(done[m])
    for i, (t, e) in enumerate(zip(t_idx, e_idx)):
      obj = int(ep.object_type[m, t, e])
      rows.append({
          "config": str(config_names[m]),
          "seed": int(seed_ids[m]),
          "episode": i,
          "env_step": int(log.env_step[m, t, e]),
          "object_type": obj,
          "object": OBJECT_TYPES[obj] if 0 <= obj < len(OBJECT_TYPES) else str(obj),
          "lift_success": bool(ep.lift_success[m, t, e]),
          "hold_success": bool(ep.hold_success[m, t, e]),
          "return": float(ep.episode_return[m, t, e]),
          "length": int(ep.length[m, t, e]),
          "nonfinite": bool(ep.nonfinite[m, t, e]),
          "invalid": bool(ep.invalid[m, t, e]),
          "end_reason": END_REASONS[int(ep.end_reason[m, t, e])],
          "hold_slip_mm": 1000.0 * float(ep.hold_slip[m, t, e]),
      })
      if term_names:
        n = max(int(ep.length[m, t, e]), 1)
        rows[-1].update({f"mean_{name}": float(ep.episode_terms[m, t, e, k]) / n
                         for k, name in enumerate(term_names)})
  return rows


# ----------------------------------------------------------------------------------------------------------------
# Checkpoints (orbax-checkpoint).

_FORMAT = "mjx_grasp.train_state.v1"


def _leaf_table(tree: PyTree) -> list[dict]:
  """Path, shape and dtype of every leaf (arrays or ShapeDtypeStructs), in flattening order."""
  leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
  return [{"path": jax.tree_util.keystr(p), "shape": [int(d) for d in np.shape(x)],
           "dtype": str(np.dtype(x.dtype))} for p, x in leaves]


def save_checkpoint(path: str | os.PathLike, train_state: PyTree, meta: dict) -> None:
  """Save a (possibly model-batched) TrainState and a JSON-serializable ``meta`` dict to directory ``path``.

  The checkpoint is written to a temporary sibling directory and renamed into place, so ``path`` holds either the
  previous complete checkpoint or the new one, never a partial write. Leaves are stored by index, with a table of
  their tree paths, shapes and dtypes that ``load_checkpoint`` checks; zero-size leaves (orbax cannot store them)
  are recorded in the table only and rebuilt on load.

  Args:
    path: checkpoint directory (created; an existing one is replaced).
    train_state: pytree of arrays, e.g. TrainState or TrainState[M] (a host copy from ``gather_models`` for a state
      sharded over devices: the checkpoint then holds no device layout and restores onto any number of devices).
    meta: JSON-serializable metadata (config, seed ids, chunk index ...; dataclasses and numpy values are
      converted); returned by ``load_checkpoint`` as read back from JSON.
  """
  import orbax.checkpoint as ocp  # heavy import, only needed here

  path = os.path.abspath(os.fspath(path))
  table = _leaf_table(train_state)
  leaves = jax.tree_util.tree_leaves(train_state)
  arrays = {f"leaf_{i:05d}": x for i, x in enumerate(leaves) if np.size(x) > 0}
  # Round trip now: a meta that is not JSON-serializable fails before anything is written.
  record = {"format": _FORMAT, "leaves": table, "meta": _jsonable(meta)}

  parent = os.path.dirname(path)
  os.makedirs(parent, exist_ok=True)
  tmp = os.path.join(parent, f".{os.path.basename(path)}.tmp-{uuid.uuid4().hex[:8]}")
  checkpointer = _checkpointer(ocp)
  try:
    checkpointer.save(tmp, args=ocp.args.Composite(
        state=ocp.args.PyTreeSave(arrays), record=ocp.args.JsonSave(record)))
  finally:
    checkpointer.close()
  old = None
  if os.path.exists(path):
    old = os.path.join(parent, f".{os.path.basename(path)}.old-{uuid.uuid4().hex[:8]}")
    os.rename(path, old)
  os.rename(tmp, path)
  if old is not None:
    shutil.rmtree(old, ignore_errors=True)


def load_checkpoint(path: str | os.PathLike, like_state: PyTree, expected_meta: dict | None = None, *,
                    place: Callable[[np.ndarray], Any] | None = None) -> tuple[PyTree, dict]:
  """Restore a checkpoint written by ``save_checkpoint`` into the structure of ``like_state``.

  Args:
    path: checkpoint directory.
    like_state: a state of the expected structure (arrays or ``jax.ShapeDtypeStruct``, e.g. from
      ``jax.eval_shape(batched.init, keys)``).
    expected_meta: optional entries that the stored meta must equal (e.g. ``{"sac": to_dict(cfg.sac)}``).
    place: called with each restored host leaf (numpy, model axis leading) to put it where the caller wants it,
      e.g. padded and sharded over a mesh of another size than the run that saved it; by default a leaf goes where
      the corresponding ``like_state`` leaf is (committed arrays) or to the default device.

  Returns:
    ``(state, meta)``: the restored state (same tree as ``like_state``) and the stored meta dict.

  Raises:
    FileNotFoundError: no checkpoint at ``path``.
    ValueError: the checkpoint does not match ``like_state`` (tree paths, shapes or dtypes) or ``expected_meta``;
      the message names the first differing fields.
  """
  import orbax.checkpoint as ocp

  path = os.path.abspath(os.fspath(path))
  if not os.path.isdir(path):
    raise FileNotFoundError(f"no checkpoint directory at {path}")
  checkpointer = _checkpointer(ocp)
  try:
    record = checkpointer.restore(path, args=ocp.args.Composite(record=ocp.args.JsonRestore()))["record"]
    if not isinstance(record, dict) or record.get("format") != _FORMAT:
      raise ValueError(f"{path} is not a mjx_grasp train-state checkpoint (format {_FORMAT!r} expected)")
    meta = record["meta"]
    _check_meta(path, meta, expected_meta)
    stored, wanted = record["leaves"], _leaf_table(like_state)
    _check_leaves(path, stored, wanted)

    # Restored to host first: device placement below then matches what a fresh ``init`` returns, so the jitted
    # chunk function sees the same input shardings and is not compiled a second time.
    restore_args = {f"leaf_{i:05d}": ocp.RestoreArgs(restore_type=np.ndarray)
                    for i, w in enumerate(wanted) if math.prod(w["shape"]) > 0}
    arrays = checkpointer.restore(path, args=ocp.args.Composite(
        state=ocp.args.PyTreeRestore(restore_args=restore_args)))["state"] if restore_args else {}
  finally:
    checkpointer.close()
  like_leaves, treedef = jax.tree_util.tree_flatten(like_state)
  leaves = []
  for i, (w, like) in enumerate(zip(wanted, like_leaves)):
    host = arrays.get(f"leaf_{i:05d}")
    host = np.zeros(tuple(w["shape"]), np.dtype(w["dtype"])) if host is None else np.asarray(host, np.dtype(w["dtype"]))
    if place is not None:
      leaves.append(place(host))
    elif isinstance(like, jax.Array) and like.committed:
      leaves.append(jax.device_put(host, like.sharding))
    else:
      leaves.append(jnp.asarray(host))  # uncommitted, on the default device, like the outputs of a fresh init
  return jax.tree_util.tree_unflatten(treedef, leaves), meta


def _checkpointer(ocp: Any) -> Any:
  """An orbax Checkpointer for this process.

  With several processes (``jax.distributed``) each process reads checkpoints alone and only the sweep's process 0
  writes them (host copies of the gathered state), so orbax is told that the calling process is the only one taking
  part and holds no barriers with the others.
  """
  if jax.process_count() == 1:
    return ocp.Checkpointer(ocp.CompositeCheckpointHandler())
  me = jax.process_index()
  mp = ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})
  return ocp.Checkpointer(
      ocp.CompositeCheckpointHandler(composite_options=ocp.CompositeOptions(multiprocessing_options=mp)),
      multiprocessing_options=mp)


def _check_meta(path: str, meta: dict, expected: dict | None) -> None:
  if not expected:
    return
  bad = [k for k in expected if _jsonable(expected[k]) != meta.get(k)]
  if bad:
    k = bad[0]
    raise ValueError(f"checkpoint {path} does not match the expected run: meta field {k!r} is {meta.get(k)!r}, "
                     f"expected {_jsonable(expected[k])!r} (mismatched fields: {bad})")


def _json_default(x: Any) -> Any:
  if dataclasses.is_dataclass(x) and not isinstance(x, type):
    return dataclasses.asdict(x)
  if isinstance(x, (np.generic, np.ndarray, jax.Array)):
    return np.asarray(x).tolist()
  raise TypeError(f"checkpoint meta value of type {type(x).__name__} is not JSON-serializable: {x!r}")


def _jsonable(x: Any) -> Any:
  """``x`` as it reads back from JSON (dataclasses as dicts, tuples as lists, numpy values as Python ones)."""
  return json.loads(json.dumps(x, default=_json_default))


def _check_leaves(path: str, stored: list[dict], wanted: list[dict]) -> None:
  if len(stored) != len(wanted):
    s_paths, w_paths = {l["path"] for l in stored}, {l["path"] for l in wanted}
    raise ValueError(
        f"checkpoint {path} has {len(stored)} arrays but the expected train state has {len(wanted)} (different "
        f"config or code?); only in checkpoint: {sorted(s_paths - w_paths)[:5]}, only expected: "
        f"{sorted(w_paths - s_paths)[:5]}")
  diffs = [(s, w) for s, w in zip(stored, wanted) if s != w]
  if diffs:
    lines = [f"{w['path']}: checkpoint {s['path'] if s['path'] != w['path'] else ''}shape {tuple(s['shape'])} "
             f"{s['dtype']} vs expected shape {tuple(w['shape'])} {w['dtype']}" for s, w in diffs[:5]]
    raise ValueError(f"checkpoint {path} does not match the expected train state (different config, number of "
                     f"models or code?) in {len(diffs)} arrays:\n  " + "\n  ".join(lines))
