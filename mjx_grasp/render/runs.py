"""A sweep's run directory opened for rendering (settings, test cases, test results) and the test episodes chosen
from it."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import numpy as np

from mjx_grasp import results as results_lib
from mjx_grasp.results import RunDir
from mjx_grasp.study import plan as study_plan
from mjx_grasp.study import programs as study_programs
from mjx_grasp.study.plan import UserError
from mjx_grasp.types import OBJECT_TYPES, WRIST_CASES


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
  """One test episode of one model.

  Attributes:
    config: configuration name.
    seed: seed id.
    index: row of the case among the run's test cases (its reset key's index).
    case_id: row of the case in the full test-case file.
    object_type: "box", "cylinder" or "sphere".
    wrist_case: letter A-H.
    recorded: the run's test-results row of this episode (strings), or None.
  """

  config: str
  seed: int
  index: int
  case_id: int
  object_type: str
  wrist_case: str
  recorded: Mapping[str, str] | None = None

  @property
  def name(self) -> str:
    """File stem of the episode's outputs."""
    return f"{self.config}_seed{self.seed}_{self.object_type}_{self.wrist_case}_case{self.case_id}"


@dataclasses.dataclass
class RunInfo:
  """A run directory opened for rendering: its settings, test cases and test results.

  Attributes:
    run: the RunDir.
    record: config.json.
    spec: the SweepSpec that reproduces the run's test cases and configs (and its study, from config.json).
    cases: (N,) GraspCase of the run's test cases (numpy leaves).
    results: rows of test_results.csv (empty if the run has none yet).
    cache: the compiled programs the rendering builds and reuses (the group's programs, the env's jitted reset and
      recording step), owned by the caller of :func:`open_run`.
  """

  run: RunDir
  record: dict[str, Any]
  spec: Any
  cases: Any
  results: list[dict[str, str]]
  cache: study_programs.ProgramCache = dataclasses.field(default_factory=study_programs.ProgramCache)

  @property
  def configs(self) -> list[str]:
    return list(self.record["configs"])

  @property
  def seeds(self) -> list[int]:
    return [int(s) for s in self.record["seeds"]]

  @property
  def num_cases(self) -> int:
    return int(np.shape(self.cases.mass)[0])

  def recorded(self, config: str, seed: int, case_id: int) -> dict[str, str] | None:
    for r in self.results:
      if r.get("config") == config and r.get("seed") == str(seed) and r.get("case_id") == str(case_id):
        return r
    return None


def open_run(run_dir: str | os.PathLike, cache: study_programs.ProgramCache | None = None) -> RunInfo:
  """Read a sweep's run directory (config.json, test cases, test results); rendering from it keeps its compiled
  programs in ``cache`` (None: new ones; the sweep passes its own, whose group programs the rendering reuses).

  Raises:
    UserError: not a run directory, or its test cases cannot be rebuilt as they were.
  """
  run = RunDir(run_dir)
  if not run.path.is_dir():
    raise UserError(f"--run {run.path}: no such directory")
  if not run.exists():
    raise UserError(f"--run {run.path} is not a sweep run directory ({results_lib.CONFIG_JSON} is missing); "
                    "make one with python -m mjx_grasp.sweep --out DIR")
  record = run.read_config()
  cases_info = record.get("cases") or {}
  source = str(cases_info.get("source", ""))
  spec = study_plan.SweepSpec.from_record(record)
  try:
    cases, info = study_plan.load_test_cases(spec)
  except (OSError, ValueError) as e:
    raise UserError(f"cannot rebuild the test cases of {run.path}: {e}") from e
  if cases_info.get("sha256") and info["sha256"] != cases_info["sha256"]:
    raise UserError(f"the test cases of {run.path} ({source}) differ from the ones it was tested on (sha256 "
                    "mismatch); the case file changed since the run")
  cases = jax.tree_util.tree_map(np.asarray, cases)
  results = results_lib.read_csv(run.test_results_path)[1] if run.test_results_path.is_file() else []
  return RunInfo(run=run, record=record, spec=spec, cases=cases, results=results,
                 cache=study_programs.ProgramCache() if cache is None else cache)


def resolve_model(info: RunInfo, config: str, seed: int) -> tuple[str, int]:
  """Canonical (config, seed) of a model of the run.

  Raises:
    UserError: the configuration or the seed is not in the run (the message lists the run's).
  """
  name = info.spec.study.aliases.get(config.strip(), config.strip())
  if name not in info.configs:
    raise UserError(f"--config: unknown configuration {config!r} for this run; choose from {info.configs}")
  if seed not in info.seeds:
    raise UserError(f"--seed: unknown seed {seed} for this run; choose from {info.seeds}")
  return name, seed


def select_episodes(info: RunInfo, config: str, seed: int, letters: Sequence[str], objects: Sequence[str],
                    per_case: int = 1) -> list[EpisodeSpec]:
  """Test episodes of model (config, seed) whose case letter is in ``letters`` and object in ``objects``.

  Args:
    per_case: episodes kept per (object type, letter): the first objects of that type in test-set order.

  Raises:
    UserError: unknown config or seed, or no test case of the run matches.
  """
  config, seed = resolve_model(info, config, seed)
  types = np.asarray(info.cases.object_type)
  letters_of = np.asarray(info.cases.wrist_case)
  ids = np.asarray(info.cases.case_id)
  out: list[EpisodeSpec] = []
  for obj in objects:
    for letter in letters:
      rows = np.nonzero((types == OBJECT_TYPES.index(obj)) & (letters_of == WRIST_CASES.index(letter)))[0]
      for i in rows[:per_case]:
        out.append(EpisodeSpec(config=config, seed=seed, index=int(i), case_id=int(ids[i]), object_type=obj,
                               wrist_case=letter, recorded=info.recorded(config, seed, int(ids[i]))))
  if not out:
    have = sorted({f"{OBJECT_TYPES[t]} {WRIST_CASES[w]}" for t, w in zip(types, letters_of) if 0 <= w < 8})
    raise UserError(f"no test case of this run is a {'/'.join(objects)} with wrist-error case "
                    f"{','.join(letters)}; the run's test set has: {', '.join(have)}")
  return out
