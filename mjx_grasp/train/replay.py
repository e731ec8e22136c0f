"""One model's replay queue: brax's ``UniformSamplingQueue`` through its jit-safe internals, with masked inserts
(only the transitions that count are stored) and sampling from rows fetched by a function (a model's own queue, or
its rows of every model's queues, ``learner.Learner.learn_models``)."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from brax.training import replay_buffers
from brax.training import types as brax_types

from mjx_grasp import rollout
from mjx_grasp.config import SACConfig


class Replay:
  """The replay queue of one model of ``obs_size`` observations and ``act_size`` actions under ``sac_cfg``.

  Attributes:
    queue: brax's ``UniformSamplingQueue`` (its ``init``, ``size`` and ``insert_internal`` are used).
    never_wraps: the queue holds the model's whole budget plus one iteration's rows, so it never rolls.
  """

  def __init__(self, obs_size: int, act_size: int, sac_cfg: SACConfig, budget: int):
    dummy = brax_types.Transition(
        observation=jnp.zeros((obs_size,), jnp.float32),
        action=jnp.zeros((act_size,), jnp.float32),
        reward=jnp.zeros((), jnp.float32),
        discount=jnp.zeros((), jnp.float32),
        next_observation=jnp.zeros((obs_size,), jnp.float32),
    )
    self.queue = replay_buffers.UniformSamplingQueue(
        max_replay_size=sac_cfg.replay_size, dummy_data_sample=dummy, sample_batch_size=sac_cfg.batch_size)
    self.num_envs = sac_cfg.num_envs
    self.batch_size = sac_cfg.batch_size
    # Rows are stored only within the budget, and an insert writes num_envs rows from the queue's end.
    self.never_wraps = sac_cfg.replay_size >= budget + self.num_envs
    self._flatten_rows = jax.vmap(lambda x: jax.flatten_util.ravel_pytree(x)[0])  # brax's layout of a stored row
    self._unflatten_rows = jax.vmap(jax.flatten_util.ravel_pytree(dummy)[1])

  def init(self, key: jax.Array) -> replay_buffers.ReplayBufferState:
    return self.queue.init(key)

  def size(self, state: replay_buffers.ReplayBufferState) -> jax.Array:
    return self.queue.size(state)

  def insert(self, state: replay_buffers.ReplayBufferState, tr: rollout.Transitions, store: jax.Array
             ) -> replay_buffers.ReplayBufferState:
    """Append only the rows where ``store`` (E,) is set: they are moved to the front and the queue end advances by
    their count, so the rows past it are never sampled and are overwritten next time."""
    order = jnp.argsort(~store, stable=True)
    keep = store[order][:, None]
    rows = brax_types.Transition(
        observation=jnp.where(keep, tr.obs[order], 0.0), action=jnp.where(keep, tr.action[order], 0.0),
        reward=jnp.where(keep[:, 0], tr.reward[order], 0.0), discount=tr.discount[order],
        next_observation=jnp.where(keep, tr.next_obs[order], 0.0))
    num_valid = jnp.sum(store).astype(jnp.int32)
    if self.never_wraps:
      # brax's roll of a full queue never happens; under the model vmap its cond would still compute that roll of
      # every model's buffer in every iteration.
      data = jax.lax.dynamic_update_slice_in_dim(state.data, self._flatten_rows(rows), state.insert_position, axis=0)
      return state.replace(data=data, insert_position=state.insert_position + num_valid)
    out = self.queue.insert_internal(state, rows)
    return out.replace(insert_position=out.insert_position - (self.num_envs - num_valid))

  def sample(self, buffer_key: jax.Array, sample_position: jax.Array, insert_position: jax.Array,
             rows: Callable[[jax.Array], jax.Array]) -> tuple[jax.Array, brax_types.Transition]:
    """brax's uniform sampling (``UniformSamplingQueue.sample_internal``) of one batch, its flat rows fetched by
    ``rows(indices)``; returns the next sampling key and the batch."""
    buffer_key, k_sample = jax.random.split(buffer_key)
    idx = jax.random.randint(k_sample, (self.batch_size,), minval=sample_position, maxval=insert_position)
    return buffer_key, self._unflatten_rows(rows(idx))
