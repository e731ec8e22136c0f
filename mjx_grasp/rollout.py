"""Batched stepping of one model's E envs, with per-env reset to a freshly sampled case.

This is the envs-within-a-model vmap site of the design: ``env.reset`` and ``env.step`` are written for one env and
are vmapped here. Everything else about a model (its policy, its replay buffer) lives in ``mjx_grasp.train``.

Env interface (duck-typed; ``tests/toy_env.py`` is a minimal example):
  * ``observation_size: int`` and ``action_size: int`` (actions lie in [-1, 1]^action_size);
  * ``reset(key) -> state`` and ``step(state, action) -> state`` for ONE env, or, when the env declares
    ``uses_params = True``, ``reset(key, params)`` and ``step(state, action, params)`` where ``params`` is a traced
    pytree of per-configuration data (so configurations with equal shapes can share one vmapped batch);
  * ``state`` is a pytree dataclass with at least ``obs`` (O,) float32, ``reward`` () float32, ``done`` () bool (true
    terminal), ``nonfinite`` () bool (the physics blew up; the episode ends and the transition is discarded),
    ``episode_return`` () float32, ``lift_success`` () bool, ``hold_success`` () bool, ``object_type`` () int32,
    ``step_count`` () int32 and ``reward_terms`` (an array or small pytree of per-step logged terms);
  * optional state fields: ``acting`` () bool, the next step consumes the policy's action (an env that runs its
    reset phases, e.g. closing the fingers, inside ``step`` sets it False there; such steps are no policy transitions:
    never stored, never counted as env steps); ``invalid`` () bool, the episode ended without a policy outcome (e.g.
    the object was knocked over on every reset retry). Absent fields read as ``acting = True``, ``invalid = False``.
  * optional padded observations: ``observation_maps``, a tuple of (n_k,) int arrays or None, and
    ``observation_variant(params) -> () int32``. An env whose models observe different subsets of one padded
    observation (the others' entries always 0) gives, per variant k, the positions of its n_k observed entries; a
    model observes variant ``observation_variant(params)``. ``train.make_train`` then starts each model from the
    networks of its unpadded n_k inputs (``observation_maps`` and ``observation_variant`` below).

Reset protocol: every episode starts from ``env.reset`` called with a key that was never used before, so each new
episode draws a fresh case (no cached first state). An env whose episode ended stays "pending" (its terminal state is
kept, with ``done`` or ``nonfinite`` set) until a reset slot is free; with ``max_resets=None`` every ended env is
reset in the same call, so no env ever waits. Capping ``max_resets`` bounds the number of (possibly expensive) resets
computed per call, because under vmap every slot is computed whether or not it is used; a waiting env is not stepped
and contributes no transition.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_grasp import _mjx_compat

PyTree = Any

#: Name scope of the resets of ended episodes (it labels their device time in profiles).
SCOPE_RESET = "rollout.reset"


class EnvGroups:
  """E envs as consecutive groups, each stepped by its own env (e.g. one object type per group, each on a scene with
  fewer colliders). Every env of the batch belongs to one group for its whole life; its resets draw from that
  group's env.

  The group envs must agree on observation_size, action_size and uses_params, and produce states whose fields
  (obs, reward, done, ...) have the same per-env shapes. Their physics states may differ in shape, so the batched
  state is a tuple with one batched state per group; ``observations``, ``pending_mask`` and ``acting_mask`` and the
  transitions of ``step_envs`` are concatenated over the groups in order.

  Args:
    envs: one env per group.
    sizes: envs in each group (the batch size E is their sum).
  """

  def __init__(self, envs, sizes):
    envs, sizes = tuple(envs), tuple(int(n) for n in sizes)
    if not envs or len(envs) != len(sizes) or min(sizes) < 1:
      raise ValueError(f"EnvGroups: need one size >= 1 per env, got {len(envs)} envs and sizes {sizes}")
    for name in ("observation_size", "action_size"):
      values = {getattr(e, name) for e in envs}
      if len(values) != 1:
        raise ValueError(f"EnvGroups: the envs disagree on {name}: {sorted(values)}")
    if len({uses_params(e) for e in envs}) != 1:
      raise ValueError("EnvGroups: the envs disagree on uses_params")
    maps = [observation_maps(e) for e in envs]
    if len({None if m is None else tuple(tuple(np.asarray(x).tolist()) for x in m) for m in maps}) != 1:
      raise ValueError("EnvGroups: the envs disagree on observation_maps")
    self.envs, self.sizes = envs, sizes

  @property
  def num_envs(self) -> int:
    return sum(self.sizes)

  @property
  def observation_size(self) -> int:
    return self.envs[0].observation_size

  @property
  def action_size(self) -> int:
    return self.envs[0].action_size

  @property
  def uses_params(self) -> bool:
    return uses_params(self.envs[0])

  @property
  def observation_maps(self) -> tuple[np.ndarray, ...] | None:
    return observation_maps(self.envs[0])

  def observation_variant(self, params: PyTree) -> jax.Array:
    return observation_variant(self.envs[0], params)

  def bounds(self) -> list[tuple[int, int]]:
    """[start, stop) of each group in the batch."""
    out, lo = [], 0
    for n in self.sizes:
      out.append((lo, lo + n))
      lo += n
    return out


def split_sizes(num_envs: int, num_groups: int) -> tuple[int, ...]:
  """``num_envs`` in ``num_groups`` near-equal consecutive groups, the larger first (32, 3 -> (11, 11, 10))."""
  if num_envs < num_groups:
    raise ValueError(f"num_envs ({num_envs}) must be at least the number of groups ({num_groups})")
  base, extra = divmod(num_envs, num_groups)
  return tuple(base + (k < extra) for k in range(num_groups))


def _is_grouped(states: PyTree) -> bool:
  return isinstance(states, tuple)


def _concat(trees) -> PyTree:
  return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs, axis=0), *trees)


def observations(states: PyTree) -> jax.Array:
  """(E, O) observations of batched env states (grouped or not)."""
  if _is_grouped(states):
    return jnp.concatenate([s.obs for s in states], axis=0)
  return states.obs


@struct.dataclass
class EpisodeEnd:
  """Records of the episodes that ended in one batched step (shapes for E envs).

  Attributes:
    done: (E,) bool, an episode ended at this step (true terminal, non-finite physics or invalid). Fields below are
      meaningful only where ``done`` is set.
    nonfinite: (E,) bool, the episode ended because the physics state became non-finite; it is no policy outcome.
    invalid: (E,) bool, the env declared the episode invalid (no policy outcome, e.g. knocked over on every retry).
    lift_success: (E,) bool.
    hold_success: (E,) bool.
    object_type: (E,) int32.
    episode_return: (E,) float32, the undiscounted return of the ended episode.
    length: (E,) int32, policy steps of the ended episode.
    episode_terms: (E, K) sums of the env's per-step reward terms over the ended episode (K = 0 for an env
      without ``episode_terms``).
    end_reason: (E,) int32, why the episode ended (index into ``types.END_REASONS``; 0 for an env without
      ``end_reason``).
    hold_slip: (E,) float32, m, the object's in-hand slip over the hold (NaN without a hold or ``hold_slip``).
  """

  done: jax.Array
  nonfinite: jax.Array
  invalid: jax.Array
  lift_success: jax.Array
  hold_success: jax.Array
  object_type: jax.Array
  episode_return: jax.Array
  length: jax.Array
  episode_terms: jax.Array
  end_reason: jax.Array
  hold_slip: jax.Array


@struct.dataclass
class Transitions:
  """What one batched step produced (shapes for E envs, O observations, A actions).

  Attributes:
    obs: (E, O) float32, observation the action was chosen from.
    action: (E, A) float32.
    reward: (E,) float32.
    discount: (E,) float32, 0 at a true terminal, else 1 (episodes have no time-limit truncation).
    next_obs: (E, O) float32, the observation after the step: at an episode end this is the final observation of the
      finished episode, never the reset observation. Zeroed where ``valid`` is False so no NaN travels on.
    valid: (E,) bool, the transition may be stored and learned from (a policy step that stayed finite).
    active: (E,) bool, the env was stepped (False: it was waiting for a reset slot).
    policy_step: (E,) bool, the step consumed the policy's action (active and the state was ``acting``); policy
      steps, finite or not, are what env-step counts and budgets count.
    reward_terms: pytree of (E, ...) per-step reward terms as the env logs them (zeroed where not valid).
    episode: EpisodeEnd records of the episodes that ended at this step.
  """

  obs: jax.Array
  action: jax.Array
  reward: jax.Array
  discount: jax.Array
  next_obs: jax.Array
  valid: jax.Array
  active: jax.Array
  policy_step: jax.Array
  reward_terms: PyTree
  episode: EpisodeEnd


def uses_params(env: Any) -> bool:
  """Whether ``env.reset``/``env.step`` take a per-configuration ``params`` argument."""
  return bool(getattr(env, "uses_params", False))


def observation_maps(env: Any) -> tuple[np.ndarray, ...] | None:
  """The env's padded-observation variants (see the module docstring), or None when every model observes it all."""
  maps = getattr(env, "observation_maps", None)
  return None if maps is None else tuple(np.asarray(m, np.int64) for m in maps)


