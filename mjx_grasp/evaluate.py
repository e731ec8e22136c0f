"""Run whole episodes on a batch of cases with a fixed policy: the test protocol and the scripted baseline.

``evaluate`` steps every case of every model in one jitted, vmapped call per policy period (vmap over cases here,
over models in ``evaluate_models``); finished episodes are frozen until the slowest one ends.
"""

from __future__ import annotations

import contextlib
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp import _mjx_compat, sensing
from mjx_grasp.env import EnvParams, EnvState, GraspEnv
from mjx_grasp.rewards import TERM_NAMES
from mjx_grasp.train.shards import per_device
from mjx_grasp.types import END_REASONS, OBJECT_TYPES, WRIST_CASES, GraspCase

PolicyFn = Callable[[object, jax.Array], jax.Array]


def zero_policy(params, obs: jax.Array) -> jax.Array:
  """The scripted baseline: no refinement (all increments 0)."""
  return jnp.zeros(9)


def _episode_fns(env: GraspEnv, policy: PolicyFn):
  def reset(key, case, params):
    return env.reset(key, case, params)

  def step(state: EnvState, policy_params, env_params):
    action = policy(policy_params, state.obs)
    nxt = env.step(state, action, env_params)
    # Freeze finished episodes so their outcome and length stay as they ended.
    return _mjx_compat.where(state.done, state, nxt)

  return reset, step


def make_batched(env: GraspEnv, policy: PolicyFn, *, over_models: bool, mesh: jax.sharding.Mesh | None = None):
  """Jitted reset/step over cases (and over models when ``over_models``).

  Args:
    env: the env.
    policy: ``policy(policy_params, obs) -> action``.
    over_models: add a leading model axis (keys, policy and env parameters, states).
    mesh: with ``over_models``, a one-axis mesh (``train.model_mesh``) whose devices each step their own block of
      models, on every case (the cases are replicated); the number of models must be a multiple of its size.
  """
  reset, step = _episode_fns(env, policy)
  reset_c = jax.vmap(reset, in_axes=(0, 0, None))
  step_c = jax.vmap(step, in_axes=(0, None, None))
  if over_models:
    reset_c = jax.vmap(reset_c, in_axes=(0, None, 0))
    step_c = jax.vmap(step_c, in_axes=(0, 0, 0))
    reset_c = per_device(reset_c, mesh, replicated=(1,))  # every device tests its models on all the cases
    step_c = per_device(step_c, mesh)
  elif mesh is not None:
    raise ValueError("make_batched: a mesh partitions the model axis; pass over_models=True")
  return jax.jit(reset_c), jax.jit(step_c, donate_argnums=0)


class Precompiled:
  """``make_batched``'s jitted (reset, step) compiled ahead of time for given argument shapes, so that the compile
  can run while something else does (the sweep compiles its test programs during training).

  Unpacks like the pair it wraps (``reset, step = Precompiled(...)``). A call whose arguments do not match the
  compiled shapes (a TypeError or ValueError before anything runs) goes to the jitted function instead, and so do
  all later calls; ``fallbacks`` counts them.

  Args:
    fns: ``make_batched(env, policy, over_models=True)``.
    keys, cases, policy_params, env_params: the arguments ``run_keyed`` will pass, or ``jax.ShapeDtypeStruct``
      trees of their shapes.
  """

  def __init__(self, fns, keys, cases, policy_params, env_params):
    self._jitted = tuple(fns)
    reset, step = self._jitted
    self._reset = reset.lower(keys, cases, env_params).compile()
    state = jax.eval_shape(reset, keys, cases, env_params)
    self._step = step.lower(state, policy_params, env_params).compile()
    self.fallbacks = 0

  def _call(self, compiled, jitted, *args):
    if self.fallbacks == 0:
      try:
        return compiled(*args)
      except (TypeError, ValueError):
        self.fallbacks += 1
    return jitted(*args)

  def reset(self, keys, cases, env_params):
    return self._call(self._reset, self._jitted[0], keys, cases, env_params)

  def step(self, state, policy_params, env_params):
    return self._call(self._step, self._jitted[1], state, policy_params, env_params)

  def __iter__(self):
    return iter((self.reset, self.step))


def run(env: GraspEnv, cases: GraspCase, key: jax.Array, *, policy: PolicyFn = zero_policy, policy_params=None,
        env_params: EnvParams | None = None, over_models: bool = False, fns=None, progress: bool = True,
        max_periods: int | None = None) -> EnvState:
  """Step all episodes until every one is done (or ``max_periods``); returns the final (frozen) states.

  With ``over_models`` the leading axis of policy_params and env_params is the model axis and the result has
  shape (models, cases).
  """
  env_params = env.default_params() if env_params is None else env_params
  reset, step = fns or make_batched(env, policy, over_models=over_models)
  n = int(np.shape(cases.mass)[0])
  if over_models:
    m = int(jax.tree_util.tree_leaves(env_params)[0].shape[0])
    keys = jax.vmap(lambda k: jax.random.split(k, n))(jax.random.split(key, m))
  else:
    keys = jax.random.split(key, n)
  return run_keyed(env, cases, keys, policy_params=policy_params, env_params=env_params, fns=(reset, step),
                   progress=progress, max_periods=max_periods)


def outcomes(state: EnvState) -> dict[str, object]:
  """The part of final states that ``records`` reads: a small pytree to bring to the host (from every device)
  instead of the whole physics state."""
  return {"case_id": state.case.case_id, "object_type": state.case.object_type, "wrist_case": state.case.wrist_case,
          "lift_success": state.lift_success, "hold_success": state.hold_success, "step_count": state.step_count,
          "nonfinite": state.nonfinite, "overflow": state.overflow, "invalid": state.invalid, "done": state.done, "retries": state.retries,
          "reward_terms": state.reward_terms, "end_reason": state.end_reason, "hold_slip": state.hold_slip}


