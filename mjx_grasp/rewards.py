"""Reward frameworks as small pure functions of grasp metrics (SPEC §5, OI §2.5)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_grasp.config import RewardConfig
from mjx_grasp.names import TERM_NAMES  # noqa: F401 -- the terms of reward_terms, re-exported
from mjx_grasp.types import REWARD_FRAMEWORKS


class RewardWeights(NamedTuple):
  """A reward framework as weights (each () float32, traced, so models of different frameworks share one batch).

  Every framework of the paper is linear in the same three terms: a sample's reward is ``(eps * eps' + delta *
  delta') / norm`` (:func:`eps_term`, :func:`delta_term`), and the final step of an episode whose object is still
  held adds ``bonus``.
  """

  eps: jax.Array
  delta: jax.Array
  norm: jax.Array
  bonus: jax.Array


def reward_weights(framework: str, cfg: RewardConfig) -> RewardWeights:
  """The weights of reward framework ``framework`` (one of REWARD_FRAMEWORKS) under ``cfg``'s ``w_delta``.

  eps_delta: (eps' + w_delta delta') / (1 + w_delta); eps: eps'; delta: delta'; beta: 0 per sample and +1 on a held
  final step (SPEC §5). Weights of 0 and 1 and a norm of 1 leave the other frameworks' rewards exactly their term.

  Raises:
    ValueError: ``framework`` is not one of REWARD_FRAMEWORKS (the message names ``env.reward.framework``).
  """
  if framework not in REWARD_FRAMEWORKS:
    raise ValueError(f"env.reward.framework must be one of {', '.join(REWARD_FRAMEWORKS)}; got {framework!r}")
  w = cfg.w_delta
  weights = {"eps_delta": (1.0, w, 1.0 + w, 0.0), "eps": (1.0, 0.0, 1.0, 0.0), "delta": (0.0, 1.0, 1.0, 0.0),
             "beta": (0.0, 0.0, 1.0, 1.0)}[framework]
  return RewardWeights(*(jnp.float32(x) for x in weights))


def stack_weights(weights: Sequence[RewardWeights]) -> RewardWeights:
  """Many models' weights with a leading model axis."""
  return jax.tree.map(lambda *xs: jnp.stack(xs), *weights)


def eps_term(epsilon_f: jax.Array, epsilon_tau: jax.Array, cfg: RewardConfig) -> jax.Array:
  """eps = (eps_f / 0.7 + w * eps_tau / 0.03) / (1 + w), unclipped."""
  return (epsilon_f / cfg.eps_f_norm + cfg.w_eps_torque * epsilon_tau / cfg.eps_tau_norm) / (1.0 + cfg.w_eps_torque)


def delta_term(delta: jax.Array, cfg: RewardConfig) -> jax.Array:
  """delta' = clip(delta, 0, 12) / 12."""
  return jnp.clip(delta, 0.0, cfg.delta_clip) / cfg.delta_clip


def sample_reward(weights: RewardWeights, epsilon_f, epsilon_tau, delta_cur, delta_task, refining: jax.Array,
                  cfg: RewardConfig) -> tuple[jax.Array, jax.Array]:
  """One reward sample and its terms.

  Args:
    weights: the model's reward framework (:func:`reward_weights`).
    epsilon_f, epsilon_tau, delta_cur, delta_task: () metrics of the current contacts.
    refining: () bool, the stage when the sample is taken is REFINE (delta_task) rather than LIFT/HOLD (delta_cur).
    cfg: normalizers.

  Returns:
    (reward (), terms (len(TERM_NAMES),)). The terminal bonus is not part of it (:func:`terminal_bonus`).
  """
  eps = eps_term(epsilon_f, epsilon_tau, cfg)
  delta = delta_term(jnp.where(refining, delta_task, delta_cur), cfg)
  r = (weights.eps * eps + weights.delta * delta) / weights.norm
  terms = jnp.stack([epsilon_f, epsilon_tau, delta_cur, delta_task, eps, delta, r])
  return r, terms


def terminal_bonus(weights: RewardWeights, hold_success: jax.Array) -> jax.Array:
  """The reward added on the final step of an episode: ``weights.bonus`` (beta: +1) when the object is still held."""
  return jnp.where(hold_success, weights.bonus, 0.0)
