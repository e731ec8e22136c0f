"""The paper's study as one vectorized batch: train every (configuration, seed), test every model, report.

    python -m mjx_grasp.sweep --seeds 40                  # the paper's 7 configurations x 40 seeds, 25,000 steps
    python -m mjx_grasp.sweep --preset smoke              # a CPU-sized run that finishes in minutes
    python -m mjx_grasp.sweep --experiment sensing --seeds 8 --out runs/sensing8
    python -m mjx_grasp.sweep --resume --seeds 40         # continue an interrupted run (same options)
    python -m mjx_grasp.sweep --seeds 40 --devices 4      # spread the models over 4 of the visible devices

Configurations: the reward frameworks eps_delta, eps, delta, beta (with full sensing) and the sensing frameworks
normal, binary, none (with the eps_delta reward); ``full`` names the eps_delta models in the sensing experiment.
Configurations that share every static setting but the reward and sensing frameworks (here: all seven) form one
*group*: one compiled program trains all their seeds at once, both frameworks being per-model data. A group of
several sensing frameworks gives every model one padded observation, the blocks of the union of their channels
(70 values for the paper's frameworks), in which the channels of a model's framework hold exactly its own
observation and the others read 0; each model's networks start as those of its unpadded observation, and zero inputs
never move their weights, so a model trains as it would on its own observation (``sensing.Layout``,
``train.make_train``). ``--sensing-groups separate`` trains each sensing framework in a group of its own instead
(unpadded observations). Seed k of every configuration starts from the same key, ``fold_in(PRNGKey(base_seed), k)``,
alone or among any number of seeds.

Each group trains in chunks of ``sac.checkpoint_every_iters`` iterations (one compiled call each) until every model
has spent its budget of policy steps. The chunk's training episodes are written after each chunk, a checkpoint after
a chunk once ``--checkpoint-every`` seconds (default 300) have passed since the last one and after the group's last
chunk; ``--resume`` continues from the last checkpoint and gives the same results as an uninterrupted run (episodes
written after that checkpoint are dropped and trained again). Then every model of the group is tested with its
deterministic policy on every test case, in one batch over models and cases.

Devices: the model axis is partitioned over every visible device (``--devices N``: the first N) with a one-axis
``jax.sharding.Mesh``; each device trains and tests its own block of models and the devices exchange nothing but the
host's reads of results. A group whose model count is not a multiple of the device count is padded with copies of
its last model, which appear in no table, checkpoint or statistic. A model's results do not depend on the device
count beyond float rounding (its key is its own and it never meets another model; only the number of models that
one device vectorizes changes), so a run may be resumed on another number of devices.
Several hosts: start one process per host with ``--distributed`` (``jax.distributed.initialize``); the mesh then spans
every device of every process and only process 0 writes the run directory, which must be shared by all hosts.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import hashlib
import math
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

# MuJoCo, brax and the modules built on them are imported inside the functions that need them, so that --help and
# option errors answer without loading them.
from mjx_grasp import config as config_lib
from mjx_grasp import results as results_lib
from mjx_grasp.config import Config
from mjx_grasp.names import CASE_SETS, TERM_NAMES
from mjx_grasp.results import NotARunError, RunDir, RunExistsError, RunMismatchError

FORMAT = "mjx_grasp.sweep.v1"

#: The paper's configurations: name -> (reward framework, sensing framework).
CONFIGS: dict[str, tuple[str, str]] = {
    "eps_delta": ("eps_delta", "full"),
    "eps": ("eps", "full"),
    "delta": ("delta", "full"),
    "beta": ("beta", "full"),
    "normal": ("eps_delta", "normal"),
    "binary": ("eps_delta", "binary"),
    "none": ("eps_delta", "none"),
}
#: Other names accepted for a configuration.
ALIASES: dict[str, str] = {"full": "eps_delta"}
#: Configurations of each experiment (CLI names); ``all`` is their union in this order.
EXPERIMENT_CONFIGS: dict[str, tuple[str, ...]] = {
    "rewards": ("eps_delta", "eps", "delta", "beta"),
    "sensing": ("eps_delta", "normal", "binary", "none"),
    "all": ("eps_delta", "eps", "delta", "beta", "normal", "binary", "none"),
}
#: CLI experiment name -> key of :data:`mjx_grasp.stats.EXPERIMENTS`.
STATS_EXPERIMENT = {"rewards": "reward", "sensing": "sensing"}

#: How configurations of different sensing frameworks are grouped: "shared" (one group, padded observations) or
#: "separate" (a group per sensing framework, each with its own observation size).
SENSING_GROUPINGS = ("shared", "separate")

#: Config fields that the configuration name decides; ``--set`` may not change them.
_NAMED_FIELDS = ("env.reward.framework", "env.sensing.framework")

#: Stream of the test-episode keys, folded into a model's key (apart from the training stream it is split into).
_EVAL_STREAM = 0x7E57

#: Hard cap on training iterations, in multiples of ceil(total_env_steps / num_envs), when sac.max_iterations is 0.
#: Reset phases make a model need more iterations than that to fill its policy-step budget (about 1.5x with the
#: paper's episodes); the cap only stops a run whose models cannot reach their budget.
ITERATION_CAP_FACTOR = 3


@dataclasses.dataclass(frozen=True)
class Preset:
  """Defaults that a preset gives to options the command line leaves out.

  Attributes:
    seeds: number of seeds per configuration.
    steps: policy steps per model (``sac.total_env_steps``).
    envs_per_model: parallel envs per model (``sac.num_envs``).
    configs: configurations, or None for the experiment's.
    test_objects: objects of each type in the test set (all 8 wrist-error cases each), or None for all.
    test_cases: test cases kept, evenly spaced (after ``test_objects``), or None for all.
    overrides: ``key=value`` config overrides applied before the command line's ``--set``.
    description: one line for ``--help``.
  """

  seeds: int
  steps: int
  envs_per_model: int
  configs: tuple[str, ...] | None = None
  test_objects: int | None = None
  test_cases: int | None = None
  overrides: tuple[str, ...] = ()
  description: str = ""


PRESETS: dict[str, Preset] = {
    "paper": Preset(seeds=40, steps=25_000, envs_per_model=32,
                    description="the paper's protocol: 40 seeds, 25,000 steps, 32 envs per model, 240 test cases"),
    # Tiny but real: the full env and SAC at toy network and batch sizes, on physics at half the paper's rate (the
    # CPU cost is almost all physics). Both configurations share one group, so one compilation trains all 4 models;
    # every env ends its first episode within the budget.
    "smoke": Preset(
        seeds=2, steps=64, envs_per_model=2, configs=("eps_delta", "beta"), test_cases=6,
        overrides=("sim.timestep=1/240", "sac.hidden_layers=(32,32)", "sac.batch_size=16", "sac.learning_starts=16",
                   "sac.grad_steps_per_iter=4", "sac.checkpoint_every_iters=16"),
        description="a CPU-sized run (2 configurations x 2 seeds, 64 steps, 6 test cases, physics at 1/240 s) that "
                    "finishes in minutes"),
}


#: Least seconds between two checkpoints of a group (``--checkpoint-every``); see :func:`run_sweep`.
DEFAULT_CHECKPOINT_EVERY_S = 300.0


class UserError(ValueError):
  """A bad option, configuration name or run directory state: reported in one line, exit code 2."""


class SweepInterrupted(KeyboardInterrupt):
  """Raised after ``stop_after_chunks`` checkpointed chunks (tests of resume); the run can be resumed."""


# ----------------------------------------------------------------------------------------------------------------
# Specification: what a run computes.


@dataclasses.dataclass(frozen=True)
class SweepSpec:
  """Everything that decides a sweep's results (config.json records it; a resume must match it).

  Attributes:
    configs: configuration names in run order (each a key of :data:`CONFIGS`).
    seeds: seed ids.
    base_seed: root of every model's key.
    overrides: config overrides applied to every configuration, in order (preset's, then options, then ``--set``).
    cases: "authors" (the authors' 240 cases, package data), "generated" (or None: the generated 240-case set) or a
      test-case file.
    test_objects: objects per type kept from the test set (None: all).
    test_cases: number of test cases kept, evenly spaced over the (object-subset) set (None: all).
    experiments: CLI experiment names whose statistics are computed (restricted to the configurations run).
    preset: preset name.
    sensing_groups: one of :data:`SENSING_GROUPINGS`.
  """

  configs: tuple[str, ...]
  seeds: tuple[int, ...]
  base_seed: int = 0
  overrides: tuple[str, ...] = ()
  cases: str | None = "authors"
  test_objects: int | None = None
  test_cases: int | None = None
  experiments: tuple[str, ...] = ("rewards", "sensing")
  preset: str = "paper"
  sensing_groups: str = "shared"

  @property
  def shared_sensing(self) -> bool:
    """Configurations of different sensing frameworks share a group (padded observations)."""
    return self.sensing_groups == "shared"


def resolve_config_name(name: str) -> str:
  """Canonical configuration name of ``name`` (aliases resolved).

  Raises:
    UserError: unknown name.
  """
  name = name.strip()
  name = ALIASES.get(name, name)
  if name not in CONFIGS:
    choices = list(CONFIGS) + list(ALIASES)
    raise UserError(f"unknown configuration {name!r}; choose from {choices}")
  return name


def parse_configs(text: str) -> tuple[str, ...]:
  """Comma-separated configuration names -> canonical names, duplicates dropped, order kept."""
  out: list[str] = []
  for part in text.split(","):
    if not part.strip():
      continue
    c = resolve_config_name(part)
    if c not in out:
      out.append(c)
  if not out:
    raise UserError("--configs needs at least one configuration name")
  return tuple(out)


def build_config(name: str, overrides: Sequence[str] = ()) -> Config:
  """The Config of configuration ``name`` with ``overrides`` applied.

  The replay buffer is sized to hold a model's whole budget (SPEC §7) plus one iteration's rows unless
  ``sac.replay_size`` is overridden.

  Raises:
    UserError: unknown name, or an override of a field that the configuration name decides.
    ValueError: a bad override (the config module's message).
  """
  name = resolve_config_name(name)
  for item in overrides:
    key = item.split("=", 1)[0].strip()
    if key in _NAMED_FIELDS:
      raise UserError(f"--set {key} is decided by the configuration name; choose configurations with --configs "
                      f"(from {list(CONFIGS)})")
  reward, sensing = CONFIGS[name]
  cfg = config_lib.apply_overrides(config_lib.default_config(name, reward, sensing), list(overrides))
  if not any(item.split("=", 1)[0].strip() == "sac.replay_size" for item in overrides):
    from mjx_grasp import train  # heavy (jax, brax) but needed by every path that builds a config to run

    # The budget plus one iteration's rows: the queue then never drops a transition (SB3's 1M buffer does not
    # either) and an insert never has to roll it.
    size = train.step_budget(cfg.sac) + cfg.sac.num_envs
    if cfg.sac.replay_size < size:
      cfg = dataclasses.replace(cfg, sac=dataclasses.replace(cfg.sac, replay_size=size))
  return cfg


def group_key(cfg: Config, shared_sensing: bool = True) -> Config:
  """The static part of a configuration: its Config without the name and the (per-model) reward framework, and with
  ``shared_sensing`` without the (then per-model) sensing framework."""
  reward = dataclasses.replace(cfg.env.reward, framework=config_lib.RewardConfig().framework)
  sensing = cfg.env.sensing
  if shared_sensing:
    sensing = dataclasses.replace(sensing, framework=config_lib.SensingConfig().framework)
  return dataclasses.replace(cfg, name="group", env=dataclasses.replace(cfg.env, reward=reward, sensing=sensing))


@dataclasses.dataclass(frozen=True)
class Group:
  """Configurations trained as one model-batched program; the model axis is (configuration, seed), flattened.

  Attributes:
    name: ``+``-joined configuration names (directory-safe).
    configs: configuration names.
    seeds: seed ids.
    cfg: the shared static Config (see :func:`group_key`); its ``env.sensing.layout_frameworks`` holds the group's
      sensing frameworks when they are several (a padded observation), else it is empty and
      ``env.sensing.framework`` is the group's one framework.
    rewards: reward framework of each configuration.
    sensings: sensing framework of each configuration.
  """

  name: str
  configs: tuple[str, ...]
  seeds: tuple[int, ...]
  cfg: Config
  rewards: tuple[str, ...]
  sensings: tuple[str, ...]

  @property
  def model_configs(self) -> list[str]:
    """(M,) configuration name of each model (configuration-major)."""
    return [c for c in self.configs for _ in self.seeds]

  @property
  def model_seeds(self) -> list[int]:
    """(M,) seed of each model."""
    return [s for _ in self.configs for s in self.seeds]

  @property
  def model_rewards(self) -> list[str]:
    """(M,) reward framework of each model."""
    return [r for r in self.rewards for _ in self.seeds]

  @property
  def model_sensings(self) -> list[str]:
    """(M,) sensing framework of each model."""
    return [s for s in self.sensings for _ in self.seeds]

  @property
  def num_models(self) -> int:
    return len(self.configs) * len(self.seeds)


def make_groups(cfgs: Mapping[str, Config], seeds: Sequence[int], shared_sensing: bool = True) -> list[Group]:
  """Group configurations whose static settings are equal (order of first appearance kept).

  With ``shared_sensing`` the sensing framework is no static setting: a group whose configurations have several
  sensing frameworks (or whose ``env.sensing.layout_frameworks`` is set) observes their padded layout, its
  ``layout_frameworks`` the union in :data:`~mjx_grasp.types.SENSING_FRAMEWORKS` order. A group of one framework
  keeps that framework's own observation.
  """
  from mjx_grasp.types import SENSING_FRAMEWORKS

  by_key: dict[Config, list[str]] = {}
  for name, cfg in cfgs.items():
    by_key.setdefault(group_key(cfg, shared_sensing), []).append(name)
  groups = []
  for key, names in by_key.items():
    sensings = tuple(cfgs[n].env.sensing.framework for n in names)
    used = set(sensings) | set(key.env.sensing.layout_frameworks)
    layout = tuple(f for f in SENSING_FRAMEWORKS if f in used)
    if len(layout) > 1 or key.env.sensing.layout_frameworks:
      sensing = dataclasses.replace(key.env.sensing, framework=layout[0], layout_frameworks=layout)
    else:
      sensing = dataclasses.replace(key.env.sensing, framework=sensings[0])
    cfg = dataclasses.replace(key, env=dataclasses.replace(key.env, sensing=sensing))
    groups.append(Group(name="+".join(names), configs=tuple(names), seeds=tuple(seeds), cfg=config_lib.validate(cfg),
                        rewards=tuple(cfgs[n].env.reward.framework for n in names), sensings=sensings))
  return groups


def select_test_cases(test_set: Any, objects_per_type: int | None, num_cases: int | None = None) -> np.ndarray:
  """Row indices of the test cases to run.

  Args:
    test_set: the TestSet.
    objects_per_type: keep the rows of the first this many objects of each type (None: all). An object is a
      distinct (type, dimensions, mass).
    num_cases: then keep this many rows, evenly spaced in file order (None: all). In the generated set's order
      (spheres, cylinders, boxes, cases A..H per object), 3 rows are one case of each type.

  Returns:
    (N,) increasing row indices; case ids stay the rows of the full file.
  """
  rows = _object_rows(test_set, objects_per_type)
  if num_cases is not None and num_cases < len(rows):
    rows = rows[np.unique(np.round(np.linspace(0, len(rows) - 1, num_cases)).astype(np.int64))]
  return rows


def objects_per_type(test_set: Any) -> dict[str, int]:
  """Distinct objects (type, dimensions, mass) of each object type in ``test_set``, ``{type: count}``."""
  seen: dict[str, set] = {}
  for i in range(len(test_set)):
    t = str(test_set.object_type[i])
    seen.setdefault(t, set()).add((*np.round(test_set.dims[i], 9).tolist(), round(float(test_set.mass[i]), 9)))
  return {t: len(v) for t, v in sorted(seen.items())}


def check_test_selection(test_set: Any, objects: int | None, num_cases: int | None,
                         name: str = "the test set") -> None:
  """Refuse a ``--test-objects`` or ``--test-cases`` that :func:`select_test_cases` could only clamp.

  Raises:
    UserError: ``objects`` exceeds the objects of some type, or ``num_cases`` the cases left after ``objects``.
  """
  if objects is not None:
    counts = objects_per_type(test_set)
    most = min(counts.values()) if counts else 0
    if objects > most:
      each = ", ".join(f"{t}: {n}" for t, n in counts.items())
      raise UserError(f"--test-objects {objects}: {name} holds {most} object(s) of its smallest type ({each}); "
                      f"choose at most {most}")
  if num_cases is not None:
    available = len(_object_rows(test_set, objects))
    after = f" after --test-objects {objects}" if objects is not None else ""
    if num_cases > available:
      raise UserError(f"--test-cases {num_cases}: {name} holds {available} case(s){after}; choose at most "
                      f"{available}")


def _object_rows(test_set: Any, objects_per_type: int | None) -> np.ndarray:
  n = len(test_set)
  if objects_per_type is None:
    return np.arange(n)
  seen: dict[str, list[tuple]] = {}
  keep = []
  for i in range(n):
    t = str(test_set.object_type[i])
    obj = (t, *np.round(test_set.dims[i], 9).tolist(), round(float(test_set.mass[i]), 9))
    objs = seen.setdefault(t, [])
    if obj not in objs and len(objs) < objects_per_type:
      objs.append(obj)
    if obj in objs:
      keep.append(i)
  return np.asarray(keep, dtype=np.int64)


def test_cases_path(cases: str | None) -> Path | None:
  """The CSV file of a run's ``cases`` (a name of CASE_SETS or a path); None for the generated set
  (``cases.test_set_path``)."""
  from mjx_grasp import cases as cases_lib

  return cases_lib.test_set_path(cases)


def load_test_cases(spec: SweepSpec):
  """The test cases of a run as ``(GraspCase batch (N,), summary dict)``.

  Raises:
    ValueError: a malformed case file (the cases module's message).
  """
  import jax
  import jax.numpy as jnp

  from mjx_grasp import cases as cases_lib

  path = test_cases_path(spec.cases)
  test_set = cases_lib.load_test_set(spec.cases)
  rows = select_test_cases(test_set, spec.test_objects, spec.test_cases)
  available = len(_object_rows(test_set, spec.test_objects))
  full = test_set.to_grasp_cases(as_numpy=True)
  sub = jax.tree_util.tree_map(lambda x: np.asarray(x)[rows], full)
  digest = hashlib.sha256()
  for leaf in jax.tree_util.tree_leaves(sub):
    digest.update(np.ascontiguousarray(leaf).tobytes())
  if path is None:
    source = "generated (cases.generate_test_set, seed 2022)"
  elif spec.cases == "authors":
    source = f"the authors' 240 cases ({path.name}, packaged)"
  else:
    source = str(spec.cases)
  info = {"source": source, "set": spec.cases or "generated",
          "n_cases": int(len(rows)), "objects_per_type": spec.test_objects, "num_cases": spec.test_cases,
          "sha256": digest.hexdigest()}
  if spec.test_cases is not None and spec.test_cases > available:
    # An explicit --test-cases beyond the set is refused (check_test_selection); a preset's default is only noted.
    info["note"] = (f"{spec.test_cases} test cases asked, the set holds {available}: all {available} are tested")
  return jax.tree_util.tree_map(jnp.asarray, sub), info


def run_config(spec: SweepSpec, cfgs: Mapping[str, Config], groups: Sequence[Group], cases_info: Mapping[str, Any],
               command: Sequence[str] | None = None, devices: Mapping[str, Any] | None = None) -> dict[str, Any]:
  """The config.json record of a run (see :class:`mjx_grasp.results.RunDir`).

  ``devices`` (``Devices.describe()``) is recorded as the run's first call used it; like the versions it is no
  setting, so a resume on another device count is allowed (the results do not depend on it).
  """
  from mjx_grasp import train

  any_cfg = next(iter(cfgs.values()))
  return {
      "format": FORMAT,
      "preset": spec.preset,
      "configs": list(spec.configs),
      "experiments": list(spec.experiments),
      "seeds": list(spec.seeds),
      "n_seeds": len(spec.seeds),
      "base_seed": spec.base_seed,
      "total_env_steps": any_cfg.sac.total_env_steps,
      "policy_step_budget": train.step_budget(any_cfg.sac),
      "envs_per_model": any_cfg.sac.num_envs,
      "overrides": list(spec.overrides),
      "cases": dict(cases_info),
      "sensing_groups": spec.sensing_groups,
      "groups": {g.name: {"configs": list(g.configs), "num_models": g.num_models, "sensing": list(g.sensings),
                          "layout_frameworks": list(g.cfg.env.sensing.layout_frameworks)}
                 for g in groups},
      "config": {name: config_lib.to_dict(cfg) for name, cfg in cfgs.items()},
      "devices": dict(devices) if devices is not None else None,
      "versions": results_lib.versions(),
      "git": results_lib.git_revision(),
      "created": results_lib.now(),
      "command": list(command) if command is not None else None,
  }


# ----------------------------------------------------------------------------------------------------------------
# Compiled programs, shared by every run in this process that has the same static settings.


class TrainingEnv:
  """GraspEnv as the rollout sees it: ``reset(key, params)`` draws a fresh training case.

  Args:
    env: the grasp env.
  """

  uses_params = True

  def __init__(self, env: Any):
    self.env = env

  @property
  def observation_size(self) -> int:
    return self.env.observation_size

  @property
  def action_size(self) -> int:
    return self.env.action_size

  @property
  def observation_maps(self):
    return self.env.observation_maps

  def observation_variant(self, params=None):
    return self.env.observation_variant(params)

  def reset(self, key, params=None):
    return self.env.reset_training(key, params)

  def step(self, state, action, params=None):
    return self.env.step(state, action, params)


def typed_envs(cfg: Config, worlds: int | None = None) -> tuple[Any, ...]:
  """One GraspEnv per object type (OBJECT_TYPES order), each on the scene of its type alone (``worlds``: see
  ``GraspEnv.create``)."""
  from mjx_grasp.env import GraspEnv
  from mjx_grasp.types import OBJECT_TYPES

  return tuple(GraspEnv.create(cfg, object_type=t, worlds=worlds) for t in OBJECT_TYPES)


def training_env(env: Any, typed: Sequence[Any] | None = None) -> Any:
  """What a model's training steps: ``env`` itself when ``typed`` is None (``env.object_sampling = "episode"``), else
  the envs of ``typed`` (:func:`typed_envs`: one per object type, each on its type's scene) on consecutive slot
  groups of ``env.cfg.sac.num_envs`` (``"slot"``)."""
  if typed is None:
    return TrainingEnv(env)
  from mjx_grasp import rollout

  envs = [TrainingEnv(e) for e in typed]
  return rollout.EnvGroups(envs, rollout.split_sizes(env.cfg.sac.num_envs, len(envs)))


@dataclasses.dataclass
class Programs:
  """The env and jitted functions of one group's static settings.

  Attributes:
    env: the GraspEnv.
    fns: one model's TrainFns.
    batched: model-batched jitted TrainFns.
    eval_fns: ``evaluate.make_batched(env, policy, over_models=True)``.
    typed: with ``env.object_sampling = "slot"``, ``(env, eval_fns)`` of each object type's own scene (the test
      cases of a type run there); None otherwise.
  """

  env: Any
  fns: Any
  batched: Any
  eval_fns: Any
  typed: tuple[tuple[Any, Any], ...] | None = None
  #: The physics implementation of the training envs and of the test envs (``sim.impl`` resolved per scene).
  impls: str = "jax"
  #: The GraspEnv the models train on (``env`` is the test env; under MuJoCo Warp they differ in their buffer sizes).
  train_env: Any = None


_PROGRAMS: dict[tuple[Any, ...], Programs] = {}


def programs(cfg: Config, mesh: Any = None, num_models: int | None = None, num_cases: int | None = None) -> Programs:
  """Env and jitted functions for a group's static Config (over ``mesh``'s devices), built once per process.

  The jitted functions keep their compilations, so a second run with the same settings (a resume in the same
  process, or the tests) compiles nothing again.

  Args:
    num_models, num_cases: MuJoCo Warp only (``sim.impl``): models per device and test cases, which size the
      contact buffers of the training envs (models x num_envs worlds) and of the test envs (models x cases worlds).
      MJX-JAX ignores them and one set of programs serves every batch.
  """
  import jax

  from mjx_grasp import model as model_lib

  # Warp's buffers are sized by the counts, so they key the programs wherever Warp may run ("auto" on a CUDA GPU).
  warp = cfg.sim.impl == "warp" or (cfg.sim.impl == "auto" and jax.default_backend() == "gpu"
                                    and model_lib.warp_available())
  if mesh is not None and model_lib.resolve_impl(cfg.sim, None, num_models) == "warp":
    raise ValueError("sim.impl: MuJoCo Warp runs a sweep on one device here (its contact buffer is shared by all "
                     "worlds of a call); pass --devices 1 or sim.impl=jax")
  key = (cfg, mesh) + ((num_models, num_cases) if warp else ())
  if key not in _PROGRAMS:
    from mjx_grasp import evaluate, train
    from mjx_grasp.env import GraspEnv

    def worlds(per_model):
      return None if not warp or num_models is None or per_model is None else num_models * per_model

    train_worlds, eval_worlds = worlds(cfg.sac.num_envs), worlds(num_cases)
    env = GraspEnv.create(cfg, worlds=train_worlds)
    typed = typed_envs(cfg, train_worlds) if cfg.env.object_sampling == "slot" else None
    fns = train.make_train(training_env(env, typed), cfg.sac)

    def policy(policy_params, obs):
      return fns.policy_fn(policy_params, obs)

    batched_eval = lambda e: evaluate.make_batched(e, policy, over_models=True, mesh=mesh)
    test_env = env if not warp else GraspEnv.create(cfg, worlds=eval_worlds)
    test_typed = typed if not warp or typed is None else typed_envs(cfg, eval_worlds)
    names = {"jax": "MJX-JAX", "warp": "MuJoCo Warp"}
    scenes = [env] + list(typed or []) + [test_env] + list(test_typed or [])
    used = sorted({names[e.scene.impl] for e in scenes})
    _PROGRAMS[key] = Programs(
        env=test_env, fns=fns, batched=train.make_batched(fns, mesh), eval_fns=batched_eval(test_env),
        typed=None if test_typed is None else tuple((e, batched_eval(e)) for e in test_typed),
        impls=" + ".join(used), train_env=env)
  return _PROGRAMS[key]


@dataclasses.dataclass(frozen=True)
class Devices:
  """The devices a run spreads its models over, and the moves of model-batched trees to and from them.

  Attributes:
    devices: the jax devices, in mesh order.
    mesh: one-axis mesh over them (``train.model_mesh``), or None for a single device of a single process (the
      plain jitted programs, no sharding).
  """

  devices: tuple[Any, ...]
  mesh: Any = None

  @property
  def count(self) -> int:
    return len(self.devices)

  def padded(self, num_models: int) -> int:
    """Models per group on the devices: ``num_models`` rounded up to a multiple of the device count."""
    from mjx_grasp import train

    return train.padded_size(num_models, self.count) if self.mesh is not None else num_models

  def put(self, tree: Any, num_models: int) -> Any:
    """A tree of ``num_models`` models (model axis leading), padded and sharded over the mesh."""
    if self.mesh is None:
      return tree
    from mjx_grasp import train

    return train.shard_models(train.pad_models(tree, self.padded(num_models)), self.mesh)

  def placer(self, num_models: int) -> Callable[[np.ndarray], Any] | None:
    """``put`` for one host leaf (for ``train.load_checkpoint``); None without a mesh."""
    if self.mesh is None:
      return None
    return lambda leaf: self.put(leaf, num_models)

  def replicate(self, tree: Any) -> Any:
    """A tree that every device needs whole (the test cases)."""
    if self.mesh is None:
      return tree
    from mjx_grasp import train

    return train.replicate(tree, self.mesh)

  def host(self, tree: Any, num_models: int) -> Any:
    """Host (numpy) copy of the first ``num_models`` models of a model-batched tree: padding dropped."""
    from mjx_grasp import train

    return train.gather_models(tree, num_models)

  def describe(self) -> dict[str, Any]:
    """JSON record of the devices (config.json, DONE, checkpoint metadata)."""
    import jax

    d = self.devices[0]
    return {"count": self.count, "platform": d.platform, "device_kind": getattr(d, "device_kind", str(d)),
            "processes": jax.process_count(), "sharded": self.mesh is not None}


def select_devices(count: int | None = None) -> Devices:
  """The first ``count`` visible devices (default: all of them, of every process of a distributed run).

  Raises:
    UserError: ``count`` is outside 1..visible, or a subset was asked for in a run of several processes.
  """
  import jax

  from mjx_grasp import train

  visible = jax.devices()
  n = len(visible) if count is None else count
  if not 1 <= n <= len(visible):
    raise UserError(f"--devices {n}: this process sees {len(visible)} {visible[0].platform} device(s); choose "
                    f"1 to {len(visible)} (or leave --devices out to use them all)")
  if jax.process_count() > 1 and n != len(visible):
    raise UserError(f"--devices {n}: a run of {jax.process_count()} processes uses all {len(visible)} devices of "
                    "all of them; leave --devices out (or limit each host's devices, e.g. CUDA_VISIBLE_DEVICES)")
  chosen = tuple(visible[:n])
  mesh = train.model_mesh(chosen) if n > 1 or jax.process_count() > 1 else None
  return Devices(devices=chosen, mesh=mesh)


def model_keys(base_seed: int, seeds: Sequence[int]):
  """(M, 2) uint32 key of each seed: ``fold_in(PRNGKey(base_seed), seed)``, independent of the other seeds."""
  import jax
  import jax.numpy as jnp

  root = jax.random.PRNGKey(base_seed)
  return jax.vmap(lambda s: jax.random.fold_in(root, s))(jnp.asarray(list(seeds), jnp.uint32))


def group_params(group: Group):
  """EnvParams with the (M,) reward and sensing framework of each model.

  Raises:
    ValueError: a model's sensing framework is outside the group's observation (see :func:`make_groups`).
  """
  import jax.numpy as jnp

  from mjx_grasp import rewards, sensing
  from mjx_grasp.env import EnvParams
  from mjx_grasp.types import SENSING_FRAMEWORKS

  for name, s in zip(group.configs, group.sensings):
    try:
      sensing.check_observable(group.cfg.env.sensing, s)
    except ValueError as e:
      raise ValueError(f"configuration {name} in group {group.name}: {e}") from e
  return EnvParams(reward_framework=jnp.asarray([rewards.framework_index(r) for r in group.model_rewards],
                                                jnp.int32),
                   sensing_framework=jnp.asarray([SENSING_FRAMEWORKS.index(s) for s in group.model_sensings],
                                                 jnp.int32))


# ----------------------------------------------------------------------------------------------------------------
# Progress.


def _hms(seconds: float) -> str:
  if not math.isfinite(seconds) or seconds < 0:
    return "?"
  s = int(round(seconds))
  return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


#: Seconds between two progress lines of a call that would otherwise print nothing (compilation, a long chunk).
HEARTBEAT_S = 30.0


@contextlib.contextmanager
def heartbeat(say: Callable[[str], None], label: str, every_s: float = HEARTBEAT_S):
  """Say ``label`` with the time elapsed every ``every_s`` seconds while the block runs: compiling a program and a
  long device call print nothing of their own."""
  stop, t0 = threading.Event(), time.time()

  def beat():
    while not stop.wait(every_s):
      say(f"{label}: {_hms(time.time() - t0)} so far")

  thread = threading.Thread(target=beat, daemon=True)
  thread.start()
  try:
    yield
  finally:
    stop.set()
    thread.join()


@dataclasses.dataclass
class ChunkProgress:
  """What one chunk of a group's training did (handed to the progress callback).

  Attributes:
    group: group name.
    group_index: 1-based index of the group among the run's groups.
    num_groups: groups in the run.
    chunk: 1-based chunk index.
    max_chunks: the hard cap on chunks.
    iteration: iterations completed.
    env_steps: policy steps of all models so far.
    budget: policy-step budget of all models.
    grad_steps: gradient steps of all models so far.
    episodes: finished training episodes of all models so far.
    chunk_env_steps: policy steps of this chunk (all models).
    chunk_grad_steps: gradient steps of this chunk (all models).
    chunk_seconds: wall time of this chunk (compilation included for the first chunk of a process).
    elapsed: wall time of the group's training in this process.
    eta: estimated seconds until the group's models have spent their budgets.
    compiled: the chunk included compilation.
    models_finished: models that spent their budget.
    num_models: models in the group.
    checkpointed: a checkpoint of the group after this chunk was written (and is complete).
    models_stepped: models whose envs the chunk stepped: ``num_models``, or the tail program's size
      (:class:`TailProgram`) when it ran the chunk.
    chunk_env_periods: env periods the chunk simulated (its iterations x the envs it stepped; policy steps and
      reset phases alike).
    call_eta: estimated seconds until the whole call is done (training and testing of every group, analysis and,
      where the call renders, rendering; see :class:`CallEstimate`), or None.
  """

  group: str
  group_index: int
  num_groups: int
  chunk: int
  max_chunks: int
  iteration: int
  env_steps: int
  budget: int
  grad_steps: int
  episodes: int
  chunk_env_steps: int
  chunk_grad_steps: int
  chunk_seconds: float
  elapsed: float
  eta: float
  compiled: bool
  models_finished: int
  num_models: int
  checkpointed: bool = True
  models_stepped: int = 0
  chunk_env_periods: int = 0
  call_eta: float | None = None

  def __post_init__(self):
    if not self.models_stepped:
      self.models_stepped = self.num_models

  def line(self) -> str:
    """One progress line."""
    env_rate = self.chunk_env_steps / max(self.chunk_seconds, 1e-9)
    grad_rate = self.chunk_grad_steps / max(self.chunk_seconds, 1e-9)
    pct = 100.0 * self.env_steps / max(self.budget, 1)
    note = " (first chunk of this process: includes any compilation)" if self.compiled else ""
    if self.models_stepped != self.num_models:
      note += f" (tail program of {self.models_stepped} models)"
    return (f"[{self.group_index}/{self.num_groups} {self.group}] chunk {self.chunk} (cap {self.max_chunks}), "
            f"iter {self.iteration}: env steps {self.env_steps:,}/{self.budget:,} ({pct:.0f}%), "
            f"{env_rate:,.0f} env steps/s, {grad_rate:,.0f} grad steps/s{note}, "
            f"{self.episodes:,} episodes, {self.models_finished}/{self.num_models} models done, "
            f"elapsed {_hms(self.elapsed)}, ETA {_hms(self.eta)}" + (", checkpointed" if self.checkpointed else "")
            + (f"; whole call ETA ~{_hms(self.call_eta)}" if self.call_eta is not None else ""))


#: Estimated seconds to render one example episode for report.md (simulation, frames and encoding): about what the
#: smoke run's six examples took on a 2-core CPU (5.7 min); a machine with more cores takes less.
RENDER_EXAMPLE_S = 60.0
#: Example episodes the report renders (a success and a failure per object type).
RENDER_EXAMPLES = 6
#: Estimated seconds of the analysis after the last test (tables, statistics, figures, report).
ANALYSIS_S = 30.0
#: How much faster the tests step env periods than training does (no learner; one batch of every model and case):
#: 3.5x in the full protocol on an H100 (Run 5: 82k against 23k periods/s) and 2.7x in the smoke run on a 2-core CPU
#: (compilation included).
TEST_RATE_FACTOR = 3.0


@dataclasses.dataclass
class CallEstimate:
  """The whole call's remaining time, from the training rate measured so far (what :attr:`ChunkProgress.call_eta`
  shows).

  Testing is estimated at :data:`TEST_RATE_FACTOR` times the training's env-period rate (every test episode runs
  ``evaluate.MAX_PERIODS`` periods), later groups' training at the current group's policy-step rate, analysis and
  rendering by the constants :data:`ANALYSIS_S` and :data:`RENDER_EXAMPLE_S`.

  Attributes:
    test_periods: env periods of every group's tests, ``{group: models x cases x MAX_PERIODS}``.
    budgets: policy-step budget of every group (all its models), ``{group: steps}``.
    after_s: seconds of work after the sweep (rendering), estimated by the caller.
  """

  test_periods: dict[str, int]
  budgets: dict[str, int]
  after_s: float = 0.0
  _periods: int = 0
  _steps: int = 0
  _seconds: float = 0.0

  def remaining(self, prog: ChunkProgress, groups_done: Sequence[str]) -> float | None:
    """Seconds left after chunk ``prog`` of the current group (``groups_done``: groups trained and tested); None
    until a chunk without compilation has run."""
    if not prog.compiled and prog.chunk_env_periods:
      self._periods += prog.chunk_env_periods
      self._steps += prog.chunk_env_steps
      self._seconds += prog.chunk_seconds
    if self._seconds <= 0 or self._periods <= 0:
      return None
    period_rate = TEST_RATE_FACTOR * self._periods / self._seconds  # of the tests
    step_rate = max(self._steps, 1) / self._seconds
    left = prog.eta + self.test_periods.get(prog.group, 0) / period_rate
    for g in self.budgets:
      if g != prog.group and g not in groups_done:
        left += self.budgets[g] / step_rate + self.test_periods.get(g, 0) / period_rate
    return left + ANALYSIS_S + self.after_s


# ----------------------------------------------------------------------------------------------------------------
# Training, evaluation and tables of one group.

#: Reward terms whose per-episode means train_episodes.csv holds (the reward terms of every step).
EPISODE_TERMS: tuple[str, ...] = TERM_NAMES
#: Columns of train_episodes.csv: ``mean_<term>`` is the term's mean over the episode's policy steps.
TRAIN_COLUMNS: tuple[str, ...] = (
    "config", "reward", "sensing", "seed", "episode", "env_step", "object_type", "lift_success", "hold_success",
    "return", "length", "nonfinite", "invalid", "end_reason", "hold_slip_mm") + tuple(f"mean_{t}" for t in EPISODE_TERMS)
#: Leading columns of test_results.csv; the per-case outcome columns of ``evaluate.records`` follow.
TEST_KEY_COLUMNS: tuple[str, ...] = ("config", "reward", "sensing", "seed")


def chunk_plan(sac_cfg) -> tuple[int, int, int]:
  """``(iterations per chunk, nominal iterations, hard cap on chunks)`` of a model's training.

  The nominal run is ``ceil(total_env_steps / num_envs)`` iterations (enough if every env step were a policy step);
  chunks continue until every model spent its budget, up to ``sac.max_iterations`` iterations when it is set, else
  :data:`ITERATION_CAP_FACTOR` times the nominal run.
  """
  nominal = math.ceil(sac_cfg.total_env_steps / sac_cfg.num_envs)
  cap_iters = sac_cfg.max_iterations or ITERATION_CAP_FACTOR * nominal
  chunk = sac_cfg.checkpoint_every_iters or cap_iters
  return chunk, nominal, max(1, math.ceil(cap_iters / chunk))


def _checkpoint_meta(group: Group, chunk: int, ts_finished: bool, devices: int = 1) -> dict[str, Any]:
  # The state holds the group's models only (no padding); ``devices`` is informational, not checked on resume.
  return {"group": group.name, "configs": list(group.configs), "seeds": list(group.seeds),
          "static_config": config_lib.to_dict(group.cfg), "chunk": chunk, "finished": bool(ts_finished),
          "devices": devices}


def _episode_table(rows: list[dict], group: Group, offsets: np.ndarray) -> list[dict]:
  """train.episode_rows of one chunk -> rows of train_episodes.csv (episode numbers continued across chunks)."""
  index = {(c, s): m for m, (c, s) in enumerate(zip(group.model_configs, group.model_seeds))}
  reward_of = dict(zip(group.configs, group.rewards))
  sensing_of = dict(zip(group.configs, group.sensings))
  out = []
  for r in rows:
    m = index[(r["config"], r["seed"])]
    out.append({"config": r["config"], "reward": reward_of[r["config"]], "sensing": sensing_of[r["config"]],
                "seed": r["seed"], "episode": int(offsets[m]) + r["episode"], "env_step": r["env_step"],
                "object_type": r["object"], "lift_success": r["lift_success"], "hold_success": r["hold_success"],
                "return": r["return"], "length": r["length"], "nonfinite": r["nonfinite"], "invalid": r["invalid"],
                "end_reason": r["end_reason"], "hold_slip_mm": r["hold_slip_mm"],
                **{f"mean_{t}": r[f"mean_{t}"] for t in EPISODE_TERMS}})
  return out


class TailProgram:
  """The chunk program of a group's last unfinished models (``sac.tail_share``, ``train.tail_size``).

  Near the end of a group's training most models have spent their budget, yet their envs still step with the few
  that have not. Once at most ``size`` models are unfinished at a chunk boundary, the group's next chunks run those
  models (with finished ones up to ``size``, which neither count, store, learn nor log) in this program of
  ``size`` models: gathered from the group's state, stepped, and scattered back. It is compiled in a thread from the
  moment it is made; the first chunk that can use it waits for that compile (so which program runs a chunk depends
  on the models' progress alone, never on timing).

  Args:
    progs: the group's programs built for ``size`` models (their own MuJoCo Warp buffers).
    size: models per call.
    chunk_iters: iterations per chunk.
    ts_like, params_like: the group's TrainState and EnvParams, or ``jax.ShapeDtypeStruct`` trees of them.
  """

  def __init__(self, progs: Programs, size: int, chunk_iters: int, ts_like, params_like):
    import jax

    from mjx_grasp import train

    self.size, self.chunks = size, 0
    self._shared = progs.train_env.scene.warp_data  # None under MJX-JAX
    self._take = jax.jit(train.take_models)
    self._put = jax.jit(train.put_models, donate_argnums=0)
    index = np.zeros(size, np.int32)
    ts_s = jax.eval_shape(train.take_models, ts_like, index, self._shared)
    params_s = jax.eval_shape(train.take_models, params_like, index)
    self._compiled, self.error = None, None

    def compile_() -> None:
      self._compiled = progs.batched.run_chunk.lower(ts_s, chunk_iters, params_s).compile()

    self._thread = _start_thread(compile_)

  def wait(self) -> bool:
    """Wait for the compile; False (with ``error`` set) if it failed."""
    if self._thread is not None:
      try:
        self._thread.join()
      except Exception as e:  # noqa: BLE001 -- the group then trains to its end in its own program
        self.error = f"{type(e).__name__}: {e}"
      self._thread = None
    return self._compiled is not None

  def index(self, done: np.ndarray) -> np.ndarray | None:
    """The models of the next tail chunk (the unfinished ones, then finished ones up to ``size``), or None when more
    than ``size`` (or none) are unfinished or the program failed to compile."""
    left = np.flatnonzero(~done)
    if not 0 < len(left) <= self.size or not self.wait():
      return None
    return np.concatenate([left, np.flatnonzero(done)[:self.size - len(left)]]).astype(np.int32)

  def run(self, ts, params, index: np.ndarray):
    """One chunk of the models ``index`` of the group's state ``ts`` (donated): ``(new ts, the chunk's log of the
    ``size`` models in ``index`` order)``."""
    sub = self._take(ts, index, self._shared)
    sub, log = self._compiled(sub, self._take(params, index, None))
    self.chunks += 1
    return self._put(ts, index, sub), log


def tail_program(group: Group, progs: Programs, devices: Devices, ts_like, params_like) -> TailProgram | None:
  """The group's :class:`TailProgram` (its compile started), or None where none serves: ``sac.tail_share`` off or
  the group too small for it, several devices or processes, one scene per object type, or a tail whose physics would
  resolve to another implementation than the group's (``sim.impl = "auto"``)."""
  import jax

  from mjx_grasp import train

  size = train.tail_size(group.cfg.sac, group.num_models)
  if (not size or size >= group.num_models or devices.mesh is not None or jax.process_count() > 1
      or progs.typed is not None):
    return None
  tail = programs(group.cfg, None, num_models=size, num_cases=1)
  if tail.train_env.scene.impl != progs.train_env.scene.impl:
    return None
  return TailProgram(tail, size, chunk_plan(group.cfg.sac)[0], ts_like, params_like)


#: The longest wait for the child that compiles MuJoCo Warp's kernels (then the first step compiles what is left).
WARP_KERNELS_TIMEOUT_S = 1800.0


def start_warp_kernels(progs: Programs, threads: int | None = None):
  """A :class:`warp_kernels.Background` build of the kernels of every MuJoCo Warp scene of ``progs`` (training,
  test, and each object type's), or None when none of them runs on Warp."""
  from mjx_grasp import warp_kernels

  envs = [progs.train_env, progs.env] + [e for e, _ in (progs.typed or ())]
  specs, seen = [], set()
  for env in envs:
    scene = env.scene
    if scene.impl == "warp" and id(scene) not in seen:
      seen.add(id(scene))
      specs.append(warp_kernels.scene_spec(scene))
  return warp_kernels.Background(specs, workers=threads) if specs else None


def train_group(run: RunDir, group: Group, progs: Programs, keys, params, *, group_index: int, num_groups: int,
                say: Callable[[str], None], on_chunk: Callable[[ChunkProgress], None] | None = None,
                devices: Devices | None = None, write: bool = True, checkpoint_every_s: float = 0.0,
                background_final: bool = False, call_eta: Callable[[ChunkProgress], float | None] | None = None,
                kernels: Any = None):
  """Train (or continue training) every model of a group; write episodes after each chunk, and checkpoints.

  Args:
    run: run directory.
    group: the group.
    progs: its programs (built over ``devices.mesh``).
    keys: (M, 2) model keys.
    params: EnvParams of the M models.
    group_index: 1-based index of the group (progress lines).
    num_groups: groups in the run.
    say: receives progress lines.
    on_chunk: called after each chunk (once its checkpoint, if one was due, is complete).
    devices: where the models run (default: one device).
    write: write episodes and checkpoints (False on the processes other than 0 of a distributed run).
    checkpoint_every_s: write a checkpoint after a chunk only once this many seconds have passed since the last
      one (or since training started in this process); the group's last chunk is always checkpointed. 0: after
      every chunk. With several processes every chunk is checkpointed (the host copy is collective, and the
      processes' clocks need not agree).
    background_final: write the group's last checkpoint in a thread (its host copy included) and return at once,
      so that the evaluation runs meanwhile; ``info["finish"]()`` then waits for that write, re-raises its error
      and calls ``on_chunk`` for the last chunk (``finish(notify=False)``: waits only). It must be called before
      anything that depends on the checkpoint (the group's test results). Ignored with several processes.
    call_eta: gives each chunk's :attr:`ChunkProgress.call_eta` (the whole call's remaining time), or None.
    kernels: a :class:`warp_kernels.Background` build of the group's MuJoCo Warp kernels (:func:`start_warp_kernels`),
      or None. With one, the training program is compiled ahead (``lower().compile()``) while the kernels build,
      and the first chunk starts once both are done.

  Returns:
    ``(train_state, chunks, info)``: the final model-batched TrainState (on the devices, padded to
    ``devices.padded(M)`` models), the number of chunks of the whole run and a dict with ``iterations``,
    ``env_steps``, ``grad_steps``, ``episodes``, ``unfinished_models`` (models that hit the iteration cap),
    ``train_seconds`` and ``env_steps_per_s`` (of this process's chunks, compile excluded where possible), all of
    the group's M models only, and ``tail_models`` and ``tail_chunks`` (the tail program's size, 0 without one,
    and the chunks it ran).
  """
  import jax

  from mjx_grasp import train

  dev = devices or Devices(devices=(jax.devices()[0],))
  m = group.num_models
  sac = group.cfg.sac
  chunk_iters, _, max_chunks = chunk_plan(sac)
  model_budget = train.step_budget(sac)
  budget = model_budget * m
  params_d = dev.put(params, m)
  latest = run.latest_checkpoint(group.name)
  if latest is not None:
    # Checkpoints hold the M models alone, so they restore onto any number of devices (re-padded here).
    like = jax.eval_shape(jax.vmap(progs.fns.init), keys, params)
    try:
      ts, meta = train.load_checkpoint(latest[1], like, expected_meta={
          "group": group.name, "configs": list(group.configs), "seeds": list(group.seeds),
          "static_config": config_lib.to_dict(group.cfg)}, place=dev.placer(m))
    except ValueError as e:
      raise RunMismatchError(f"cannot resume group {group.name}: {e}") from e
    chunk = int(meta["chunk"])
    if write:
      run.remove_stale_episode_parts(group.name, chunk)
    counts = dev.host(_counters(ts), m)
    say(f"[{group_index}/{num_groups} {group.name}] resuming after chunk {chunk} (iteration "
        f"{int(np.max(counts['iteration']))}) from {latest[1]}")
  else:
    ts = progs.batched.init(dev.put(keys, m), params_d)
    chunk = 0
    if write:
      run.remove_stale_episode_parts(group.name, 0)
    counts = dev.host(_counters(ts), m)
  t_start = time.time()
  steady_steps, steady_time, first = 0, 0.0, True
  # The host work of chunk k (its episode table and, when due, its checkpoint) runs in a thread while chunk k+1
  # trains; everything it needs is copied before chunk k+1 is dispatched (the log to the host, the state of a
  # checkpoint on the device or, with several processes, to the host). On a GPU the dispatch itself
  # can hold the calling thread until the chunk is nearly done (the host reads the condition of the chunk's while
  # loop at every iteration), so work queued after it would run while the device waits. ``on_chunk`` still sees
  # chunk k only once its host work (and checkpoint, if one was due) is complete.

  def group_done() -> bool:
    return bool(np.all(counts["env_steps"] >= model_budget)) or chunk >= max_chunks

  tail_prog: TailProgram | None = None

  def dispatch(ts):
    """The next chunk (started; it donates ``ts``), its start time and the models it ran (None: all, in the group's
    program), or None once the group is done."""
    nonlocal tail_prog
    if group_done():
      return None
    index = None if tail_prog is None else tail_prog.index(counts["env_steps"] >= model_budget)
    if tail_prog is not None and tail_prog.error is not None:
      say(f"[{group_index}/{num_groups} {group.name}] note: the tail program failed to compile ({tail_prog.error}); "
          "the group trains to its end in its own program")
      tail_prog = None
    t0 = time.time()
    if index is None:
      if compiled is not None:
        return (*compiled(ts, params_d), t0, None)
      return (*progs.batched.run_chunk(ts, chunk_iters, params_d), t0, None)
    if tail_prog.chunks == 0:
      say(f"[{group_index}/{num_groups} {group.name}] the last {int(np.sum(counts['env_steps'] < model_budget))} "
          f"unfinished model(s) train on in the tail program of {tail_prog.size} models")
    return (*tail_prog.run(ts, params_d, index), t0, index)

  def host_work(chunk: int, log, offsets: np.ndarray, snap: list, meta: dict | None,
                models: np.ndarray | None = None) -> None:
    """Chunk ``chunk``'s episode table (of the group's ``models``, in the log's order; None: all) and, with
    ``meta``, its checkpoint of ``snap[0]`` (a device copy of the state, or its host copy); ``snap`` is emptied
    once the state is on the host, freeing the device copy."""
    seeds, configs = group.model_seeds, group.model_configs
    if models is not None:
      seeds, configs = [seeds[i] for i in models], [configs[i] for i in models]
    rows = _episode_table(train.episode_rows(log, seeds, configs, EPISODE_TERMS), group, offsets)
    if write:
      results_lib.write_csv(run.episodes_path(group.name, chunk), rows, TRAIN_COLUMNS)
    if write and meta is not None:
      state = snap.pop()
      # A device copy comes to the host here; a host copy (several processes: a collective, taken before) is one.
      host_ts = dev.host(state, m) if jax.process_count() == 1 else state
      del state
      _write_checkpoint(run, group, chunk, host_ts, meta)

  every_s = checkpoint_every_s if jax.process_count() == 1 else 0.0
  background = background_final and jax.process_count() == 1
  final_write, final_prog = None, None
  last_checkpoint = time.time()
  work = None
  label = f"[{group_index}/{num_groups} {group.name}]"
  compiled = None
  if kernels is not None and not group_done():
    # MuJoCo Warp's kernels compile in their child process while the training program compiles here; the first
    # chunk starts once both are done (its first physics step would otherwise compile the kernels one by one).
    with heartbeat(say, f"{label} compiling the training program"):
      compiled = progs.batched.run_chunk.lower(ts, chunk_iters, params_d).compile()
    with heartbeat(say, f"{label} compiling MuJoCo Warp's kernels in {kernels.workers} threads"):
      report = kernels.wait(timeout=WARP_KERNELS_TIMEOUT_S)
    say(f"{label} " + (report.line() if report is not None else
                       f"note: the parallel build of MuJoCo Warp's kernels failed ({kernels.error}); the first "
                       "step compiles them"))
  starting = "compiling and starting the training program" if first and compiled is None else "starting"
  with heartbeat(say, f"{label} {starting}"):
    pending = dispatch(ts)
  try:
    while pending is not None:
      offsets = counts["episodes"].copy()
      steps0, grads0 = int(np.sum(counts["env_steps"])), int(np.sum(counts["grad_steps"]))
      iters0 = int(np.max(counts["iteration"]))
      ts, log, t0, models = pending
      with heartbeat(say, f"{label} chunk {chunk + 1} running"):
        jax.block_until_ready(ts)
      dt = time.time() - t0
      chunk += 1
      counts = dev.host(_counters(ts), m)
      done_models = counts["env_steps"] >= model_budget
      # The whole state (replay buffers included) is copied only for a checkpoint; the copy must be made before the
      # next chunk is dispatched, which donates the state.
      save = group_done() or every_s <= 0 or time.time() - last_checkpoint >= every_s
      if save:
        last_checkpoint = time.time()
      # The group's last checkpoint may go to a thread (nothing is dispatched after it that could donate the state).
      deferred = save and background and group_done()
      # With one process the checkpoint's state goes to the thread as a copy on the device (made before the next
      # chunk donates the state: milliseconds, where the transfer to the host takes seconds); with several the host
      # copy is collective and is taken here.
      snap = None
      if save and not deferred:
        if jax.process_count() > 1:
          snap = dev.host(ts, m)  # collective: every process takes part, process 0 writes it
        elif write:
          snap = _device_copy(ts)
      log = dev.host(log, m) if models is None else train.gather_models(log)
      meta = _checkpoint_meta(group, chunk, bool(np.all(done_models)), dev.count) if save else None
      work = _start_thread(lambda c=chunk, lg=log, o=offsets, h=[snap], mt=None if deferred else meta, ms=models:
                           host_work(c, lg, o, h, mt, ms))
      del snap, log
      # The tail program is made (and starts compiling) once this process's first chunk ran: the group's own
      # program has compiled by then, and the tail is needed only near the group's end.
      made_tail = first and not group_done()
      if made_tail:
        like = jax.eval_shape(lambda t: t, ts)
      pending = dispatch(ts)
      if made_tail:
        tail_prog = tail_program(group, progs, dev, like, params_d)
      if deferred and write:
        final_write = _start_thread(
            lambda ts=ts, chunk=chunk, meta=meta: _write_checkpoint(run, group, chunk, dev.host(ts, m), meta))
      work.join()
      work = None
      env_steps, grad_steps = int(np.sum(counts["env_steps"])), int(np.sum(counts["grad_steps"]))
      d_steps = env_steps - steps0
      # The first chunk of a process includes compilation; rates and ETA use the later ones once there are any.
      if not first:
        steady_steps, steady_time = steady_steps + d_steps, steady_time + dt
      rate = steady_steps / steady_time if steady_time > 0 else d_steps / max(dt, 1e-9)
      prog = ChunkProgress(
          group=group.name, group_index=group_index, num_groups=num_groups, chunk=chunk, max_chunks=max_chunks,
          iteration=int(np.max(counts["iteration"])), env_steps=env_steps, budget=budget, grad_steps=grad_steps,
          episodes=int(np.sum(counts["episodes"])), chunk_env_steps=d_steps, chunk_grad_steps=grad_steps - grads0,
          chunk_seconds=dt, elapsed=time.time() - t_start, eta=(budget - env_steps) / max(rate, 1e-9),
          compiled=first, models_finished=int(np.sum(done_models)), num_models=m, checkpointed=save,
          models_stepped=m if models is None else len(models),
          chunk_env_periods=(int(np.max(counts["iteration"])) - iters0) * (m if models is None else len(models))
          * sac.num_envs)
      if call_eta is not None:
        prog.call_eta = call_eta(prog)
      say(prog.line())
      first = False
      if deferred:
        final_prog = prog
      elif on_chunk is not None:
        on_chunk(prog)
    if tail_prog is not None:
      tail_prog.wait()  # a compile still running (a group that ended before its tail) finishes before the tests run
  except BaseException:
    # An error or interruption in the main thread: let the last chunk's files and the last checkpoint complete first
    # (a run whose first checkpoint is underway is then not taken for one without a checkpoint, run_sweep).
    for thread in (work, final_write):
      if thread is not None:
        with contextlib.suppress(Exception):
          thread.join()
    raise
  done_models = counts["env_steps"] >= model_budget
  unfinished = [f"{c}/seed{s}" for c, s, d in zip(group.model_configs, group.model_seeds, done_models) if not d]
  if unfinished:
    say(f"[{group_index}/{num_groups} {group.name}] WARNING: iteration cap reached ({max_chunks} chunks of "
        f"{chunk_iters} iterations) before {len(unfinished)} model(s) spent their budget: {unfinished[:6]}; their "
        "results use fewer policy steps (raise sac.max_iterations)")
  info = {"chunks": chunk, "iterations": int(np.max(counts["iteration"])),
          "env_steps": int(np.sum(counts["env_steps"])), "grad_steps": int(np.sum(counts["grad_steps"])),
          "episodes": int(np.sum(counts["episodes"])), "unfinished_models": unfinished,
          "train_seconds_this_process": time.time() - t_start,
          "env_steps_per_s": steady_steps / steady_time if steady_time > 0 else None,
          "devices": dev.count, "models_on_devices": dev.padded(m),
          "tail_models": 0 if tail_prog is None else tail_prog.size,
          "tail_chunks": 0 if tail_prog is None else tail_prog.chunks}
  if background:
    def finish(notify: bool = True) -> None:
      """Wait for the last checkpoint (re-raising its error), then report the last chunk to ``on_chunk``."""
      if final_write is not None:
        final_write.join()
      if notify and final_prog is not None and on_chunk is not None:
        on_chunk(final_prog)

    info["finish"] = finish
  return ts, chunk, info


class _Thread(threading.Thread):
  """A thread whose ``join`` re-raises the exception its target raised."""

  def __init__(self, target: Callable[[], None]):
    super().__init__(daemon=True)
    self._target_fn, self._error = target, None

  def run(self) -> None:
    try:
      self._target_fn()
    except BaseException as e:  # noqa: BLE001 -- handed to the joining thread
      self._error = e

  def join(self, timeout: float | None = None) -> None:
    super().join(timeout)
    if self._error is not None:
      raise self._error


def _start_thread(target: Callable[[], None]) -> _Thread:
  t = _Thread(target)
  t.start()
  return t


def _device_copy(tree):
  """A copy of ``tree``'s arrays in new device buffers (a later call that donates ``tree`` leaves it intact)."""
  return _copy_jit()(tree)


@functools.lru_cache(maxsize=1)
def _copy_jit():
  import jax
  import jax.numpy as jnp

  return jax.jit(lambda t: jax.tree_util.tree_map(jnp.copy, t))


def _write_checkpoint(run: RunDir, group: Group, chunk: int, host_ts, meta: dict) -> None:
  """Write chunk ``chunk``'s checkpoint of the host copy ``host_ts`` and prune the older ones."""
  from mjx_grasp import train

  train.save_checkpoint(run.checkpoint_path(group.name, chunk), host_ts, meta)
  run.prune_checkpoints(group.name)


def _counters(ts) -> dict[str, Any]:
  """The per-model counters of a (model-batched) TrainState that the host loop reads."""
  return {"env_steps": ts.env_steps, "grad_steps": ts.grad_steps, "episodes": ts.episodes,
          "iteration": ts.iteration}


#: Largest MJX-JAX batch (envs stepped together) seen to run on the CPU under jaxlib before 0.11. Those versions run
#: a batched LAPACK call (MJX-JAX's Cholesky factorizations) by fanning the batch out over XLA's CPU thread pool and
#: waiting inside that pool; when several such calls run at once every worker can end up waiting, and the program
#: never returns (on 2 cores, jaxlib 0.10.2: the test step of 128 or 240 cases hung, of 64 ran). jaxlib 0.11 (Python
#: 3.12 and later) runs the batch inline.
CPU_LAPACK_SAFE_BATCH = 64


def cpu_lapack_warning(batch: int, impl: str, backend: str, jaxlib_version: str) -> str | None:
  """A warning for an MJX-JAX batch that may hang on the CPU under jaxlib before 0.11 (see
  :data:`CPU_LAPACK_SAFE_BATCH`), or None."""
  try:
    major_minor = tuple(int(p) for p in jaxlib_version.split(".")[:2])
  except ValueError:
    return None
  if backend != "cpu" or impl != "jax" or major_minor >= (0, 11) or batch <= CPU_LAPACK_SAFE_BATCH:
    return None
  return (f"WARNING: {batch} envs in one MJX-JAX batch on the CPU with jaxlib {jaxlib_version}: jaxlib before 0.11 "
          f"can deadlock its CPU thread pool in batched Cholesky factorizations above about "
          f"{CPU_LAPACK_SAFE_BATCH} envs (the run then stops making progress without an error). Use Python 3.12+ with "
          "jax 0.11, or fewer models, envs per model (sac.num_envs) or test cases (--test-cases)")


def evaluate_group(group: Group, progs: Programs, ts, keys, params, cases, say: Callable[[str], None],
                   devices: Devices | None = None, fns=None) -> dict[str, np.ndarray]:
  """Test every model of a group on every case with its deterministic policy (one batch over models and cases).

  Args:
    group: the group.
    progs: its programs (built over ``devices.mesh``).
    ts: the trained state as ``train_group`` returns it (on the devices, padded).
    keys: (M, 2) model keys.
    params: EnvParams of the M models.
    cases: (N,) test cases, shared by every model (replicated on every device).
    say: receives progress lines.
    devices: where the models run (default: one device).
    fns: the test programs (``precompile_tests``; default: ``progs.eval_fns``, compiled at their first call).

  Returns:
    Columns of the group's test results: :data:`TEST_KEY_COLUMNS` then those of ``evaluate.records``, one row per
    (model, case), model-major; padding models are dropped.
  """
  import jax

  from mjx_grasp import evaluate

  dev = devices or Devices(devices=(jax.devices()[0],))
  m = group.num_models
  n_cases = int(np.shape(cases.mass)[0])
  eval_keys = _eval_keys(keys, n_cases)
  t0 = time.time()
  if progs.typed is None:
    with heartbeat(say, f"  testing {m} models x {n_cases} cases (the first period compiles)"):
      state = evaluate.run_keyed(progs.env, dev.replicate(cases), dev.put(eval_keys, m),
                                 policy_params=ts.policy_params, env_params=dev.put(params, m),
                                 fns=fns or progs.eval_fns, progress=say)
    out = dev.host(evaluate.outcomes(state), m)  # padding dropped
  else:
    # Each object type's cases on its own scene, with the keys they have in the batch of all cases.
    types = np.asarray(cases.object_type)
    parts = []
    for t, (env_t, fns_t) in enumerate(progs.typed):
      rows = np.flatnonzero(types == t)
      if rows.size == 0:
        continue
      with heartbeat(say, f"  testing {m} models x {rows.size} cases of object type {t}"):
        state = evaluate.run_keyed(env_t, dev.replicate(jax.tree_util.tree_map(lambda x: x[rows], cases)),
                                   dev.put(eval_keys[:, rows], m), policy_params=ts.policy_params,
                                   env_params=dev.put(params, m), fns=fns_t, progress=say)
      parts.append((rows, dev.host(evaluate.outcomes(state), m)))
    out = _merge_case_columns(parts, n_cases)
  rec = evaluate.records(out)
  say(f"  tested {m} models x {n_cases} cases in {time.time() - t0:.0f} s")
  rep = lambda values: np.repeat(np.asarray(values), n_cases)
  cols = {"config": rep(group.model_configs), "reward": rep(group.model_rewards),
          "sensing": rep(group.model_sensings), "seed": rep(group.model_seeds)}
  cols.update(rec)
  return cols


def _eval_keys(keys, n_cases: int):
  """(M, n_cases, 2) test keys. A model's test keys derive from its own key, so its results do not depend on the
  other models in the batch."""
  import jax

  return jax.vmap(lambda k: jax.random.split(jax.random.fold_in(k, _EVAL_STREAM), n_cases))(keys)


def precompile_tests(progs: Programs, keys, params, cases, devices: Devices | None = None):
  """The group's test programs compiled ahead of time for its shapes (``evaluate.Precompiled``), or None where the
  test runs otherwise (several devices, or one scene per object type). Thread-safe: the sweep calls it in a thread
  while the group trains, so that the evaluation does not wait for its compile."""
  import jax

  from mjx_grasp import evaluate

  if (devices is not None and devices.mesh is not None) or progs.typed is not None:
    return None
  n_cases = int(np.shape(cases.mass)[0])
  keys_s = jax.eval_shape(lambda k: _eval_keys(k, n_cases), keys)
  policy_s = jax.eval_shape(jax.vmap(progs.fns.init), keys, params).policy_params
  # Like the jitted programs, a compile serves every later run of this process with the same shapes.
  args = (keys_s, cases, policy_s, params)
  key = (id(progs.eval_fns), str(jax.tree_util.tree_structure(args)),
         tuple(map(str, jax.tree_util.tree_leaves(jax.eval_shape(lambda a: a, args)))))
  with _TESTS_AHEAD_LOCK:
    if key not in _TESTS_AHEAD:
      _TESTS_AHEAD[key] = evaluate.Precompiled(progs.eval_fns, keys_s, cases, policy_s, params)
    return _TESTS_AHEAD[key]


_TESTS_AHEAD: dict[Any, Any] = {}
_TESTS_AHEAD_LOCK = threading.Lock()


def _merge_case_columns(parts: Sequence[tuple[np.ndarray, Any]], n_cases: int) -> Any:
  """One (M, n_cases, ...) tree from trees of (M, len(rows), ...) holding the cases ``rows`` (which partition all)."""
  import jax

  def merge(*xs):
    first = np.asarray(xs[0])
    full = np.zeros(first.shape[:1] + (n_cases,) + first.shape[2:], first.dtype)
    for (rows, _), x in zip(parts, xs):
      full[:, rows] = np.asarray(x)
    return full

  return jax.tree_util.tree_map(merge, *[tree for _, tree in parts])


# ----------------------------------------------------------------------------------------------------------------
# Statistics, figures, report.


def _count_flag(table: dict[str, np.ndarray], name: str) -> int:
  return int(np.asarray(table[name]).astype(bool).sum()) if name in table else 0


def experiments_of(spec: SweepSpec) -> dict[str, dict[str, str]]:
  """The stats experiments of a run: ``{stats name: {label: config}}``, restricted to configurations run."""
  from mjx_grasp import stats

  out = {}
  for name in spec.experiments:
    key = STATS_EXPERIMENT[name]
    labels = {lab: c for lab, c in stats.EXPERIMENTS[key].items() if c in spec.configs}
    if labels:
      out[key] = labels
  # An experiment of one framework compares nothing; keep those only when no experiment has two.
  if any(len(v) >= 2 for v in out.values()):
    out = {k: v for k, v in out.items() if len(v) >= 2}
  return out


def write_analysis(run: RunDir, spec: SweepSpec, config_info: dict[str, Any], say: Callable[[str], None]
                   ) -> dict[str, Any]:
  """stats.json, figures and report.md from the run's CSV tables."""
  from mjx_grasp import plots, report, stats

  # stats leaves out the rows that are no policy outcome (nonfinite, invalid) itself; here they are only counted.
  all_results = stats.load_test_results(run.test_results_path)
  episodes = stats.load_train_episodes(run.train_episodes_path)
  n_invalid, n_invalid_train = _count_flag(all_results, "invalid"), _count_flag(episodes, "invalid")
  n = max(len(all_results["config"]), 1)
  retries = np.asarray(all_results.get("knocked_retries", np.zeros(n)))
  evaluation = {
      "n_rows": int(len(all_results["config"])),
      "fraction_knocked_retry": float(np.mean(retries > 0)) if len(retries) else 0.0,
      "fraction_nonfinite": float(np.mean(np.asarray(all_results["nonfinite"]).astype(bool))),
      # Of them, MuJoCo Warp buffer overflows (sim.warp_contacts_per_world / warp_constraints_per_world too small).
      "fraction_overflow": float(np.mean(np.asarray(all_results.get("overflow", np.zeros(n))).astype(bool))),
      "fraction_invalid": n_invalid / n,
      "fraction_unfinished": (float(np.mean(1 - np.asarray(all_results["finished"])))
                              if "finished" in all_results else 0.0),
      "n_invalid_excluded": n_invalid,
      "n_invalid_training_episodes_excluded": n_invalid_train,
  }
  summary = stats.summarize(all_results, episodes, experiments=experiments_of(spec))
  summary["evaluation"] = evaluation
  summary["end_reasons"] = stats.end_reasons(all_results)
  summary["run"] = config_info
  stats.write_stats_json(summary, run.stats_path)
  figures = plots.make_figures(summary, run.figures_dir, episodes=episodes)
  info = dict(config_info)
  info["test cases needing a knocked-over retry"] = f"{100 * evaluation['fraction_knocked_retry']:.1f}%"
  info["test cases ending non-finite (excluded)"] = f"{100 * evaluation['fraction_nonfinite']:.1f}%"
  if evaluation["fraction_overflow"]:
    info["of them, MuJoCo Warp buffer overflows"] = f"{100 * evaluation['fraction_overflow']:.1f}%"
  info["test cases knocked over on every retry (invalid, excluded)"] = f"{100 * evaluation['fraction_invalid']:.1f}%"
  report.write_report(run.path, summary, figures, info)
  say(f"wrote {run.stats_path.name}, {len(figures)} figures and {run.report_path.name}")
  return summary


# ----------------------------------------------------------------------------------------------------------------
# The sweep.


def prepare_run(out: str | os.PathLike, record: Mapping[str, Any], *, resume: bool, force: bool,
                say: Callable[[str], None], write: bool = True) -> tuple[RunDir, bool]:
  """Check the run directory against the options; returns ``(run_dir, already_finished)``.

  With ``write`` False the same checks are made and the same answer given, but nothing is cleared, created or
  written (the processes other than 0 of a distributed run).

  Raises:
    RunExistsError: a run is there and neither ``resume`` nor ``force`` allows touching it.
    RunMismatchError: ``resume`` of a run with different settings.
    NotARunError: ``out`` is a file or a directory that holds something else than a run, or ``resume`` finds no
      run there (:func:`check_out_dir`).
  """
  run = RunDir(out)
  check_out_dir(out, resume=resume)
  if not write:
    say = lambda line: None
  if run.is_finished():
    if force:
      say(f"overwriting the finished run in {run.path} (--force)")
      if write:
        run.clear()
    elif resume:
      run.check_compatible(record)
      return run, True
    else:
      raise RunExistsError(f"{run.path} holds a finished run; choose another --out or pass --force to overwrite it")
  elif run.exists():
    if force:
      say(f"discarding the unfinished run in {run.path} (--force)")
      if write:
        run.clear()
    elif resume:
      run.check_compatible(record)
      say(f"resuming the run in {run.path}")
    else:
      raise RunExistsError(f"{run.path} holds an unfinished run; pass --resume to continue it (with the same "
                           "options) or --force to start over")
  if write:
    run.path.mkdir(parents=True, exist_ok=True)
    if not run.exists():
      run.write_config(record)
  return run, False


def check_out_dir(out: str | os.PathLike, *, resume: bool) -> None:
  """Refuse an ``--out`` that cannot take this run, before anything is written: a file, a non-empty directory that
  holds no run of this project (neither ``--force`` nor ``--resume`` touches it), or, with ``resume``, a place with
  no run to resume.

  Raises:
    NotARunError: the reason, in one line.
  """
  run = RunDir(out)
  reason = run.not_a_run(FORMAT)
  if reason is not None:
    raise NotARunError(f"--out {out}: {reason}; choose another --out")
  if resume and not run.exists():
    raise NotARunError(f"--resume: nothing to resume at {run.path} (it holds no run: no {results_lib.CONFIG_JSON}); "
                       "leave --resume out to start a new run there")


def check_models_from(models_from: str | os.PathLike, out: str | os.PathLike,
                      record: Mapping[str, Any]) -> RunDir:
  """The finished run ``models_from`` whose models a run of settings ``record`` may test instead of training.

  Its settings (config.json) must equal ``record``'s in every field but the test cases (and the volatile ones:
  versions, times, command, devices), so that its models are exactly the ones this run would train.

  Raises:
    UserError: ``models_from`` is ``out`` itself, holds no finished run, or one of other settings (the message
      names the differing fields with both values).
  """
  source = RunDir(models_from)
  if Path(models_from).absolute() == Path(out).absolute():
    raise UserError(f"--models-from {models_from}: that is --out itself; give the run whose models to test")
  if not source.exists():
    raise UserError(f"--models-from {models_from}: holds no run (no {results_lib.CONFIG_JSON})")
  if not source.is_finished():
    raise UserError(f"--models-from {models_from}: its run is not finished (finish it with --resume first)")
  ignore = set(results_lib.VOLATILE_KEYS) | {"cases", "models_from"}
  diffs = results_lib.differing_fields(source.read_config(), record, ignore=ignore)
  if diffs:
    raise UserError(f"--models-from {models_from}: its run trained other models; "
                    f"{results_lib.describe_differences(diffs)}. Give the options of that run (its command is in {source.config_path}) and "
                    "change only --cases, --test-objects or --test-cases")
  for name in record["groups"]:
    if source.latest_checkpoint(name) is None:
      raise UserError(f"--models-from {models_from}: group {name} has no checkpoint to test")
  return source


def _link_or_copy(src: str, dst: str) -> None:
  try:
    os.link(src, dst)
  except OSError:  # another file system, or one without hard links
    shutil.copy2(src, dst)


def link_trained_models(source: RunDir, run: RunDir, groups: Sequence[Group]) -> int:
  """Link (hard links, else copies) each group's last checkpoint and its training episodes from ``source`` into
  ``run``, for groups that have no checkpoint there yet; returns how many groups were linked. The group then
  resumes from a finished checkpoint: it does not train, and its models are tested."""
  linked = 0
  for g in groups:
    if run.latest_checkpoint(g.name) is not None:
      continue
    chunk, path = source.latest_checkpoint(g.name)
    dst = run.checkpoint_path(g.name, chunk)
    tmp = dst.with_name(dst.name + ".tmp-link")
    if tmp.exists():
      shutil.rmtree(tmp)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    for part in source.episode_parts(g.name, chunk):
      target = run.path / part.relative_to(source.path)
      target.parent.mkdir(parents=True, exist_ok=True)
      if not target.exists():
        _link_or_copy(str(part), str(target))
    shutil.copytree(path, tmp, copy_function=_link_or_copy)
    os.replace(tmp, dst)  # the checkpoint appears complete or not at all
    linked += 1
  return linked


def check_groups(groups: Sequence[Group]) -> None:
  """The checks that building a group's programs would make, made before the run directory is written.

  Raises:
    ValueError: a SAC setting outside its range, contact physics that the resolved implementation cannot honour,
      MuJoCo Warp asked for but not installed, or a sensing framework outside the group's observation.
  """
  from mjx_grasp import model as model_lib
  from mjx_grasp import sensing
  from mjx_grasp import train

  for group in groups:
    train._validate(group.cfg.sac)
    impl = model_lib.resolve_impl(group.cfg.sim)
    config_lib.check_contact_physics(group.cfg.sim, impl)
    if impl == "warp" and not model_lib.warp_available():
      raise ValueError(f"sim.impl={group.cfg.sim.impl!r} needs MuJoCo Warp, which is not installed: pip install "
                       "'mjx_grasp[warp]' (and a CUDA GPU for speed), or use sim.impl=jax")
    for name, s in zip(group.configs, group.sensings):
      try:
        sensing.check_observable(group.cfg.env.sensing, s)
      except ValueError as e:
        raise ValueError(f"configuration {name} in group {group.name}: {e}") from e


def _barrier(name: str) -> None:
  """Wait for every process of a distributed run (no-op with one process)."""
  import jax

  if jax.process_count() > 1:
    from jax.experimental import multihost_utils

    multihost_utils.sync_global_devices(name)


def run_sweep(spec: SweepSpec, out: str | os.PathLike, *, resume: bool = False, force: bool = False,
              command: Sequence[str] | None = None, say: Callable[[str], None] = print,
              on_chunk: Callable[[ChunkProgress], None] | None = None,
              stop_after_chunks: int | None = None, devices: Devices | int | None = None,
              checkpoint_every_s: float = DEFAULT_CHECKPOINT_EVERY_S,
              models_from: str | os.PathLike | None = None, after_s: float = 0.0,
              warp_kernel_threads: int | None = None) -> RunDir:
  """Run (or resume) a sweep and write every artifact into ``out``.

  Args:
    spec: what to run.
    out: run directory.
    resume: continue the unfinished run in ``out`` (its settings must equal ``spec``'s).
    force: delete a run in ``out`` (finished or not) and start over.
    command: the command line, recorded in config.json.
    say: receives progress lines.
    on_chunk: called after each training chunk (``ChunkProgress.checkpointed`` says whether it was checkpointed).
    stop_after_chunks: raise :class:`SweepInterrupted` after this many chunks (all groups together) have been
      checkpointed in this call, as an interruption would (for tests of resume).
    devices: a :class:`Devices`, or the number of visible devices to use (default: all; see
      :func:`select_devices`). Only process 0 of a distributed run writes files and reports progress; the others
      return once the last group is tested.
    checkpoint_every_s: the least time between two checkpoints of a group (each group's last chunk is always
      checkpointed; 0: after every chunk). Each checkpoint copies every model's state and replay buffer to the
      host and writes it (over 5 GB for the paper's 280 models); an interruption loses at most this much training.
      Results do not depend on it.
    models_from: a finished run whose trained models this run tests instead of training its own (see
      :func:`check_models_from`): its settings must equal ``spec``'s but for the test cases. Its last checkpoints
      and training episodes are linked into ``out``, so the new run's training curves and statistics are those of
      the same models, and only the tests run.
    after_s: estimated seconds of the caller's work after this call (rendering), counted in the progress lines'
      whole-call ETA.
    warp_kernel_threads: on a GPU under MuJoCo Warp, the first group's Warp kernels compile in a child process in
      this many threads (:mod:`mjx_grasp.warp_kernels`) while its training program compiles here; None: the
      machine's cores (at most ``warp_kernels.MAX_WORKERS``); 0: none, the first step compiles them one by one.

  Returns:
    The run directory.

  Every check that can fail on the options (configuration values, case file, the group's physics, ``out``) is made
  before ``out`` is written; a run this call starts that fails or is interrupted before its first checkpoint is
  removed again (nothing to resume), so the same or a corrected command starts it afresh.

  Raises:
    UserError, ValueError: bad configuration values or case file.
    RunExistsError, RunMismatchError, NotARunError: see :func:`prepare_run`.
  """
  if resume and force:
    raise UserError("--resume and --force exclude each other")
  if warp_kernel_threads is not None and (isinstance(warp_kernel_threads, bool) or not isinstance(
      warp_kernel_threads, (int, np.integer)) or warp_kernel_threads < 0):
    raise UserError(f"warp_kernel_threads must be None or an integer >= 0, got {warp_kernel_threads!r}")
  check_out_dir(out, resume=resume)
  import jax

  dev = devices if isinstance(devices, Devices) else select_devices(devices)
  writer = jax.process_index() == 0
  if not writer:
    say = lambda line: None
  try:
    cfgs = {name: build_config(name, spec.overrides) for name in spec.configs}
    groups = make_groups(cfgs, spec.seeds, spec.shared_sensing)
    cases, cases_info = load_test_cases(spec)
    check_groups(groups)
  except UserError:
    raise
  except ValueError as e:  # a bad override value or case file: the user's, reported before any work starts
    raise UserError(str(e)) from e
  record = run_config(spec, cfgs, groups, cases_info, command, dev.describe())
  source = None
  if models_from is not None:
    source = check_models_from(models_from, out, record)
    stored = source.read_config()
    record["models_from"] = {"path": str(Path(models_from).absolute()), "created": stored["created"],
                             "cases": stored["cases"]}
  if jax.process_count() > 1:
    # Every process checks the directory before process 0 changes it, then all read the state it left.
    prepare_run(out, record, resume=resume, force=force, say=say, write=False)
    _barrier("mjx_grasp.sweep.checked")
  out_existed, had_run = Path(out).exists(), RunDir(out).exists() and not force
  run, finished = prepare_run(out, record, resume=resume, force=force, say=say, write=writer)
  _barrier("mjx_grasp.sweep.prepared")
  if finished:
    say(f"{run.path} is already finished; nothing to do")
    return run
  if source is not None and writer:
    linked = link_trained_models(source, run, groups)
    if linked:
      say(f"testing the models trained in {source.path} ({linked} group(s) linked; no training)")
  _barrier("mjx_grasp.sweep.linked")
  try:
    return _sweep_groups(run, spec, cfgs, groups, cases, cases_info, dev, writer, say=say, on_chunk=on_chunk,
                         stop_after_chunks=stop_after_chunks, checkpoint_every_s=checkpoint_every_s,
                         after_s=after_s, warp_kernel_threads=warp_kernel_threads)
  except BaseException:
    # A run this call started that stopped before its first checkpoint leaves nothing to resume: its config.json
    # (and any episode file) goes, so that the same command, or a corrected one, starts it again.
    if writer and not had_run:
      with contextlib.suppress(OSError):
        run.discard_unstarted(remove_dir=not out_existed)
    raise


def _sweep_groups(run: RunDir, spec: SweepSpec, cfgs: Mapping[str, Config], groups: Sequence[Group], cases,
                  cases_info: Mapping[str, Any], dev: Devices, writer: bool, *, say: Callable[[str], None],
                  on_chunk: Callable[[ChunkProgress], None] | None, stop_after_chunks: int | None,
                  checkpoint_every_s: float, after_s: float = 0.0,
                  warp_kernel_threads: int | None = None) -> RunDir:
  """Train, test and analyse every group of a prepared run directory (the body of :func:`run_sweep`)."""
  import jax
  t0 = time.time()
  say(f"sweep: {len(spec.configs)} configuration(s) x {len(spec.seeds)} seed(s) in {len(groups)} group(s), "
      f"{cfgs[spec.configs[0]].sac.total_env_steps:,} steps per model, {cases_info['n_cases']} test cases, "
      f"{dev.count} {dev.devices[0].platform} device(s) -> {run.path}")
  if cases_info.get("note"):
    say(f"note: {cases_info['note']}")

  chunks_done = 0
  from mjx_grasp import evaluate, train

  n_cases = int(cases_info["n_cases"])
  estimate = CallEstimate(
      test_periods={g.name: g.num_models * n_cases * evaluate.MAX_PERIODS for g in groups},
      budgets={g.name: g.num_models * train.step_budget(g.cfg.sac) for g in groups}, after_s=after_s)
  groups_done: list[str] = []

  def counting(prog: ChunkProgress) -> None:
    nonlocal chunks_done
    chunks_done += int(prog.checkpointed)
    if on_chunk is not None:
      on_chunk(prog)
    if prog.checkpointed and stop_after_chunks is not None and chunks_done >= stop_after_chunks:
      raise SweepInterrupted(f"stopped after {chunks_done} chunk(s) as asked")

  group_info: dict[str, Any] = {}
  kernels_started = False  # MuJoCo Warp's kernels are built once per process: every group steps the same scene
  for gi, group in enumerate(groups, start=1):
    test_path = run.group_test_path(group.name)
    latest = run.latest_checkpoint(group.name)
    if test_path.is_file() and latest is not None:
      say(f"[{gi}/{len(groups)} {group.name}] already trained and tested; skipped")
      group_info[group.name] = {"chunks": latest[0], "skipped": True}
      continue
    per_device, n_cases = dev.padded(group.num_models) // dev.count, int(np.shape(cases.mass)[0])
    progs = programs(group.cfg, dev.mesh, num_models=per_device, num_cases=n_cases)
    kernels = None
    if not kernels_started and warp_kernel_threads != 0 and dev.mesh is None and jax.default_backend() == "gpu":
      kernels = start_warp_kernels(progs, warp_kernel_threads)
      kernels_started = kernels is not None
    keys = model_keys(spec.base_seed, group.model_seeds)
    params = group_params(group)
    pad = dev.padded(group.num_models) - group.num_models
    say(f"[{gi}/{len(groups)} {group.name}] {group.num_models} models ({len(group.configs)} configuration(s) x "
        f"{len(group.seeds)} seeds), obs size {progs.env.observation_size}"
        + (f" (padded for {'+'.join(group.cfg.env.sensing.layout_frameworks)})"
           if group.cfg.env.sensing.layout_frameworks else "")
        + f", physics {progs.impls}"
        + (f", on {dev.count} devices" if dev.count > 1 else "")
        + (f" (+{pad} padding copies of the last model, never reported)" if pad else ""))
    # Off the GPU every scene of the group has the same implementation (``sim.impl`` resolves without the batch).
    for what, batch in (("training", per_device * group.cfg.sac.num_envs), ("testing", per_device * n_cases)):
      warning = cpu_lapack_warning(batch, progs.env.scene.impl, jax.default_backend(), jax.lib.__version__)
      if warning:
        say(f"[{gi}/{len(groups)} {group.name}] {what}: {warning}")
    # The test programs compile in a thread while the group trains (first while its training chunk compiles).
    tests_ahead: dict[str, Any] = {}
    ahead = _start_thread(lambda p=progs, k=keys, q=params: tests_ahead.update(
        fns=precompile_tests(p, k, q, cases, dev)))
    try:
      ts, chunks, info = train_group(run, group, progs, keys, params, group_index=gi, num_groups=len(groups),
                                     say=say, on_chunk=counting, devices=dev, write=writer,
                                     checkpoint_every_s=checkpoint_every_s, background_final=True,
                                     call_eta=lambda prog: estimate.remaining(prog, groups_done), kernels=kernels)
    except BaseException:
      with contextlib.suppress(Exception):
        ahead.join()
      raise
    finish = info.pop("finish", None)
    try:
      try:
        ahead.join()
      except Exception as e:  # noqa: BLE001 -- the test programs then compile at their first call, as without it
        say(f"[{gi}/{len(groups)} {group.name}] note: compiling the test programs ahead failed "
            f"({type(e).__name__}: {e}); they compile now")
      test_fns = tests_ahead.get("fns")
      # The group's last checkpoint is written while its models are tested.
      cols = evaluate_group(group, progs, ts, keys, params, cases, say, devices=dev, fns=test_fns)
    except BaseException:
      if finish is not None:
        finish(notify=False)  # an interrupted evaluation still leaves the finished training resumable
      raise
    if finish is not None:
      finish()
    del ts
    if writer:
      order = list(TEST_KEY_COLUMNS) + [c for c in cols if c not in TEST_KEY_COLUMNS]
      results_lib.write_columns(test_path, cols, order)
    info["physics"] = progs.impls
    info["tests_compiled_ahead"] = test_fns is not None and test_fns.fallbacks == 0
    group_info[group.name] = info
    groups_done.append(group.name)

  _barrier("mjx_grasp.sweep.tested")
  if not writer:
    return run

  # Tables of the whole run, in group order (finished groups' rows come from their files).
  test_parts = [run.group_test_path(g.name) for g in groups]
  header, _ = results_lib.read_csv(test_parts[0])
  n_test = results_lib.concat_csv(run.test_results_path, test_parts, header)
  episode_parts = []
  for g in groups:
    latest = run.latest_checkpoint(g.name)
    episode_parts += run.episode_parts(g.name, latest[0] if latest else 0)
  n_train = results_lib.concat_csv(run.train_episodes_path, episode_parts, TRAIN_COLUMNS)
  say(f"wrote {n_test:,} test results and {n_train:,} training episodes")

  stored = run.read_config()
  config_info = {
      "preset": spec.preset, "configs": ", ".join(spec.configs), "n_seeds": len(spec.seeds),
      "total_env_steps": stored["total_env_steps"], "envs_per_model": stored["envs_per_model"],
      "test cases": f"{cases_info['n_cases']} ({cases_info['source']})",
      "device": f"{stored['versions'].get('device_kind')} ({stored['versions'].get('backend')})",
      "devices used by this call": f"{dev.count} ({jax.process_count()} process(es))",
      "versions": {k: stored["versions"].get(k) for k in ("jax", "mujoco", "brax", "python")},
      "git revision": stored["git"].get("revision") or "unknown",
      "wall time of this call": _hms(time.time() - t0),
  }
  if stored.get("models_from"):
    config_info["models"] = (f"trained in {stored['models_from']['path']} (created {stored['models_from']['created']}) "
                             "and tested here; the training episodes are that run's")
  for name, info in group_info.items():
    if info.get("unfinished_models"):
      config_info[f"{name}: models that hit the iteration cap"] = ", ".join(info["unfinished_models"])
    if info.get("env_steps_per_s"):
      config_info[f"{name}: training env steps/s (all models)"] = f"{info['env_steps_per_s']:,.0f}"
    if info.get("physics"):
      config_info[f"{name}: physics"] = info["physics"]
  for g in groups:
    config_info[f"{g.name}: contact physics"] = config_lib.describe_physics(g.cfg.sim)
  write_analysis(run, spec, config_info, say)
  run.mark_finished({"groups": group_info, "test_rows": n_test, "train_episodes": n_train,
                    "devices": dev.describe()})
  say(f"results written in {_hms(time.time() - t0)}: {run.report_path}")
  return run


# ----------------------------------------------------------------------------------------------------------------
# Command line.


def _positive(text: str) -> int:
  try:
    v = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
  if v < 1:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
  return v


#: Range of ``--base-seed`` (``jax.random.PRNGKey`` takes a signed 64-bit seed).
SEED_RANGE = (-(2 ** 63), 2 ** 63 - 1)


def _seed(text: str) -> int:
  try:
    v = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
  if not SEED_RANGE[0] <= v <= SEED_RANGE[1]:
    raise argparse.ArgumentTypeError(f"expected an integer from -2**63 to 2**63 - 1, got {v}")
  return v


def _nonnegative_int(text: str) -> int:
  try:
    v = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
  if v < 0:
    raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {v}")
  return v


def _nonnegative_seconds(text: str) -> float:
  try:
    v = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0, got {text!r}") from None
  if not v >= 0:  # NaN fails too; inf means only each group's last chunk
    raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0, got {text}")
  return v


class _Parser(argparse.ArgumentParser):
  def error(self, message: str):  # one line and exit code 2, like every other user error
    self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
  """The CLI's argument parser."""
  presets = "\n".join(f"  {k:<6} {p.description}" for k, p in PRESETS.items())
  layout = "\n".join("  " + line.strip() for line in results_lib.describe_layout().splitlines())
  p = _Parser(
      prog="python -m mjx_grasp.sweep",
      description=__doc__,
      formatter_class=argparse.RawDescriptionHelpFormatter,
      epilog=f"presets:\n{presets}\n\nrun directory:\n{layout}\n\nexit codes: 0 done, 2 bad options or run "
             "directory state, 130 interrupted (resume with --resume)")
  p.add_argument("--experiment", choices=("rewards", "sensing", "all"), default=None,
                 help="which of the paper's experiments to run (default: all = the 7 distinct configurations; "
                      "smoke preset: eps_delta and beta)")
  p.add_argument("--configs", default=None, metavar="A,B,...",
                 help=f"comma-separated configurations instead of an experiment's, from {list(CONFIGS)} "
                      "('full' = eps_delta)")
  p.add_argument("--seeds", type=_positive, default=None, metavar="N",
                 help="seeds per configuration, ids 0..N-1 (default: 40; smoke preset: 2)")
  p.add_argument("--base-seed", type=_seed, default=0, metavar="S", help="root PRNG seed of every model (default 0)")
  p.add_argument("--steps", type=_positive, default=None, metavar="N",
                 help="policy steps per model, sac.total_env_steps (default 25,000)")
  p.add_argument("--envs-per-model", type=_positive, default=None, metavar="E",
                 help="parallel envs per model, sac.num_envs (default 32)")
  p.add_argument("--cases", default="authors", metavar="SET",
                 help="test cases: 'authors' (default: the authors' 240 cases, packaged), 'generated' (the project's "
                      "generated 240-case set) or a CSV file in the authors' schema")
  p.add_argument("--physics", choices=("auto",) + tuple(config_lib.PHYSICS_PROFILES), default="auto",
                 help="physics profile applied before the preset and --set: 'gpu' (MuJoCo Warp, dt 1/240), 'cpu' "
                      "(MJX-JAX, dt 1/480) or 'auto' (default: 'gpu' where a CUDA GPU and MuJoCo Warp are present, "
                      "else 'cpu'); both use the config's contact defaults (elliptic cone, impratio 10), which hold "
                      "a squeezed object (docs/fidelity.md)")
  p.add_argument("--test-objects", type=_positive, default=None, metavar="K",
                 help="test only the first K objects of each type (8 wrist-error cases each; default: all)")
  p.add_argument("--test-cases", type=_positive, default=None, metavar="N",
                 help="test only N cases, evenly spaced over the test set (after --test-objects; default: all)")
  p.add_argument("--out", default=None, metavar="DIR",
                 help="run directory (default runs/<preset>): a new or empty directory, or one holding a run of this "
                      "program (see --resume, --force); a file or another non-empty directory is refused")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="override any config field, e.g. --set sac.learning_rate=3e-4 (repeatable; applied after the "
                      "preset and the options above)")
  p.add_argument("--preset", choices=tuple(PRESETS), default="paper",
                 help="defaults for the options above (default: paper)")
  p.add_argument("--sensing-groups", choices=SENSING_GROUPINGS, default="shared",
                 help="shared (default): configurations of different sensing frameworks train in one group on a "
                      "padded observation; separate: one group per sensing framework, each on its own observation")
  p.add_argument("--checkpoint-every", type=_nonnegative_seconds, default=DEFAULT_CHECKPOINT_EVERY_S,
                 metavar="SECONDS",
                 help="least time between two checkpoints of a group's training (default "
                      f"{DEFAULT_CHECKPOINT_EVERY_S:g}; 0: after every chunk of sac.checkpoint_every_iters "
                      "iterations; a group's last chunk is always checkpointed). An interruption loses at most this "
                      "much training; results do not depend on it")
  p.add_argument("--resume", action="store_true",
                 help="continue the unfinished run in --out from its last checkpoints (give the original options); "
                      "an --out without a run is refused")
  p.add_argument("--force", action="store_true", help="overwrite a run (finished or not) in --out")
  p.add_argument("--models-from", default=None, metavar="RUN",
                 help="test the models of the finished run RUN instead of training: give RUN's options with other "
                      "--cases / --test-objects / --test-cases; its last checkpoints and training episodes are "
                      "linked into --out, and only the tests run")
  p.add_argument("--devices", type=_positive, default=None, metavar="N",
                 help="spread the models over the first N visible devices (default: all; results do not depend "
                      "on N beyond float rounding, so a run may be resumed with another N)")
  p.add_argument("--distributed", action="store_true",
                 help="one process of a run over several hosts: call jax.distributed.initialize() first (its "
                      "settings from the cluster environment or the JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and "
                      "JAX_PROCESS_ID variables); only process 0 writes --out, which every host must share")
  p.add_argument("--compile-cache", default=None, metavar="DIR",
                 help="JAX persistent compilation cache ('off' to disable; default $MJX_GRASP_JAX_CACHE or "
                      "~/.cache/mjx_grasp/jax)")
  p.add_argument("--warp-kernel-threads", type=_nonnegative_int, default=None, metavar="N",
                 help="on a GPU under MuJoCo Warp, compile Warp's kernels in a child process in N threads while "
                      "the training program compiles (default: the machine's cores, at most 16; 0: let the first "
                      "physics step compile them one by one)")
  p.add_argument("--no-render", action="store_true",
                 help="do not render one test success and one failure per object type into report.md")
  p.add_argument("--quiet", action="store_true", help="print only warnings and the final line")
  return p


