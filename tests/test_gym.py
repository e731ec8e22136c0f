"""mjx_grasp.gym: the Gymnasium env of one episode passes Gymnasium's own checker and runs an episode to its end.

One env of the CPU physics (MuJoCo C, the env's default on the CPU) at 1/120 s with a short refine, lift and hold
(the sweep tests' sizes), compiled once for the module.
"""

from __future__ import annotations

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from mjx_grasp.gym import GraspRefinementEnv  # noqa: E402
from mjx_grasp.types import END_REASONS  # noqa: E402

OVERRIDES = ("sim.timestep=1/120", "env.refine_steps=3", "env.lift_steps=2", "env.hold_steps=2")


@pytest.fixture(scope="module")
def env():
  return GraspRefinementEnv(reward="eps_delta", sensing="full", overrides=OVERRIDES)


def test_passes_gymnasiums_env_checker(env):
  from gymnasium.utils.env_checker import check_env

  check_env(env, skip_render_check=True)
  assert env.observation_space.shape == (70,) and env.action_space.shape == (9,)
  assert env.config.sim.impl == "c"  # the CPU default: MuJoCo C
  assert GraspRefinementEnv(overrides=("sim.impl=jax",), cases=None).config.sim.impl == "jax"


def test_an_episode_on_a_test_case_ends_with_its_outcome(env):
  obs, info = env.reset(seed=3, options={"case": 0})
  assert obs.shape == (70,) and obs.dtype == np.float32 and info["stage"] == "refine"
  assert info["object_type"] == "sphere"  # the authors' first case
  rewards, steps, terminated = [], 0, False
  while not terminated:
    obs, reward, terminated, truncated, info = env.step(np.zeros(9, np.float32))
    assert not truncated and env.observation_space.contains(obs)
    rewards.append(reward)
    steps += 1
    assert steps <= 3 + 2 + 2, "the episode ends after its refine, lift and hold steps"
  assert steps == 7 or info["end_reason"] not in ("held",)
  assert info["end_reason"] in END_REASONS and info["end_reason"] != "unfinished"
  assert isinstance(info["hold_success"], bool) and info["hold_success"] == (info["end_reason"] == "held")
  assert all(np.isfinite(rewards))
  with pytest.raises(RuntimeError, match="call reset"):
    env.step(np.zeros(9, np.float32))


def test_refuses_a_case_outside_the_test_set(env):
  with pytest.raises(ValueError, match=r"options\['case'\] must be a test case index in \[0, 240\)"):
    env.reset(options={"case": 240})
