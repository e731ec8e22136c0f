"""The refine -> lift -> hold schedule, termination and success rules (SPEC §6, OI §3.2)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_grasp.config import EnvConfig
from mjx_grasp.types import END_REASONS, Stage


class StageUpdate(NamedTuple):
  """The verdicts of one policy step (:func:`advance`): the next ``stage`` and ``stage_step``, whether the episode
  ended (``done``), this step's ``lift_success`` and ``hold_success``, and ``reason``: () int32 index into
  END_REASONS of why the episode ended with this step ("unfinished" if it did not)."""

  stage: jax.Array
  stage_step: jax.Array
  done: jax.Array
  lift_success: jax.Array
  hold_success: jax.Array
  reason: jax.Array


def advance(stage: jax.Array, stage_step: jax.Array, cfg: EnvConfig, *, moved_too_far: jax.Array,
            joint_limit_hit: jax.Array, lifted: jax.Array) -> StageUpdate:
  """Stage update after one policy step (called with the stage that was active during the step).

  Args:
    stage: () int32 policy stage of the step just taken (REFINE, LIFT or HOLD).
    stage_step: () int32 steps already completed in that stage before this one.
    moved_too_far: () bool, the object moved more than obj_shift_tol since the start of refinement.
    joint_limit_hit: () bool, a proximal joint reached joint_limit.
    lifted: () bool, the object touches neither ground nor mount now.

  Returns:
    the :class:`StageUpdate`.
  """
  n = stage_step + 1
  refine, lift, hold = stage == Stage.REFINE, stage == Stage.LIFT, stage == Stage.HOLD
  early = refine & (moved_too_far | joint_limit_hit)
  refine_over = refine & (n >= cfg.refine_steps)
  lift_over = lift & (n >= cfg.lift_steps)
  lift_success = lift_over & lifted
  dropped = (lift_over & ~lifted) | (hold & ~lifted)
  hold_over = hold & (n >= cfg.hold_steps)
  hold_success = hold_over & lifted
  done = early | dropped | hold_over
  r = END_REASONS.index
  reason = jnp.select(
      [refine & moved_too_far, refine & joint_limit_hit, lift_over & ~lifted, hold & ~lifted, hold_over],
      [r("moved_in_refine"), r("joint_limit"), r("dropped_in_lift"), r("dropped_in_hold"), r("held")],
      r("unfinished"))
  next_stage = jnp.select([done, refine_over, lift_over], [Stage.DONE, Stage.LIFT, Stage.HOLD], stage)
  next_step = jnp.where(next_stage == stage, n, 0)
  return StageUpdate(stage=next_stage.astype(jnp.int32), stage_step=next_step.astype(jnp.int32), done=done,
                     lift_success=lift_success, hold_success=hold_success, reason=reason.astype(jnp.int32))


def track_hold_slip(policy_step: jax.Array, stage: jax.Array, next_stage: jax.Array, in_palm: jax.Array,
                    hold_start: jax.Array, hold_slip: jax.Array) -> tuple[jax.Array, jax.Array]:
  """The in-hand slip over the hold, updated after one step.

  Args:
    policy_step: () bool, the step was a policy step.
    stage, next_stage: () int32 stage during the step and after it (``advance``'s ``stage``).
    in_palm: (3,) object position in the palm (shell) frame after the step.
    hold_start: (3,) the position in the palm frame when the hold began (from the step that ended the lift).
    hold_slip: () displacement so far (NaN before the hold).

  Returns:
    ``(hold_start, hold_slip)``: a lift step that starts the hold records ``in_palm`` and a slip of 0; a hold step
    gives the displacement of ``in_palm`` from ``hold_start``; any other step keeps both.
  """
  begins = policy_step & (stage == Stage.LIFT) & (next_stage == Stage.HOLD)
  in_hold = policy_step & (stage == Stage.HOLD)
  start = jnp.where(begins, in_palm, hold_start)
  slip = jnp.where(in_hold, jnp.linalg.norm(in_palm - hold_start), jnp.where(begins, 0.0, hold_slip))
  return start, slip