def spec_from_args(args: argparse.Namespace) -> SweepSpec:
  """The SweepSpec of parsed arguments (preset defaults filled in).

  Raises:
    UserError: an unknown configuration name.
  """
  preset = PRESETS[args.preset]
  if args.configs is not None:
    configs = parse_configs(args.configs)
    experiments = ("rewards", "sensing")
  elif args.experiment is None and preset.configs is not None:
    configs, experiments = preset.configs, ("rewards", "sensing")
  else:
    experiment = args.experiment or "all"
    configs = EXPERIMENT_CONFIGS[experiment]
    experiments = ("rewards", "sensing") if experiment == "all" else (experiment,)
  seeds = args.seeds if args.seeds is not None else preset.seeds
  steps = args.steps if args.steps is not None else preset.steps
  envs = args.envs_per_model if args.envs_per_model is not None else preset.envs_per_model
  physics = getattr(args, "physics", "auto")
  physics = config_lib.auto_physics_profile() if physics == "auto" else physics
  overrides = (*config_lib.PHYSICS_PROFILES[physics], *preset.overrides, f"sac.total_env_steps={steps}",
               f"sac.num_envs={envs}", *args.set)
  test_objects = args.test_objects if args.test_objects is not None else preset.test_objects
  test_cases = args.test_cases if args.test_cases is not None else preset.test_cases
  return SweepSpec(configs=tuple(configs), seeds=tuple(range(seeds)), base_seed=args.base_seed,
                   overrides=tuple(overrides), cases=args.cases, test_objects=test_objects, test_cases=test_cases,
                   experiments=tuple(experiments), preset=args.preset, sensing_groups=args.sensing_groups)


