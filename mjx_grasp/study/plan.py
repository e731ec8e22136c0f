"""What a sweep computes: the study whose configurations and experiments it runs (the paper's, or a spec file's),
the presets, the run's specification (``SweepSpec``), its groups of configurations that share one compiled program,
and the test cases it selects.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_grasp import config as config_lib
from mjx_grasp import results as results_lib
from mjx_grasp import specs
from mjx_grasp.config import Config
from mjx_grasp.specs import Study
from mjx_grasp.types import REWARD_FRAMEWORKS, SENSING_FRAMEWORKS


FORMAT = "mjx_grasp.sweep.v1"

# The paper's study as module tables (the defaults of the command line's help and of callers that name the paper's
# configurations); everything that computes takes a Study (``SweepSpec.study``) instead.
#: The paper's configurations: name -> (reward framework, sensing framework); from its spec
#: (``experiments/paper.toml``, :mod:`mjx_grasp.specs`), as are the tables below.
CONFIGS: dict[str, tuple[str, str]] = dict(specs.PAPER_STUDY.configurations)
#: Other names accepted for a configuration.
ALIASES: dict[str, str] = dict(specs.PAPER_STUDY.aliases)
#: Configurations of each experiment (CLI names); ``all`` is their union in this order.
EXPERIMENT_CONFIGS: dict[str, tuple[str, ...]] = {
    **{name: e.configs for name, e in specs.PAPER_STUDY.experiments.items()}, "all": specs.PAPER_STUDY.all_configs()}
#: The paper's experiments whose statistics a run of "all" computes (CLI names).
PAPER_EXPERIMENTS: tuple[str, ...] = tuple(specs.PAPER_STUDY.experiments)
#: CLI experiment name -> key of :data:`mjx_grasp.stats.EXPERIMENTS`.
STATS_EXPERIMENT: dict[str, str] = {name: e.stats_key for name, e in specs.PAPER_STUDY.experiments.items()}

#: How ``--experiment`` names a spec file: ``PATH.toml`` (the union of its experiments) or ``PATH.toml:NAME`` (one).
SPEC_SUFFIX = ".toml"

#: How configurations of different sensing frameworks are grouped: "shared" (one group, padded observations) or
#: "separate" (a group per sensing framework, each with its own observation size).
SENSING_GROUPINGS = ("shared", "separate")

#: Config fields that the configuration name decides; ``--set`` may not change them.
_NAMED_FIELDS = ("env.reward.framework", "env.sensing.framework")

#: Stream of the test-episode keys, folded into a model's key (apart from the training stream it is split into).
EVAL_STREAM = 0x7E57


def eval_keys(model_key, n_cases: int):
  """(n_cases, 2) reset keys of one model's test episodes, case i's at row i: they derive from the model's own key,
  so its results depend neither on the other models in its batch nor on which cases are run with it."""
  import jax  # pylint: disable=import-outside-toplevel

  return jax.random.split(jax.random.fold_in(model_key, EVAL_STREAM), n_cases)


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
# Studies: the configurations and experiments a run draws on.


def check_study(study: Study) -> Study:
  """``study`` if every configuration's frameworks are ones this library simulates.

  Raises:
    UserError: the field (``configurations.NAME.reward`` or ``.sensing``) and the allowed values.
  """
  for name, (reward, sensing) in study.configurations.items():
    for field, value, allowed in (("reward", reward, REWARD_FRAMEWORKS), ("sensing", sensing, SENSING_FRAMEWORKS)):
      if value not in allowed:
        raise UserError(f"{study.source}: configurations.{name}.{field} is {value!r}; the {field} frameworks are "
                        f"{', '.join(allowed)}")
  return study


def split_experiment(text: str) -> tuple[str | None, str]:
  """``(spec file or None, experiment name)`` of an ``--experiment`` value: ``NAME`` (an experiment of the paper's
  study, or ``all``), ``PATH.toml`` (all of the file's experiments) or ``PATH.toml:NAME`` (one of them)."""
  text = text.strip()
  if text.endswith(SPEC_SUFFIX):
    return text, "all"
  path, sep, name = text.rpartition(":")
  if sep and path.endswith(SPEC_SUFFIX):
    return path, name.strip() or "all"
  return None, text


def load_study(path: str | os.PathLike) -> Study:
  """The study of spec file ``path``, checked (:func:`check_study`).

  Raises:
    UserError: no such file, one that cannot be read, or a malformed spec (the message names the field).
  """
  p = Path(path)
  if not p.is_file():
    raise UserError(f"--experiment {path}: no such file (give a spec file PATH{SPEC_SUFFIX}[:EXPERIMENT] in the "
                    "layout of experiments/paper.toml, or an experiment of the paper: "
                    f"{', '.join(EXPERIMENT_CONFIGS)})")
  try:
    study = specs.load(p)
  except UnicodeDecodeError as e:
    raise UserError(f"--experiment {path}: not a text file ({e})") from None
  except OSError as e:
    raise UserError(f"--experiment {path}: cannot read it ({e.strerror or e})") from None
  except ValueError as e:  # specs names the field
    raise UserError(f"--experiment {e}") from None
  try:
    return check_study(study)
  except UserError as e:
    raise UserError(f"--experiment {e}") from None


def experiment_configs(study: Study, name: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
  """``(configurations, experiments)`` that ``--experiment`` ``name`` of ``study`` runs: one experiment's, or with
  ``all`` the union of the study's configurations and all its experiments.

  Raises:
    UserError: ``name`` is not an experiment of ``study`` (the message lists them).
  """
  if name == "all":
    return study.all_configs(), tuple(study.experiments)
  if name not in study.experiments:
    hint = f" or a spec file FILE{SPEC_SUFFIX}[:EXPERIMENT]" if study is specs.PAPER_STUDY else ""
    raise UserError(f"--experiment: unknown experiment {name!r} of {study.source}; choose from "
                    f"{', '.join([*study.experiments, 'all'])}{hint}")
  return study.experiments[name].configs, (name,)


def study_from_record(record: Mapping[str, Any]) -> Study:
  """The study a run's config.json record (:func:`run_config`) ran; records without one ran the paper's.

  Raises:
    UserError: the recorded study is malformed (config.json edited by hand).
  """
  data = record.get("study")
  if data is None:
    return specs.PAPER_STUDY
  try:
    study = specs.from_data(data, "the study in config.json")
  except (TypeError, ValueError, AttributeError) as e:
    raise UserError(f"config.json: its study is malformed: {e}") from None
  return specs.PAPER_STUDY if study == specs.PAPER_STUDY else check_study(study)


def record_defaults() -> dict[str, Any]:
  """What the fields a config.json record gained since a run was recorded mean for that run (its study: the
  paper's), so that such a run resumes, or gives its models, as it would have before."""
  return {"study": specs.PAPER_STUDY.to_data()}


# ----------------------------------------------------------------------------------------------------------------
# Specification: what a run computes.


@dataclasses.dataclass(frozen=True)
class SweepSpec:
  """Everything that decides a sweep's results (config.json records it; a resume must match it).

  Attributes:
    configs: configuration names in run order (each a configuration of ``study``).
    seeds: seed ids.
    base_seed: root of every model's key.
    overrides: config overrides applied to every configuration, in order (preset's, then options, then ``--set``).
    cases: "authors" (the authors' 240 cases, package data), "generated" (or None: the generated 240-case set) or a
      test-case file.
    test_objects: objects per type kept from the test set (None: all).
    test_cases: number of test cases kept, evenly spaced over the (object-subset) set (None: all).
    experiments: names of ``study``'s experiments whose statistics are computed (restricted to the configurations
      run); None: all of them.
    preset: preset name.
    sensing_groups: one of :data:`SENSING_GROUPINGS`.
    study: the study whose configurations and experiments these are (default: the paper's).

  Raises:
    UserError: an experiment or a configuration that ``study`` lacks, or a framework this library does not know.
  """

  configs: tuple[str, ...]
  seeds: tuple[int, ...]
  base_seed: int = 0
  overrides: tuple[str, ...] = ()
  cases: str | None = "authors"
  test_objects: int | None = None
  test_cases: int | None = None
  experiments: tuple[str, ...] | None = None
  preset: str = "paper"
  sensing_groups: str = "shared"
  study: Study = specs.PAPER_STUDY

  def __post_init__(self):
    if self.experiments is None:
      object.__setattr__(self, "experiments", tuple(self.study.experiments))
    bad = [e for e in self.experiments if e not in self.study.experiments]
    if bad:
      raise UserError(f"unknown experiment(s) {bad} of {self.study.source}; choose from {list(self.study.experiments)}")
    for name in self.configs:
      resolve_config_name(name, self.study)
    if self.study is not specs.PAPER_STUDY:
      check_study(self.study)

  @property
  def shared_sensing(self) -> bool:
    """Configurations of different sensing frameworks share a group (padded observations)."""
    return self.sensing_groups == "shared"

  @classmethod
  def from_record(cls, record: Mapping[str, Any]) -> SweepSpec:
    """The spec a run's config.json record (:func:`run_config`) was written from; records of older runs give the
    settings those runs had (test cases named by file, one group per sensing framework, the paper's study)."""
    cases_info = record.get("cases") or {}
    source = str(cases_info.get("source", ""))
    study = study_from_record(record)
    return cls(
        configs=tuple(record["configs"]), seeds=tuple(int(s) for s in record["seeds"]),
        base_seed=int(record.get("base_seed", 0)), overrides=tuple(record.get("overrides", ())),
        # "set" names a packaged set ("authors", "generated") or the file; runs before it recorded the file as source.
        cases=cases_info.get("set") or (None if source.startswith("generated") or not source else source),
        test_objects=cases_info.get("objects_per_type"), test_cases=cases_info.get("num_cases"),
        experiments=tuple(record.get("experiments", study.experiments)), preset=record.get("preset", "paper"),
        # A run recorded before sensing frameworks shared groups had one group per sensing framework.
        sensing_groups=record.get("sensing_groups", "separate"), study=study)


def resolve_config_name(name: str, study: Study = specs.PAPER_STUDY) -> str:
  """Canonical configuration name of ``name`` in ``study`` (aliases resolved).

  Raises:
    UserError: unknown name.
  """
  name = name.strip()
  name = study.aliases.get(name, name)
  if name not in study.configurations:
    choices = list(study.configurations) + list(study.aliases)
    raise UserError(f"unknown configuration {name!r}; choose from {choices}")
  return name


def parse_configs(text: str, study: Study = specs.PAPER_STUDY) -> tuple[str, ...]:
  """Comma-separated configuration names of ``study`` -> canonical names, duplicates dropped, order kept."""
  out: list[str] = []
  for part in text.split(","):
    if not part.strip():
      continue
    c = resolve_config_name(part, study)
    if c not in out:
      out.append(c)
  if not out:
    raise UserError("--configs needs at least one configuration name")
  return tuple(out)


def build_config(name: str, overrides: Sequence[str] = (), study: Study = specs.PAPER_STUDY) -> Config:
  """The Config of configuration ``name`` of ``study`` with ``overrides`` applied.

  The replay buffer is sized to hold a model's whole budget (SPEC §7) plus one iteration's rows unless
  ``sac.replay_size`` is overridden.

  Raises:
    UserError: unknown name, or an override of a field that the configuration name decides.
    ValueError: a bad override (the config module's message).
  """
  name = resolve_config_name(name, study)
  for item in overrides:
    key = item.split("=", 1)[0].strip()
    if key in _NAMED_FIELDS:
      raise UserError(f"--set {key} is decided by the configuration name; choose configurations with --configs "
                      f"(from {list(study.configurations)})")
  reward, sensing = study.configurations[name]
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
      "study": spec.study.to_data(),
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
