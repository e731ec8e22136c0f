"""A tiny env with the interface of ``mjx_grasp.rollout``: a 2-D point must reach a target.

Cheap to compile, so the SAC tests exercise the full training path in seconds. The point starts in [-1, 1]^2, an
action in [-1, 1]^2 moves it by at most ``speed`` per axis, and the reward is ``params['reward_scale']`` times the
progress towards the target plus a bonus of 1 on arrival. An episode ends on arrival (``lift_success``; arriving
within ``hold_steps`` steps is ``hold_success``) or after ``max_steps`` steps. ``object_type`` is drawn uniformly
from 3 types so logs are exercised, and a fixed fraction of episodes (decided by the reset key, so deterministic)
turns non-finite at step ``blowup_step``, to test that such transitions are discarded.

Like the grasp env, an episode may begin with ``reset_steps`` non-acting steps (``acting`` False: the action is
ignored, nothing moves, no reward), and a fraction ``invalid_prob`` of episodes ends at the end of that phase with
``invalid`` set (the grasp env's "knocked over on every retry").

Less sensing: with ``observe_pos=False`` the observation is ``target - pos`` alone (2 values). With ``padded=True``
it is always the 4 values, and a model whose ``params['variant']`` is 1 reads 0 for ``pos`` (the grasp env's padded
observation of several sensing frameworks: ``observation_maps``, ``observation_variant``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ToyState:
  """One toy env's state.

  Attributes:
    pos: (2,) point position.
    target: (2,) target position.
    obs: (4,) ``[target - pos, pos]``.
    reward: () float32.
    done: () bool.
    nonfinite: () bool.
    episode_return: () float32.
    lift_success: () bool, reached the target.
    hold_success: () bool, reached the target within ``hold_steps`` steps.
    object_type: () int32 in 0..2.
    step_count: () int32.
    reward_terms: (2,) float32, [progress, arrival bonus] of the last step.
    acting: () bool, the next step consumes the action (False during the reset phase).
    invalid: () bool, the episode ended invalid at the end of the reset phase.
    phase: () int32, reset-phase steps taken.
    blowup: () bool, this episode turns non-finite at ``blowup_step``.
    give_up: () bool, this episode ends invalid when its reset phase ends.
  """

  pos: jax.Array
  target: jax.Array
  obs: jax.Array
  reward: jax.Array
  done: jax.Array
  nonfinite: jax.Array
  episode_return: jax.Array
  lift_success: jax.Array
  hold_success: jax.Array
  object_type: jax.Array
  step_count: jax.Array
  reward_terms: jax.Array
  acting: jax.Array
  invalid: jax.Array
  phase: jax.Array
  blowup: jax.Array
  give_up: jax.Array


class ToyEnv:
  """2-D reach task; ``reset``/``step`` for ONE env, with a per-configuration ``params`` dict."""

  observation_size = 4
  action_size = 2

  def __init__(self, uses_params: bool = True, max_steps: int = 10, hold_steps: int = 5, speed: float = 0.25,
               radius: float = 0.15, blowup_prob: float = 0.04, blowup_step: int = 3, reset_steps: int = 0,
               invalid_prob: float = 0.0, observe_pos: bool = True, padded: bool = False):
    self.uses_params = uses_params
    self.max_steps = max_steps
    self.hold_steps = hold_steps
    self.speed = speed
    self.radius = radius
    self.blowup_prob = blowup_prob
    self.blowup_step = blowup_step
    self.reset_steps = reset_steps
    self.invalid_prob = invalid_prob
    self.observe_pos = observe_pos
    self.padded = padded
    if not observe_pos:
      self.observation_size = 2

  @property
  def observation_maps(self):
    return (jnp.arange(4), jnp.arange(2)) if self.padded else None

  def observation_variant(self, params):
    return jnp.asarray(params["variant"], jnp.int32)

  def _obs(self, target, pos, params):
    if not self.observe_pos:
      return target - pos
    seen = jnp.where(params["variant"] == 1, 0.0, pos) if self.padded else pos
    return jnp.concatenate([target - pos, seen])

  @staticmethod
  def default_params(reward_scale: float = 1.0) -> dict:
    return {"reward_scale": jnp.asarray(reward_scale, jnp.float32)}

  def _scale(self, params):
    return params["reward_scale"] if self.uses_params else jnp.float32(1.0)

  def reset(self, key: jax.Array, params: dict | None = None) -> ToyState:
    # The case distribution does not depend on the configuration; only a padded observation reads params.
    # One draw for the whole case keeps the compiled reset small.
    u = jax.random.uniform(key, (7,), jnp.float32)
    pos, target = 2.0 * u[0:2] - 1.0, 2.0 * u[2:4] - 1.0
    return ToyState(
        pos=pos, target=target, obs=self._obs(target, pos, params),
        reward=jnp.zeros((), jnp.float32), done=jnp.zeros((), bool), nonfinite=jnp.zeros((), bool),
        episode_return=jnp.zeros((), jnp.float32), lift_success=jnp.zeros((), bool),
        hold_success=jnp.zeros((), bool), object_type=jnp.minimum(jnp.floor(3.0 * u[4]), 2).astype(jnp.int32),
        step_count=jnp.zeros((), jnp.int32), reward_terms=jnp.zeros((2,), jnp.float32),
        acting=jnp.asarray(self.reset_steps == 0), invalid=jnp.zeros((), bool), phase=jnp.zeros((), jnp.int32),
        blowup=u[5] < self.blowup_prob, give_up=(u[6] < self.invalid_prob) & (self.reset_steps > 0))

  def step(self, state: ToyState, action: jax.Array, params: dict | None = None) -> ToyState:
    acting = state.acting
    pos = state.pos + acting * self.speed * jnp.clip(action, -1.0, 1.0)
    old_dist = jnp.linalg.norm(state.target - state.pos)
    dist = jnp.linalg.norm(state.target - pos)
    reached = acting & (dist < self.radius)
    step_count = state.step_count + acting.astype(jnp.int32)
    progress = jnp.where(acting, old_dist - dist, 0.0)
    bonus = reached.astype(jnp.float32)
    reward = self._scale(params) * (progress + bonus)
    phase = state.phase + (~acting).astype(jnp.int32)
    phase_over = ~acting & (phase >= self.reset_steps)
    invalid = phase_over & state.give_up
    nonfinite = acting & state.blowup & (step_count == self.blowup_step)
    # A blow-up poisons the state the way diverged physics would.
    nan = jnp.where(nonfinite, jnp.nan, 0.0)
    pos = pos + nan
    reward = reward + nan
    episode_return = state.episode_return + reward
    done = ((acting & (reached | (step_count >= self.max_steps))) | invalid) & ~nonfinite
    return state.replace(
        pos=pos, obs=self._obs(state.target, pos, params), reward=reward, done=done, nonfinite=nonfinite,
        episode_return=episode_return, lift_success=reached, hold_success=reached & (step_count <= self.hold_steps),
        step_count=step_count, reward_terms=jnp.stack([progress, bonus]) + nan,
        acting=(acting | phase_over) & ~done, invalid=invalid, phase=phase)