def observation_variant(env: Any, env_params: PyTree) -> jax.Array:
  """() int32: the variant of ``observation_maps`` that the model of ``env_params`` observes."""
  return env.observation_variant(env_params)


def env_reset(env: Any, key: jax.Array, env_params: PyTree = None) -> PyTree:
  """Reset ONE env, forwarding ``env_params`` only to envs that declare ``uses_params``."""
  return env.reset(key, env_params) if uses_params(env) else env.reset(key)


def env_step(env: Any, state: PyTree, action: jax.Array, env_params: PyTree = None) -> PyTree:
  """Step ONE env, forwarding ``env_params`` only to envs that declare ``uses_params``."""
  return env.step(state, action, env_params) if uses_params(env) else env.step(state, action)


def reset_envs(env: Any, key: jax.Array, num_envs: int, env_params: PyTree = None) -> PyTree:
  """Reset ``num_envs`` envs, each from its own key.

  Args:
    env: the env (see the module docstring).
    key: (2,) PRNG key; split into one key per env.
    num_envs: E.
    env_params: per-configuration params shared by all E envs (no env axis), or None.

  Returns:
    Batched env state with a leading (E,) axis.
  """
  if isinstance(env, EnvGroups):
    if num_envs != env.num_envs:
      raise ValueError(f"reset_envs: num_envs ({num_envs}) must equal the groups' total {env.num_envs}")
    keys = jax.random.split(key, num_envs)
    return tuple(jax.vmap(lambda k, e=e: env_reset(e, k, env_params))(keys[lo:hi])
                 for e, (lo, hi) in zip(env.envs, env.bounds()))
  keys = jax.random.split(key, num_envs)
  return jax.vmap(lambda k: env_reset(env, k, env_params))(keys)


