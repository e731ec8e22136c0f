"""Reward frameworks as small pure functions of grasp metrics (SPEC §5, OI §2.5)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_grasp.config import RewardConfig
from mjx_grasp.names import TERM_NAMES  # noqa: F401 -- the terms of reward_terms, re-exported
from mjx_grasp.types import REWARD_FRAMEWORKS


def framework_index(name: str) -> int:
  if name not in REWARD_FRAMEWORKS:
    raise ValueError(f"reward framework must be one of {REWARD_FRAMEWORKS}, got {name!r}")
  return REWARD_FRAMEWORKS.index(name)


def eps_term(epsilon_f: jax.Array, epsilon_tau: jax.Array, cfg: RewardConfig) -> jax.Array:
  """eps = (eps_f / 0.7 + w * eps_tau / 0.03) / (1 + w), unclipped."""
  return (epsilon_f / cfg.eps_f_norm + cfg.w_eps_torque * epsilon_tau / cfg.eps_tau_norm) / (1.0 + cfg.w_eps_torque)


def delta_term(delta: jax.Array, cfg: RewardConfig) -> jax.Array:
  """delta' = clip(delta, 0, 12) / 12."""
  return jnp.clip(delta, 0.0, cfg.delta_clip) / cfg.delta_clip


def sample_reward(framework: jax.Array, epsilon_f, epsilon_tau, delta_cur, delta_task, refining: jax.Array,
                  cfg: RewardConfig) -> tuple[jax.Array, jax.Array]:
  """One reward sample and its terms.

  Args:
    framework: () int index into REWARD_FRAMEWORKS (traced, so configurations can share a batch).
    epsilon_f, epsilon_tau, delta_cur, delta_task: () metrics of the current contacts.
    refining: () bool, the stage when the sample is taken is REFINE (delta_task) rather than LIFT/HOLD (delta_cur).
    cfg: weights and normalizers.

  Returns:
    (reward (), terms (len(TERM_NAMES),)). beta gives 0 here; its terminal +1 is added by the env.
  """
  eps = eps_term(epsilon_f, epsilon_tau, cfg)
  delta = delta_term(jnp.where(refining, delta_task, delta_cur), cfg)
  eps_delta = (eps + cfg.w_delta * delta) / (1.0 + cfg.w_delta)
  r = jnp.stack([eps_delta, eps, delta, jnp.zeros_like(eps)])[framework]
  terms = jnp.stack([epsilon_f, epsilon_tau, delta_cur, delta_task, eps, delta, r])
  return r, terms


def terminal_bonus(framework: jax.Array, hold_success: jax.Array) -> jax.Array:
  """beta: +1 on the final step of an episode whose object is still held."""
  beta = REWARD_FRAMEWORKS.index("beta")
  return jnp.where((framework == beta) & hold_success, 1.0, 0.0)
