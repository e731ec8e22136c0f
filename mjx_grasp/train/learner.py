"""One model's SAC learner: a gradient step after SB3's SAC with a fixed entropy coefficient (brax's losses and
gradient update), a learning block of ``grad_steps_per_iter`` steps, and the blocks of many models computed for the
smallest capacity tier that holds the models due (``Learner.learn_models``)."""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import optax
from brax.training import gradients
from brax.training.agents.sac import losses as sac_losses

from mjx_grasp import _mjx_compat
from mjx_grasp.config import SACConfig
from mjx_grasp.train.replay import Replay

#: The learner's carry: (policy params, q params, target q params, policy optimizer state, q optimizer state,
#: replay buffer state).
Carry = tuple[Any, Any, Any, Any, Any, Any]


class Learner:
  """The learning blocks of one model (``networks`` from ``networks.make_networks``; ``replay`` its queue)."""

  def __init__(self, networks: Any, act_size: int, sac_cfg: SACConfig, replay: Replay):
    self.sac_cfg = sac_cfg
    self.replay = replay
    self.policy_optimizer = optax.adam(sac_cfg.learning_rate)
    self.q_optimizer = optax.adam(sac_cfg.learning_rate)
    _, critic_loss, actor_loss = sac_losses.make_losses(
        networks, reward_scaling=sac_cfg.reward_scaling, discounting=sac_cfg.discounting, action_size=act_size)
    self._critic_update = gradients.gradient_update_fn(critic_loss, self.q_optimizer, pmap_axis_name=None)
    self._actor_update = gradients.gradient_update_fn(actor_loss, self.policy_optimizer, pmap_axis_name=None)
    # Fixed entropy coefficient (OI §5.1: ent_coef = 0.01, not learned), so brax's alpha loss is not used.
    self._alpha = jnp.asarray(sac_cfg.entropy_coef, jnp.float32)

  def grad_step(self, rows: Callable[[jax.Array], jax.Array], carry: Carry, key: jax.Array):
    """One gradient step: a batch, the critic update, the actor update against the new critics, the Polyak update
    of the target critics. Returns (the new carry, (critic loss, actor loss))."""
    policy_params, q_params, target_q_params, p_opt, q_opt, buffer_state = carry
    buffer_key, batch = self.replay.sample(buffer_state.key, buffer_state.sample_position,
                                           buffer_state.insert_position, rows)
    buffer_state = buffer_state.replace(key=buffer_key)
    # No time-limit truncation exists in this task, so brax's truncation mask is all zeros.
    batch = batch._replace(extras={"state_extras": {"truncation": jnp.zeros_like(batch.reward)}, "policy_extras": {}})
    k_critic, k_actor = jax.random.split(key)
    c_loss, q_params, q_opt = self._critic_update(
        q_params, policy_params, None, target_q_params, self._alpha, batch, k_critic, optimizer_state=q_opt)
    a_loss, policy_params, p_opt = self._actor_update(
        policy_params, None, q_params, self._alpha, batch, k_actor, optimizer_state=p_opt)
    tau = self.sac_cfg.tau
    target_q_params = jax.tree_util.tree_map(lambda t, q: t * (1.0 - tau) + q * tau, target_q_params, q_params)
    return (policy_params, q_params, target_q_params, p_opt, q_opt, buffer_state), (c_loss, a_loss)

  def learn_rows(self, rows: Callable[[jax.Array], jax.Array], carry: Carry, key: jax.Array):
    """One learning block (``grad_steps_per_iter`` gradient steps); ``carry``'s buffer state is read only for its
    sampling key and positions, its rows come from ``rows(idx)``. Returns (carry, mean critic loss, mean actor
    loss)."""
    keys = jax.random.split(key, self.sac_cfg.grad_steps_per_iter)
    carry, (c_losses, a_losses) = jax.lax.scan(functools.partial(self.grad_step, rows), carry, keys)
    return carry, jnp.mean(c_losses), jnp.mean(a_losses)

  def learn(self, carry: Carry, key: jax.Array):
    """One model's learning block from its own queue."""
    if self.sac_cfg.grad_steps_per_iter == 0:
      return self.skip(carry, key)
    data = carry[-1].data
    return self.learn_rows(lambda idx: jnp.take(data, idx, axis=0, mode="wrap"), carry, key)

  @staticmethod
  def skip(carry: Carry, key: jax.Array):
    del key
    return carry, jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32)

  def learn_models(self, carry: Carry, do_learn: jax.Array, keys: jax.Array, capacities: Sequence[int]):
    """The learning blocks of M models (leading axis of every leaf) where ``do_learn`` (M,) is set.

    Under the model vmap a cond is a select: every model would compute a block. ``capacities`` are the gathered
    tiers, model counts below M (``protocol.learn_capacities``). When at most K of a tier are due this iteration
    (the smallest such K), their blocks are computed for K models only: the due ones (and, to fill K, some that are
    not, whose results are dropped), gathered, stepped and scattered back; each reads its own rows of the queues in
    place. When more are due than the largest tier holds (always, with no tier), all M compute one (the select);
    when none is (and there is a tier), nothing is computed. A model's block is the same in every case (to float
    rounding): which models learn together never changes what one learns.
    """
    m = do_learn.shape[0]
    zeros = jnp.zeros((m,), jnp.float32)
    if self.sac_cfg.grad_steps_per_iter == 0:
      return carry, zeros, zeros
    # The queues' rows are only read: they stay out of the carry the branches step and return (no copy of them).
    *nets, buffer_state = carry
    data = buffer_state.data
    n_rows = data.shape[1]
    carry = (*nets, buffer_state.replace(data=jnp.zeros((m,), data.dtype)))

    # Learning blocks of a batch of models (carries, model indices, keys), each reading its own rows of the queues.
    blocks = jax.vmap(lambda c, model, k: self.learn_rows(lambda idx: data[model, jnp.mod(idx, n_rows)], c, k))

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