def pending_mask(states: PyTree) -> jax.Array:
  """(E,) bool: envs whose episode has ended and which wait for a reset (they are not stepped)."""
  if _is_grouped(states):
    return jnp.concatenate([pending_mask(s) for s in states])
  return states.done | states.nonfinite


def _episode_terms(states: PyTree, num_envs: int) -> jax.Array:
  """(E, K) per-episode reward-term sums of batched env states, (E, 0) for an env that keeps none."""
  terms = getattr(states, "episode_terms", None)
  return jnp.zeros((num_envs, 0), jnp.float32) if terms is None else terms.reshape(num_envs, -1)


def _optional(states: PyTree, name: str, default: Any) -> jax.Array:
  value = getattr(states, name, None)
  return jnp.full(states.done.shape, default) if value is None else value


def acting_mask(states: PyTree) -> jax.Array:
  """(E,) bool: envs whose next step is a policy step (not waiting for a reset and, if the env says so, acting)."""
  if _is_grouped(states):
    return jnp.concatenate([acting_mask(s) for s in states])
  return ~pending_mask(states) & _optional(states, "acting", True)


def where_envs(mask: jax.Array, a: PyTree, b: PyTree) -> PyTree:
  """Per-env select between two batched pytrees of equal structure.

  Args:
    mask: (E,) bool; True takes the env's leaves from ``a``.
    a: pytree whose leaves have a leading (E,) axis.
    b: pytree like ``a``.

  Returns:
    The selected pytree (the fields MuJoCo Warp data shares across worlds come from ``b``).
  """

  return _mjx_compat.where(mask, a, b)


def _zero_where_not(mask: jax.Array, tree: PyTree) -> PyTree:
  return where_envs(mask, tree, jax.tree_util.tree_map(jnp.zeros_like, tree))