def _setup_compile_cache(option: str | None) -> None:
  import jax

  if option == "off" or (option is None and jax.config.jax_compilation_cache_dir):
    return  # off, or already set by the embedding program (e.g. the tests)
  path = option or os.environ.get("MJX_GRASP_JAX_CACHE") or str(Path.home() / ".cache" / "mjx_grasp" / "jax")
  jax.config.update("jax_compilation_cache_dir", path)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _init_distributed() -> None:
  """``jax.distributed.initialize()`` before any other use of jax (one process per host).

  On a cluster that jax detects (SLURM, Open MPI, Kubernetes, TPU pods) it needs no arguments; elsewhere set
  ``JAX_COORDINATOR_ADDRESS`` (host:port of process 0), ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID`` on every host.
  """
  import jax

  kwargs: dict[str, Any] = {}
  for name, key, kind in (("JAX_COORDINATOR_ADDRESS", "coordinator_address", str),
                          ("JAX_NUM_PROCESSES", "num_processes", int), ("JAX_PROCESS_ID", "process_id", int)):
    if os.environ.get(name):
      try:
        kwargs[key] = kind(os.environ[name])
      except ValueError:
        raise UserError(f"--distributed: {name}={os.environ[name]!r} is not a valid {key}") from None
  jax.distributed.initialize(**kwargs)