def records(state: EnvState | dict) -> dict[str, np.ndarray]:
  """Per-episode outcome columns (flattened over leading axes) for results tables, from final states or their
  ``outcomes``."""
  o = state if isinstance(state, dict) else outcomes(state)
  g = lambda x: np.asarray(x).reshape(-1)
  terms = np.asarray(o["reward_terms"]).reshape(-1, len(TERM_NAMES))
  out = {
      "case_id": g(o["case_id"]), "object_type": np.array(OBJECT_TYPES)[g(o["object_type"])],
      "wrist_case": np.array(list(WRIST_CASES) + ["train"])[g(o["wrist_case"])],
      "lift_success": g(o["lift_success"]).astype(int), "hold_success": g(o["hold_success"]).astype(int),
      "episode_length": g(o["step_count"]), "nonfinite": g(o["nonfinite"]).astype(int),
      "overflow": g(o.get("overflow", np.zeros_like(o["nonfinite"]))).astype(int),
      "invalid": g(o["invalid"]).astype(int), "finished": g(o["done"]).astype(int),
      "knocked_retries": g(o["retries"]),
  }
  if "end_reason" in o:
    out["end_reason"] = np.array(END_REASONS)[g(o["end_reason"])]
    out["hold_slip_mm"] = 1000.0 * g(o["hold_slip"]).astype(np.float64)
  for k, name in enumerate(TERM_NAMES):
    out[f"final_{name}"] = terms[:, k]
  return out


def final_physics(env: GraspEnv, state: EnvState) -> dict[str, np.ndarray]:
  """What the final physics states (a batch, flattened over leading axes) show of each grasp, read as the env reads
  its sensors (``GraspEnv.contacts``), on the host: ``object_pos`` (N, 3) the object's centre, m; ``pad_force``
  (N, 7) the normal force of each pad on the object (``Contacts.force_local[:, 0]``), N; ``pad_active`` (N, 7)
  touching pads; ``pad_contacts`` (N, 7) the contacts of each pad's sensors that the env reads (per sensor its
  ``found`` count, at most its slots). The same fields under every implementation: they come from the scene's
  contact sensors, not from MuJoCo's contact arrays."""
  idx = env.scene.index
  lead = np.shape(state.done)
  n = int(np.prod(lead, dtype=np.int64))
  sens = np.asarray(state.data.sensordata).reshape(n, -1)
  xpos = np.asarray(state.data.xpos).reshape(n, -1, 3)
  xmat = np.asarray(state.data.xmat).reshape(n, -1, 3, 3)
  c = jax.vmap(lambda s, m: sensing.pad_contacts(s, idx.pad_sensor_adr, idx.sensor_slots, m))(
      jnp.asarray(sens), jnp.asarray(xmat[:, idx.pad_frame_bodies]))
  found = np.minimum(sens[:, np.asarray(idx.pad_sensor_adr)], idx.sensor_slots)  # (N, 7, S)
  return {"object_pos": xpos[:, idx.object_body].astype(np.float64),
          "pad_force": np.asarray(c.force_local[..., 0], np.float64), "pad_active": np.asarray(c.active, bool),
          "pad_contacts": np.rint(found.sum(axis=-1)).astype(int)}


def run_keyed(env: GraspEnv, cases: GraspCase, keys: jax.Array, *, policy_params, env_params: EnvParams, fns,
              progress: bool | Callable[[str], None] = True, max_periods: int | None = None) -> EnvState:
  """``run`` with explicit reset keys (over models: a model's episodes then do not depend on the batch it is in).

  Args:
    env: the env.
    cases: (N,) batched GraspCase shared by every model.
    keys: (M, N, 2) reset key of each model's episode of each case.
    policy_params: policy parameters with a leading (M,) axis.
    env_params: EnvParams with a leading (M,) axis.
    (With ``fns`` built over a mesh, keys, policy_params and env_params are sharded along M, ``cases`` replicated;
    the returned states stay sharded: ``train.gather_models`` brings them to the host.)
    fns: ``make_batched(env, policy, over_models=True)`` (pass the same object again to reuse its compilation).
    progress: print a line every 5 periods (True), or a callable that receives the line.
    max_periods: upper bound on policy periods (None: the longest episode the env's schedule allows,
      ``env.schedule.max_periods``).

  Returns:
    Final (frozen) states with leading axes (M, N).
  """
  reset, step = fns
  max_periods = env.schedule.max_periods if max_periods is None else max_periods
  say = (print if progress is True else progress) if progress else None
  state = reset(keys, cases, env_params)
  t0 = time.time()
  try:
    for i in range(max_periods):
      state = step(state, policy_params, env_params)
      # Checked every period (a scalar read; a period of a large batch takes seconds): the batch stops as soon as
      # its slowest episode ends.
      frac = float(jnp.mean(state.done))
      if say is not None and (i % 5 == 4 or i == max_periods - 1 or frac == 1.0):
        rate = (i + 1) * state.done.size / max(time.time() - t0, 1e-9)
        say(f"  eval period {i + 1}: {frac:.1%} episodes done, {rate:,.0f} env-periods/s")
      if frac == 1.0:
        break
  except BaseException:
    if env.scene.host_physics:  # a period still running ends first (model.Scene.host_physics)
      with contextlib.suppress(Exception):
        jax.block_until_ready(state)
    raise
  return state
