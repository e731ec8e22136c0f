"""The protocol's arithmetic: iterations, step budgets, the learner's capacity tiers and the tail program's size, and
the checks of a SAC config."""

from __future__ import annotations

import math

import jax

from mjx_grasp.config import SACConfig
from mjx_grasp.train.state import TrainState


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


def validate(sac_cfg: SACConfig) -> None:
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
