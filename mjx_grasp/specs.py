"""Experiment specs: the paper's study as data (``experiments/paper.toml``), read and checked once.

A spec file names configurations (a reward framework and a sensing framework each), experiments over them (their
configurations in run order, the key of their statistics, the labels the paper gives the configurations, the
one-sided paired t-tests and the point differences to compute) and the paper's numbers. :data:`PAPER_STUDY` is the
paper's; ``study.plan`` (the sweep's configurations and experiments) and ``stats`` (the tests and the paper's
numbers) take their tables from it, so each fact has one place. This module imports no jax.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: Object types of the paper's per-type hold success, and the overall key.
HOLD_KEYS = ("all", "box", "cylinder", "sphere")
_PAPER_SCALARS = ("source", "n_seeds", "total_env_steps", "n_test_cases", "hours_per_model", "cpus_per_model")


@dataclasses.dataclass(frozen=True)
class Experiment:
  """One experiment of a study.

  Attributes:
    name: its name on the command line (``--experiment``).
    stats_key: the key of its statistics in stats.json.
    configs: configuration names in run order.
    labels: label -> configuration (the paper's names for the experiment's arms).
    tests: (a, b) label pairs of the one-sided paired t-tests "a > b".
    differences: (a, b) label pairs of the point differences "a - b" of overall hold success.
  """

  name: str
  stats_key: str
  configs: tuple[str, ...]
  labels: Mapping[str, str]
  tests: tuple[tuple[str, str], ...]
  differences: tuple[tuple[str, str], ...]


@dataclasses.dataclass(frozen=True)
class Study:
  """A spec file, checked.

  Attributes:
    configurations: name -> (reward framework, sensing framework).
    aliases: other name -> configuration name.
    experiments: name -> :class:`Experiment`, in file order.
    paper: the reference numbers in the layout of :data:`mjx_grasp.stats.PAPER` (every label of every experiment
      under ``hold_success`` with every key of :data:`HOLD_KEYS`, None where the file gives none).
    source: the file it was read from.
  """

  configurations: Mapping[str, tuple[str, str]]
  aliases: Mapping[str, str]
  experiments: Mapping[str, Experiment]
  paper: Mapping[str, Any]
  source: str

  def all_configs(self) -> tuple[str, ...]:
    """The union of the experiments' configurations, in order of first appearance."""
    out: list[str] = []
    for e in self.experiments.values():
      out.extend(c for c in e.configs if c not in out)
    return tuple(out)


def paper_spec_text() -> str:
  """The text of the paper's spec: package data of ``mjx_grasp.experiments`` when installed, else the source
  checkout's ``experiments/paper.toml`` (a checkout on ``PYTHONPATH`` without an install)."""
  try:
    return importlib.resources.files("mjx_grasp.experiments").joinpath("paper.toml").read_text()
  except (ModuleNotFoundError, FileNotFoundError):
    return (Path(__file__).resolve().parents[1] / "experiments" / "paper.toml").read_text()


def _pairs(value: Any, where: str, labels: Mapping[str, str]) -> tuple[tuple[str, str], ...]:
  if not isinstance(value, list) or not all(isinstance(p, list) and len(p) == 2 for p in value):
    raise ValueError(f"{where} must be a list of [a, b] label pairs, got {value!r}")
  for a, b in value:
    for lab in (a, b):
      if lab not in labels:
        raise ValueError(f"{where}: {lab!r} is not a label of the experiment; labels are {list(labels)}")
  return tuple((str(a), str(b)) for a, b in value)


def parse(text: str, source: str = "<text>") -> Study:
  """A :class:`Study` from spec text. Raises ValueError naming the field of anything malformed."""
  try:
    data = tomllib.loads(text)
  except tomllib.TOMLDecodeError as e:
    raise ValueError(f"{source}: not valid TOML: {e}") from None
  configurations = {}
  for name, entry in (data.get("configurations") or {}).items():
    if not isinstance(entry, dict) or set(entry) != {"reward", "sensing"}:
      raise ValueError(f"{source}: configurations.{name} must be {{ reward = ..., sensing = ... }}, got {entry!r}")
    configurations[name] = (str(entry["reward"]), str(entry["sensing"]))
  if not configurations:
    raise ValueError(f"{source}: [configurations] is empty")
  aliases = {str(k): str(v) for k, v in (data.get("aliases") or {}).items()}
  for k, v in aliases.items():
    if v not in configurations:
      raise ValueError(f"{source}: aliases.{k} names {v!r}, not one of the configurations {list(configurations)}")
  experiments = {}
  for name, e in (data.get("experiments") or {}).items():
    where = f"{source}: experiments.{name}"
    missing = {"stats_key", "configs", "labels", "tests", "differences"} - set(e)
    if missing:
      raise ValueError(f"{where} lacks {sorted(missing)}")
    configs = tuple(e["configs"])
    bad = [c for c in configs if c not in configurations]
    if bad or not configs:
      raise ValueError(f"{where}.configs: {bad or configs!r} not among the configurations {list(configurations)}")
    labels = {str(k): str(v) for k, v in e["labels"].items()}
    if sorted(labels.values()) != sorted(configs):
      raise ValueError(f"{where}.labels must give each of its configs {list(configs)} one label, got {labels}")
    experiments[name] = Experiment(name=name, stats_key=str(e["stats_key"]), configs=configs, labels=labels,
                                   tests=_pairs(e["tests"], f"{where}.tests", labels),
                                   differences=_pairs(e["differences"], f"{where}.differences", labels))
  if not experiments:
    raise ValueError(f"{source}: [experiments] is empty")
  if "all" in experiments:
    raise ValueError(f"{source}: 'all' names the union of the experiments and cannot be an experiment")
  keys = [e.stats_key for e in experiments.values()]
  if len(set(keys)) != len(keys):
    raise ValueError(f"{source}: the experiments' stats_key values must differ, got {keys}")
  raw = data.get("paper") or {}
  paper: dict[str, Any] = {k: raw.get(k) for k in _PAPER_SCALARS}
  every_label = [lab for e in experiments.values() for lab in e.labels]
  hold = raw.get("hold_success") or {}
  for lab, entry in hold.items():
    if lab not in every_label or set(entry) - set(HOLD_KEYS):
      raise ValueError(f"{source}: paper.hold_success.{lab} must be a label of an experiment {every_label} with keys "
                       f"from {list(HOLD_KEYS)}, got {sorted(entry)}")
  paper["hold_success"] = {lab: {k: hold.get(lab, {}).get(k) for k in HOLD_KEYS} for lab in dict.fromkeys(
      [*every_label, *hold])}
  paper["differences"] = {str(k): float(v) for k, v in (raw.get("differences") or {}).items()}
  paper["pvalues"] = {str(k): float(v) for k, v in (raw.get("pvalues") or {}).items()}
  return Study(configurations=configurations, aliases=aliases, experiments=experiments, paper=paper, source=source)


def load(path: str | Path | None = None) -> Study:
  """The study of spec file ``path`` (None: the paper's)."""
  if path is None:
    return parse(paper_spec_text(), "experiments/paper.toml")
  return parse(Path(path).read_text(), str(path))


#: The paper's study.
PAPER_STUDY: Study = load()
