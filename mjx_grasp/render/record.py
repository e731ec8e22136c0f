"""One test episode re-simulated and recorded tick by tick: the model's deterministic policy from the run's newest
checkpoint, the project's own MJX env (one env, jitted) stepped with the same reset key as the sweep's test, and
every 1/60 s tick's state, contacts, metrics and reward sample (:class:`EpisodeTrace`); nothing is interpolated.

The re-simulation runs one env where the sweep's test ran a batch of models and cases, so floating-point rounding
can differ and a chaotic contact can end differently; :func:`recorded_outcome` reads the run's recorded outcome to
compare with.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

# MuJoCo and the modules built on it are imported inside functions: the GL backend must be chosen before MuJoCo is
# first imported, and --help and option errors answer without loading it.
from mjx_grasp.names import TERM_NAMES
from mjx_grasp.render.runs import EpisodeSpec, RunInfo, resolve_model
from mjx_grasp.schedule import TICK
from mjx_grasp.study import plan as study_plan
from mjx_grasp.study import programs as study_programs
from mjx_grasp.study.plan import UserError

#: Stage names by ``mjx_grasp.types.Stage`` value.
STAGE_NAMES = {0: "refine", 1: "lift", 2: "hold", 3: "done", 4: "approach", 5: "close", 6: "settle"}


@dataclasses.dataclass
class EpisodeTrace:
  """What one re-simulated episode did, per 1/60 s tick (T ticks) and per env step (S steps).

  Attributes:
    qpos: (T, nq) MJX qpos after each tick.
    wrist_ctrl: (T, 6) commanded wrist (x, y, z, yaw, pitch, roll) during each tick.
    stage: (T,) int, ``Stage`` of each tick (reset phases included).
    step: (T,) int, env step each tick belongs to.
    contact_pos, contact_normal: (T, 7, 3) reduced pad contacts (world frame).
    normal_force: (T, 7) normal force of each pad (N).
    active: (T, 7) bool.
    epsilon_f, epsilon_tau, delta_cur, delta_task, reward_sample: (T,) the tick's metrics and reward sample.
    step_reward: (S,) reward of each env step (0 in the reset phases).
    step_acting: (S,) bool, the policy acted in the step.
    outcome: lift_success, hold_success, nonfinite, invalid, retries, episode_length, return.
    case: the final GraspCase of the episode as numpy values (its wrist error is the one after any retry).
  """

  qpos: np.ndarray
  wrist_ctrl: np.ndarray
  stage: np.ndarray
  step: np.ndarray
  contact_pos: np.ndarray
  contact_normal: np.ndarray
  normal_force: np.ndarray
  active: np.ndarray
  epsilon_f: np.ndarray
  epsilon_tau: np.ndarray
  delta_cur: np.ndarray
  delta_task: np.ndarray
  reward_sample: np.ndarray
  step_reward: np.ndarray
  step_acting: np.ndarray
  outcome: dict[str, Any]
  case: dict[str, np.ndarray]

  @property
  def num_ticks(self) -> int:
    return int(self.qpos.shape[0])

  @property
  def time(self) -> np.ndarray:
    """(T,) time at the end of each tick (s)."""
    return (np.arange(self.num_ticks) + 1) * TICK

  def save(self, path: str | os.PathLike) -> Path:
    """Write the trace as a compressed ``.npz`` (arrays as named; outcome and case as JSON text)."""
    path = Path(path)
    arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("outcome", "case")}
    meta = json.dumps({"outcome": self.outcome, "case": {k: np.asarray(v).tolist() for k, v in self.case.items()}})
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, meta=np.array(meta), **arrays)
    return path

  @classmethod
  def load(cls, path: str | os.PathLike) -> "EpisodeTrace":
    """Read a trace written by :meth:`save`."""
    with np.load(path) as z:
      meta = json.loads(str(z["meta"]))
      arrays = {k: z[k] for k in z.files if k != "meta"}
    return cls(**arrays, outcome=meta["outcome"], case={k: np.asarray(v) for k, v in meta["case"].items()})


@dataclasses.dataclass
class _Program:
  env: Any
  reset: Callable
  step: Callable


def _program(info: RunInfo, cfg, policy_fn: Callable) -> _Program:
  """Jitted one-env reset, and a step that also returns each tick's record and its grasp metrics and reward sample
  (built once per ``info.cache``)."""

  def build() -> _Program:
    from mjx_grasp import model as model_lib
    from mjx_grasp.env import GraspEnv

    env = GraspEnv(cfg=cfg, scene=model_lib.build(cfg.sim))

    def step(state, policy_params, env_params):
      nxt, ticks = env.step(state, policy_fn(policy_params, state.obs), env_params, ticks=True)
      # Every tick's terms (names.TERM_NAMES: the four metrics, eps, delta, the reward sample), as the period's reward
      # samples compute them.
      return nxt, ticks, env.reward_samples(ticks, state.case, env_params)

    return _Program(env=env, reset=jax.jit(env.reset), step=jax.jit(step))

  return info.cache.get(("render", cfg), build)


@dataclasses.dataclass
class LoadedModel:
  """The deterministic policy of one model of a run, with what its episodes need: the group's config, the
  model's reward and sensing frameworks, and its model key (the test's reset keys derive from it)."""

  cfg: Any
  reward: str
  sensing: str
  policy_fn: Callable
  policy_params: Any
  key: Any


def _group_of(info: RunInfo, config: str):
  try:
    cfgs = {n: study_plan.build_config(n, info.spec.overrides, info.spec.study) for n in info.configs}
  except ValueError as e:
    raise UserError(f"cannot rebuild the configurations of {info.run.path}: {e}") from e
  return cfgs, next(g for g in study_plan.make_groups(cfgs, info.seeds, info.spec.shared_sensing) if config in g.configs)


def check_checkpoints(info: RunInfo, configs: Sequence[str]) -> None:
  """Raise UserError unless every configuration's group has a checkpoint in the run."""
  for config in sorted(configs):
    _, group = _group_of(info, config)
    if info.run.latest_checkpoint(group.name) is None:
      raise UserError(f"--run {info.run.path} has no checkpoints of configuration {config} (none under "
                      f"{info.run.checkpoint_dir(group.name)}/chunk_XXXX); train it first with python -m "
                      "mjx_grasp.sweep")


