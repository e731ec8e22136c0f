"""The model's training state, its episode log and the function tables ``make_train`` and ``make_batched`` return."""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
from brax.training import replay_buffers
from brax.training.agents.sac import networks as sac_networks
from flax import struct

from mjx_grasp import rollout
from mjx_grasp.config import SACConfig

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
