"""A Gymnasium env of one grasp-refinement episode, for algorithms outside this package (``pip install
"mjx_grasp[gym]"``).

    from mjx_grasp.gym import GraspRefinementEnv
    from stable_baselines3 import SAC

    env = GraspRefinementEnv(reward="eps_delta", sensing="full")
    # The original's SAC settings (SB3 SAC, docs/fidelity.md): net_arch [256, 256] is SB3's default.
    model = SAC("MlpPolicy", env, learning_rate=1e-4, buffer_size=1_000_000, batch_size=64, gamma=0.99, tau=1e-4,
                train_freq=(32, "step"), gradient_steps=32, learning_starts=100, ent_coef=0.01)
    model.learn(total_timesteps=25_000)

One episode is :class:`mjx_grasp.env.GraspEnv`'s, one env at a time: ``reset`` places the object and the hand from a
case (a fresh training case by default, or ``options={"case": i}`` of the env's test set) and runs the approach,
the closing and the settling; each ``step`` is one policy period (1/3 s) of refinement, lift or hold with the
paper's 9-D action in [-1, 1] (wrist translation and rotation increments, finger motor increments), its observation
(``sensing``: full, normal, binary or none) and its reward (``reward``: eps_delta, eps, delta or beta). The episode
terminates when the env's stages end it; ``info`` then holds ``lift_success``, ``hold_success``, ``end_reason`` and
``hold_slip_mm``. A physics state that became non-finite ends the episode with reward 0 and ``info["nonfinite"]``
(never scored); a case whose object is knocked over on every retry of the closing cannot start an episode, and
``reset`` draws another (training cases) or raises (a test case).

The physics is the config's (``overrides``, e.g. ``("sim.timestep=1/240",)``), on the CPU MuJoCo C unless the
overrides name ``sim.impl`` (``sim.impl=c``: the reference physics, and its one-env step compiles in seconds); each
call steps one env, so this is the slow path next to the batched sweep, meant for comparing algorithms, not for the
paper's protocol.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from mjx_grasp import config as config_lib
from mjx_grasp.env import GraspEnv
from mjx_grasp.types import END_REASONS, OBJECT_TYPES, Stage

#: Training cases drawn before ``reset`` gives up on a sampler whose objects are all knocked over.
RESET_ATTEMPTS = 10


class GraspRefinementEnv(gymnasium.Env):
  """One grasp-refinement episode as a Gymnasium env (see the module docstring).

  Args:
    reward: the reward framework (eps_delta, eps, delta, beta).
    sensing: the sensing framework (full, normal, binary, none).
    overrides: config overrides (``"key=value"``, as the sweep's ``--set``).
    cases: "authors" (the authors' 240 test cases), "generated", a CSV file in the authors' schema, or None (only
      training cases: ``options={"case": i}`` is then refused).
  """

  metadata = {"render_modes": []}

  def __init__(self, reward: str = "eps_delta", sensing: str = "full", overrides: Sequence[str] = (),
               cases: str | None = "authors"):
    overrides = list(overrides)
    if jax.default_backend() == "cpu" and not any(o.strip().startswith("sim.impl=") for o in overrides):
      overrides.insert(0, "sim.impl=c")  # one env at a time on the host: MuJoCo C itself, the reference physics
    cfg = config_lib.apply_overrides(config_lib.default_config(reward=reward, sensing=sensing), overrides)
    self.config = cfg
    self.env = GraspEnv.create(cfg)
    params = self.env.make_params(reward, sensing)
    self.observation_space = spaces.Box(0.0, 1.0, (self.env.observation_size,), np.float32)
    self.action_space = spaces.Box(-1.0, 1.0, (self.env.action_size,), np.float32)
    self._cases = _test_cases(cases)
    self._reset_case = jax.jit(lambda key, case: self.env.reset(key, case, params))
    self._reset_training = jax.jit(lambda key: self.env.reset_training(key, params))
    self._step = jax.jit(lambda state, action: self.env.step(state, action, params))
    self._zero = jnp.zeros(self.env.action_size, jnp.float32)
    self._state = None

  @property
  def num_cases(self) -> int:
    """Test cases ``options={"case": i}`` may name (0 without a test set)."""
    return 0 if self._cases is None else int(np.shape(self._cases.mass)[0])

  def _settle(self, state):
    """Step through the reset phases (approach, closing, settling) until the policy acts or the episode ended."""
    while not bool(state.acting) and not bool(state.done) and not bool(state.nonfinite):
      state = self._step(state, self._zero)
    return state

  def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
    super().reset(seed=seed)
    case_index = (options or {}).get("case")
    if case_index is not None and not 0 <= int(case_index) < self.num_cases:
      raise ValueError(f"options['case'] must be a test case index in [0, {self.num_cases}), got {case_index!r}")
    for _ in range(RESET_ATTEMPTS if case_index is None else 1):
      key = jax.random.PRNGKey(int(self.np_random.integers(0, 2**31 - 1)))
      if case_index is None:
        state = self._reset_training(key)
      else:
        case = jax.tree_util.tree_map(lambda x: x[int(case_index)], self._cases)
        state = self._reset_case(key, case)
      state = self._settle(state)
      if bool(state.acting):
        self._state = state
        return self._observation(state), self._info(state)
    what = f"test case {case_index}" if case_index is not None else f"{RESET_ATTEMPTS} training cases"
    raise RuntimeError(f"no episode could start from {what}: the object was knocked over on every retry of the "
                       f"closing or the physics became non-finite ({END_REASONS[int(state.end_reason)]})")

  def step(self, action):
    if self._state is None:
      raise RuntimeError("call reset() before step()")
    if bool(self._state.done) or bool(self._state.nonfinite):
      raise RuntimeError("the episode has ended; call reset()")
    state = self._settle(self._step(self._state, jnp.asarray(action, jnp.float32)))
    self._state = state
    nonfinite = bool(state.nonfinite)
    terminated = bool(state.done) or nonfinite
    reward = 0.0 if nonfinite else float(state.reward)
    return self._observation(state), reward, terminated, False, self._info(state)

  def _observation(self, state) -> np.ndarray:
    obs = np.asarray(state.obs, np.float32)
    return np.nan_to_num(obs, nan=0.0, posinf=1.0, neginf=0.0) if bool(state.nonfinite) else obs

  def _info(self, state) -> dict[str, Any]:
    info: dict[str, Any] = {"stage": Stage(int(state.stage)).name.lower(),
                            "object_type": OBJECT_TYPES[int(state.object_type)], "nonfinite": bool(state.nonfinite)}
    if bool(state.done) or bool(state.nonfinite):
      slip = float(state.hold_slip)
      info.update(lift_success=bool(state.lift_success), hold_success=bool(state.hold_success),
                  end_reason=END_REASONS[int(state.end_reason)], invalid=bool(state.invalid),
                  hold_slip_mm=1000.0 * slip if np.isfinite(slip) else float("nan"))
    return info


def _test_cases(cases: str | None):
  """The GraspCase batch of a test set (see :class:`GraspRefinementEnv`), or None."""
  if cases is None:
    return None
  from mjx_grasp import cases as cases_lib

  return cases_lib.load_test_set(cases).to_grasp_cases()