def load_model(info: RunInfo, config: str, seed: int, say: Callable[[str], None] = print) -> LoadedModel:
  """The deterministic policy of model (config, seed) from its group's newest checkpoint.

  Raises:
    UserError: unknown config or seed, or the group has no checkpoint.
  """
  from mjx_grasp import train

  config, seed = resolve_model(info, config, seed)
  check_checkpoints(info, [config])
  cfgs, group = _group_of(info, config)
  latest = info.run.latest_checkpoint(group.name)
  progs = info.cache.programs(group.cfg)
  keys = study_programs.model_keys(info.spec.base_seed, group.model_seeds)
  like = jax.eval_shape(progs.batched.init, keys, study_programs.group_params(group))
  try:
    ts, _ = train.load_checkpoint(latest[1], like, expected_meta={"group": group.name, "configs": list(group.configs),
                                                                   "seeds": list(group.seeds)})
  except ValueError as e:
    raise UserError(f"cannot load the checkpoint {latest[1]}: {e}") from e
  m = next(i for i, (c, s) in enumerate(zip(group.model_configs, group.model_seeds)) if c == config and s == seed)
  say(f"loaded {config} seed {seed} from {latest[1]} (chunk {latest[0]})")
  return LoadedModel(cfg=group.cfg, reward=cfgs[config].env.reward.framework,
                sensing=cfgs[config].env.sensing.framework, policy_fn=progs.fns.policy_fn,
                policy_params=jax.tree_util.tree_map(lambda x: x[m], ts.policy_params), key=keys[m])


def simulate(info: RunInfo, model: LoadedModel, ep: EpisodeSpec, say: Callable[[str], None] = print) -> EpisodeTrace:
  """Re-simulate one test episode with the model's deterministic policy, recording every tick."""
  prog = _program(info, model.cfg, model.policy_fn)
  case = jax.tree_util.tree_map(lambda x: jnp.asarray(x[ep.index]), info.cases)
  reset_key = study_plan.eval_keys(model.key, info.num_cases)[ep.index]
  params = prog.env.make_params(model.reward, model.sensing)
  state = prog.reset(reset_key, case, params)
  step_reward, step_acting, records = [], [], []
  t0 = last = time.time()
  for i in range(prog.env.schedule.max_periods):
    acting = bool(state.acting)
    state, ticks, terms = prog.step(state, model.policy_params, params)
    records.append(jax.device_get((ticks, terms)))
    step_reward.append(float(state.reward))
    step_acting.append(acting)
    if time.time() - last > 10.0:
      last = time.time()
      say(f"    {ep.name}: env step {i + 1}, stage {STAGE_NAMES.get(int(state.stage), '?')}, "
          f"{time.time() - t0:.0f} s (the first step includes compilation)")
    if bool(state.done):
      break
  ticks, terms = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *records)
  step_of_tick = np.repeat(np.arange(len(records)), len(records[0][1]))
  term = {name: terms[:, k] for k, name in enumerate(TERM_NAMES)}
  outcome = {"lift_success": bool(state.lift_success), "hold_success": bool(state.hold_success),
             "nonfinite": bool(state.nonfinite), "invalid": bool(state.invalid), "retries": int(state.retries),
             "episode_length": int(state.step_count), "return": float(state.episode_return),
             "finished": bool(state.done)}
  c = ticks.contacts
  return EpisodeTrace(
      qpos=ticks.qpos.astype(np.float64), wrist_ctrl=ticks.wrist_ctrl.astype(np.float64),
      stage=ticks.stage.astype(int), step=step_of_tick, contact_pos=c.pos, contact_normal=c.normal,
      normal_force=c.force_local[..., 0], active=c.active.astype(bool), epsilon_f=term["epsilon_f"],
      epsilon_tau=term["epsilon_tau"], delta_cur=term["delta_cur"], delta_task=term["delta_task"],
      reward_sample=term["reward"],
      step_reward=np.asarray(step_reward), step_acting=np.asarray(step_acting, bool), outcome=outcome,
      case=jax.tree_util.tree_map(np.asarray, dataclasses.asdict(state.case)))


# ----------------------------------------------------------------------------------------------------------------
# Outcome text.


def outcome_text(outcome: Mapping[str, Any]) -> str:
  """Short outcome of an episode: 'hold success', 'dropped in hold', 'lift failed', 'invalid', 'non-finite'."""
  if outcome.get("nonfinite"):
    return "non-finite (not scored)"
  if outcome.get("invalid"):
    return "knocked over on every retry (not scored)"
  if outcome.get("hold_success"):
    return "hold success"
  if outcome.get("lift_success"):
    return "lifted, dropped in hold"
  return "lift failed"


def recorded_outcome(row: Mapping[str, str]) -> dict[str, bool]:
  """The outcome flags of a row of the run's test results (as :class:`EpisodeTrace`'s ``outcome`` names them)."""
  return {k: row.get(k) == "1" for k in ("lift_success", "hold_success", "nonfinite", "invalid")}
