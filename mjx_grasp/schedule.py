"""The env's clock: the 60 Hz tick, and every count of ticks and physics steps that a Config implies, computed once.

The env runs in policy periods (``env.policy_dt``, 1/3 s) of ticks (1/60 s, the rate at which the original sampled
rewards and stepped its closing rule), each tick ``substeps`` physics steps. :class:`Schedule` holds the counts the
env, the evaluation, the scripted replays and the progress estimates need, so none of them rounds a time itself.
This module imports nothing but the standard library.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any

#: One tick (s): the env samples rewards, reads touch and steps its closing rule at 60 Hz; ``sim.timestep`` and
#: ``env.policy_dt`` must divide into whole ticks.
TICK = 1.0 / 60.0
#: The approach: the hand starts ``APPROACH_DISTANCE`` behind the grasp pose along its approach axis and servos in
#: over ``APPROACH_TIME``.
APPROACH_DISTANCE = 0.05
APPROACH_TIME = 0.5
#: The observation's contact window (s): the contacts of the last 25 ms of a period (the original's 40 Hz bumper
#: messages).
OBS_WINDOW = 0.025
#: Periods added to :attr:`Schedule.max_periods` beyond the longest episode the stages allow.
MAX_PERIODS_MARGIN = 3


def check_timestep(dt: float) -> int:
  """The physics steps per tick of timestep ``dt``.

  Raises:
    ValueError: ``dt`` is not a positive number dividing the tick (naming ``sim.timestep`` and the allowed values).
  """
  substeps = TICK / dt if isinstance(dt, numbers.Real) and math.isfinite(dt) and dt > 0 else 0.0
  if not (abs(substeps - round(substeps)) <= 1e-6 and round(substeps) >= 1):
    allowed = ", ".join(f"1/{60 * n}" for n in (1, 2, 4, 5, 6, 8, 10))
    raise ValueError(f"sim.timestep must be > 0 and divide the 1/60 s reward tick (1/(60 n) s: {allowed}, ...), "
                     f"got {dt!r}")
  return int(round(substeps))


def whole_ticks(seconds: float, field: str) -> int:
  """``seconds`` as a whole number (>= 1) of ticks; ValueError naming ``field`` otherwise."""
  n = seconds / TICK if isinstance(seconds, numbers.Real) and math.isfinite(seconds) and seconds > 0 else 0.0
  if not (abs(n - round(n)) <= 1e-6 and round(n) >= 1):
    raise ValueError(f"{field} must be a whole number of 1/60 s ticks, got {seconds!r}")
  return int(round(n))


@dataclasses.dataclass(frozen=True)
class Schedule:
  """The tick and step counts of one Config (static: they shape the compiled programs).

  Attributes:
    substeps: physics steps per tick (``TICK / sim.timestep``).
    ticks_per_step: ticks per policy period (``env.policy_dt / TICK``).
    approach_ticks: ticks of the approach (``APPROACH_TIME``).
    close_period_ticks: ticks between two closing increments (``env.close_period``; at least 1).
    close_timeout_ticks: ticks after which closing stops (``env.close_timeout``).
    settle_ticks: ticks of the settle (``env.settle_time``; at least 1).
    obs_substeps: physics steps of the observation window (``OBS_WINDOW``; at least 1).
    reward_ticks: the last ticks of a period whose ends are reward samples (``env.reward.window_fraction``).
    lift_rate: lift per tick (m).
    max_periods: an upper bound on an episode's policy periods: every reset attempt (``env.knock_retries`` + 1)
      at its longest, the refine, lift and hold steps, and ``MAX_PERIODS_MARGIN``.
  """

  substeps: int
  ticks_per_step: int
  approach_ticks: int
  close_period_ticks: int
  close_timeout_ticks: int
  settle_ticks: int
  obs_substeps: int
  reward_ticks: int
  lift_rate: float
  max_periods: int

  @classmethod
  def of(cls, cfg: Any) -> Schedule:
    """The schedule of a Config (``cfg.sim`` and ``cfg.env``); ValueError naming the field of a time that is not
    a whole number of ticks or steps."""
    env, dt = cfg.env, cfg.sim.timestep
    tps = whole_ticks(env.policy_dt, "env.policy_dt")
    approach = int(round(APPROACH_TIME / TICK))
    close_timeout = int(round(env.close_timeout / TICK))
    settle = max(1, int(round(env.settle_time / TICK)))
    reset_periods = sum(math.ceil(n / tps) for n in (approach, close_timeout, settle))
    return cls(
        substeps=check_timestep(dt), ticks_per_step=tps, approach_ticks=approach,
        close_period_ticks=max(1, int(round(env.close_period / TICK))), close_timeout_ticks=close_timeout,
        settle_ticks=settle, obs_substeps=max(1, int(round(OBS_WINDOW / dt))),
        reward_ticks=int(round(env.reward.window_fraction * tps)), lift_rate=env.lift_height / (env.lift_steps * tps),
        max_periods=(env.knock_retries + 1) * reset_periods + env.refine_steps + env.lift_steps + env.hold_steps
        + MAX_PERIODS_MARGIN)

  @property
  def reward_free_ticks(self) -> int:
    """Ticks at a period's start before its reward window."""
    return self.ticks_per_step - self.reward_ticks

  @property
  def first_obs_substep(self) -> int:
    """Index of the first physics step of a period inside the observation window."""
    return self.ticks_per_step * self.substeps - self.obs_substeps

  @property
  def quiet_ticks(self) -> int:
    """Ticks at a period's start wholly before the observation window."""
    return self.first_obs_substep // self.substeps