def jax_process_index() -> int:
  import jax

  return jax.process_index()


def render_examples(run: RunDir, say: Callable[[str], None]) -> None:
  """One rendered success and one failure per object type into report.md, after the sweep (``mjx_grasp.render``).

  Rendering is a step after the sweep and never fails it: without an OpenGL backend the report keeps no renders and
  a warning says why.
  """
  from mjx_grasp import render  # the render module builds on this one; imported only for this last step

  if not run.is_finished():
    return
  try:
    render.render_report_examples(run.path, say=say)
  except (render.RenderUnavailable, UserError) as e:
    say(f"WARNING: report.md has no rendered episodes: {e}")
  except Exception as e:  # noqa: BLE001 - the sweep's results are written; a rendering fault must not hide them
    say(f"WARNING: rendering the report's example episodes failed ({type(e).__name__}: {e}); report.md keeps "
        f"everything else; retry with: python -m mjx_grasp.render --run {run.path} --report-examples")


def main(argv: Sequence[str] | None = None, *, stop_after_chunks: int | None = None,
         on_chunk: Callable[[ChunkProgress], None] | None = None) -> int:
  """Command-line entry point; returns the exit code.

  Args:
    argv: arguments (default ``sys.argv[1:]``).
    stop_after_chunks: see :func:`run_sweep` (tests only; the run stops as if interrupted, exit code 130).
    on_chunk: see :func:`run_sweep`.
  """
  call_t0 = time.time()
  argv = list(sys.argv[1:] if argv is None else argv)
  parser = build_parser()
  args = parser.parse_args(argv)
  def say(line: str) -> None:
    if not args.quiet or "WARNING" in line or line.startswith(("done in", "results written in")):
      print(line, flush=True)

  out = args.out or os.path.join("runs", args.preset)
  try:
    if args.distributed:
      _init_distributed()
    if args.resume and args.force:
      raise UserError("--resume and --force exclude each other")
    check_out_dir(out, resume=args.resume)
    spec = spec_from_args(args)
    if args.cases not in CASE_SETS and not os.path.isfile(args.cases):
      raise UserError(f"--cases {args.cases}: no such file (allowed: {', '.join(CASE_SETS)} or a CSV file)")
    if args.test_objects is not None or args.test_cases is not None:
      _check_test_options(args)
    _setup_compile_cache(args.compile_cache)
    devices = select_devices(args.devices)
    run = run_sweep(spec, out, resume=args.resume, force=args.force,
                    command=["python", "-m", "mjx_grasp.sweep", *argv], say=say, on_chunk=on_chunk,
                    stop_after_chunks=stop_after_chunks, devices=devices,
                    checkpoint_every_s=args.checkpoint_every, models_from=args.models_from,
                    after_s=0.0 if args.no_render else RENDER_EXAMPLES * RENDER_EXAMPLE_S,
                    warp_kernel_threads=args.warp_kernel_threads)
    if not args.no_render and jax_process_index() == 0:
      say(f"rendering one success and one failure per object type into report.md (about "
          f"{_hms(RENDER_EXAMPLES * RENDER_EXAMPLE_S)} on a 2-core CPU; --no-render skips it)")
      render_examples(run, say)
    say(f"done in {_hms(time.time() - call_t0)}: {run.report_path}")
  except (UserError, RunExistsError, RunMismatchError, NotARunError) as e:
    print(f"{parser.prog}: error: {e}", file=sys.stderr)
    return 2
  except KeyboardInterrupt as e:
    print(f"{parser.prog}: {interrupted_message(out, str(e) or 'Ctrl-C')}", file=sys.stderr)
    return 130
  return 0