def step_envs(
    env: Any,
    states: PyTree,
    actions: jax.Array,
    key: jax.Array,
    env_params: PyTree = None,
    max_resets: int | None = None,
) -> tuple[PyTree, Transitions]:
  """Step E envs once and reset, from fresh keys, the envs whose episode ended.

  Args:
    env: the env (see the module docstring).
    states: batched env state, leading axis (E,).
    actions: (E, A) float32 in [-1, 1].
    key: (2,) PRNG key used only for the resets of this call.
    env_params: per-configuration params shared by the E envs (no env axis), or None.
    max_resets: at most this many resets are computed per call; None (or >= E) resets every ended env at once. Envs
      beyond the cap keep their terminal state and are reset by a later call, lowest env index first.

  Returns:
    ``(next_states, transitions)``: the batched states to act from next (reset where an episode ended and a slot was
    free), and the Transitions of this step.

  With ``EnvGroups`` (states: one batched state per group) each group is stepped by its env on its rows of
  ``actions``, from its own fold of ``key``, with ``max_resets`` applied per group; the transitions are
  concatenated in group order.
  """
  if isinstance(env, EnvGroups):
    outs = [step_envs(e, st, actions[lo:hi], jax.random.fold_in(key, g), env_params, max_resets)
            for g, (e, st, (lo, hi)) in enumerate(zip(env.envs, states, env.bounds()))]
    return tuple(o[0] for o in outs), _concat([o[1] for o in outs])
  num_envs = actions.shape[0]
  active = ~pending_mask(states)
  policy_step = acting_mask(states)
  stepped = jax.vmap(lambda s, a: env_step(env, s, a, env_params))(states, actions)
  # A waiting env keeps its terminal state: stepping a finished episode has no meaning.
  after = where_envs(active, stepped, states)

  ended = active & (after.done | after.nonfinite)
  invalid = ended & _optional(after, "invalid", False) & ~after.nonfinite
  valid = policy_step & ~after.nonfinite
  scored = ended & ~after.nonfinite & ~invalid
  transitions = Transitions(
      obs=jnp.where(valid[:, None], states.obs, 0.0),
      action=jnp.where(valid[:, None], actions, 0.0),
      reward=jnp.where(valid, after.reward, 0.0),
      discount=jnp.where(after.done, 0.0, 1.0).astype(jnp.float32),
      next_obs=jnp.where(valid[:, None], after.obs, 0.0),
      valid=valid,
      active=active,
      policy_step=policy_step,
      reward_terms=_zero_where_not(valid, after.reward_terms),
      episode=EpisodeEnd(
          done=ended,
          nonfinite=ended & after.nonfinite,
          invalid=invalid,
          lift_success=scored & after.lift_success,
          hold_success=scored & after.hold_success,
          object_type=after.object_type.astype(jnp.int32),
          episode_return=jnp.where(ended, after.episode_return, 0.0),
          length=jnp.where(ended, after.step_count, 0).astype(jnp.int32),
          episode_terms=jnp.where(ended[:, None], _episode_terms(after, ended.shape[0]), 0.0),
          end_reason=jnp.where(ended, _optional(after, "end_reason", 0), 0).astype(jnp.int32),
          hold_slip=jnp.where(ended, _optional(after, "hold_slip", jnp.nan), jnp.nan).astype(jnp.float32),
      ),
  )

  pending = pending_mask(after)
  if max_resets is None or max_resets >= num_envs:
    with jax.named_scope(SCOPE_RESET):
      fresh = reset_envs(env, key, num_envs, env_params)
      next_states = where_envs(pending, fresh, after)
  else:
    # Stable sort puts pending envs first, in index order; the first max_resets slots get fresh cases.
    order = jnp.argsort(~pending, stable=True)[:max_resets]
    chosen = pending[order]
    with jax.named_scope(SCOPE_RESET):
      fresh = reset_envs(env, key, max_resets, env_params)

    def put(new, cur):
      m = jnp.reshape(chosen, chosen.shape + (1,) * (jnp.ndim(cur) - 1))
      return cur.at[order].set(jnp.where(m, new, cur[order]))

    with jax.named_scope(SCOPE_RESET):
      next_states = _mjx_compat.map_batched(put, fresh, after)
  return next_states, transitions
