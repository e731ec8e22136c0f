"""The env's clock (mjx_grasp.schedule): every tick and step count of a Config, computed in one place."""

from __future__ import annotations

import pytest

from mjx_grasp import config as config_lib
from mjx_grasp.schedule import TICK, Schedule


def test_the_default_schedule_is_the_papers():
  s = Schedule.of(config_lib.Config())
  # 1/3 s policy periods of 20 ticks of 1/60 s (OI §3), 8 physics steps each at dt 1/480.
  assert (s.ticks_per_step, s.substeps) == (20, 8)
  # Approach 0.5 s, closing every 0.05 s for at most 6 s, settle 0.5 s, rewards over the last 0.7 of a period.
  assert (s.approach_ticks, s.close_period_ticks, s.close_timeout_ticks, s.settle_ticks) == (30, 3, 360, 30)
  assert (s.reward_ticks, s.reward_free_ticks) == (14, 6)
  # The observation window: the last 25 ms = 12 physics steps of a period; the ticks before it read no sensor.
  assert (s.obs_substeps, s.first_obs_substep, s.quiet_ticks) == (12, 148, 18)
  assert s.lift_rate == pytest.approx(0.15 / 120)
  # 4 reset attempts of at most 2 + 18 + 2 periods, 15 + 6 + 6 policy steps and a margin of 3.
  assert s.max_periods == 4 * 22 + 27 + 3


def test_the_schedule_follows_the_config():
  cfg = config_lib.apply_overrides(config_lib.Config(), [
      "sim.timestep=1/240", "env.policy_dt=0.5", "env.knock_retries=0", "env.refine_steps=3", "env.lift_steps=2",
      "env.hold_steps=2", "env.settle_time=0"])
  s = Schedule.of(cfg)
  assert (s.substeps, s.ticks_per_step, s.settle_ticks, s.obs_substeps) == (4, 30, 1, 6)
  # One attempt: approach 30 ticks (1 period), closing 360 (12), settle 1 (1); then 3 + 2 + 2 steps.
  assert s.max_periods == 14 + 7 + 3
  assert s.lift_rate == pytest.approx(cfg.env.lift_height / 60)


@pytest.mark.parametrize("override, field", [("env.policy_dt=0.3333", "env.policy_dt"),
                                             ("env.policy_dt=0.01", "env.policy_dt"),
                                             ("sim.timestep=0.003", "sim.timestep")])
def test_times_that_are_not_whole_ticks_are_refused(override, field):
  with pytest.raises(ValueError, match=field.replace(".", r"\.")):
    config_lib.apply_overrides(config_lib.Config(), [override])


def test_tick():
  assert TICK == 1.0 / 60.0