def _check_test_options(args: argparse.Namespace) -> None:
  """Refuse ``--test-objects`` / ``--test-cases`` beyond what the ``--cases`` set holds (see
  :func:`check_test_selection`); a bad case file is reported as one line."""
  from mjx_grasp import cases as cases_lib

  try:
    test_set = cases_lib.load_test_set(args.cases)
  except ValueError as e:
    raise UserError(str(e)) from e
  check_test_selection(test_set, args.test_objects, args.test_cases, name=f"--cases {args.cases}")


def interrupted_message(out: str | os.PathLike, reason: str) -> str:
  """What an interruption left in ``out``, and how to go on: the checkpoints a resume continues from, or that there
  is nothing to resume."""
  run = RunDir(out)
  try:
    finished, counts = run.is_finished(), run.checkpoint_counts() if run.exists() else {}
  except OSError:
    finished, counts = False, {}
  if finished:
    return f"interrupted ({reason}) after the run in {run.path} finished; nothing to resume"
  if not counts:
    return (f"interrupted ({reason}) before the first checkpoint; nothing to resume in {run.path} (run the same "
            "command again to start over)")
  groups = ", ".join(f"{g}: {n}" for g, n in counts.items())
  where = run.path / results_lib.CHECKPOINTS_DIR
  return (f"interrupted ({reason}); {sum(counts.values())} checkpoint(s) in {where} ({groups}): continue with the "
          "same options and --resume")


if __name__ == "__main__":
  sys.exit(main())
