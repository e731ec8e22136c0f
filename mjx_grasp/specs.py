"""Experiment specs: a study as data, read and checked once; the paper's is ``experiments/paper.toml``.

A spec file names configurations (a reward framework and a sensing framework each), experiments over them (their
configurations in run order, the key of their statistics, the labels of the configurations, the one-sided paired
t-tests and the point differences to compute) and, optionally, reference numbers to compare with (``[paper]``).
:data:`PAPER_STUDY` is the paper's and the default of every consumer; a sweep of another study
(``python -m mjx_grasp.sweep --experiment FILE.toml``) carries its :class:`Study` in its spec
(``study.plan.SweepSpec``) and records it in the run directory (:meth:`Study.to_data`, :func:`from_data`). This
module imports no jax and nothing of the package.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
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

  Two studies of the same content are equal whatever file they came from (``source`` is not compared).

  Attributes:
    configurations: name -> (reward framework, sensing framework).
    aliases: other name -> configuration name.
    experiments: name -> :class:`Experiment`, in file order.
    paper: the reference numbers in the layout of :data:`mjx_grasp.stats.PAPER` (every label of every experiment
      under ``hold_success`` with every key of :data:`HOLD_KEYS`, None where the file gives none; the scalars of
      the protocol, None where the file gives none).
    source: the file it was read from.
  """

  configurations: Mapping[str, tuple[str, str]]
  aliases: Mapping[str, str]
  experiments: Mapping[str, Experiment]
  paper: Mapping[str, Any]
  source: str = dataclasses.field(default="<data>", compare=False)

  def __hash__(self) -> int:
    return hash(json.dumps(self.to_data(), sort_keys=True))

  def all_configs(self) -> tuple[str, ...]:
    """The union of the experiments' configurations, in order of first appearance."""
    out: list[str] = []
    for e in self.experiments.values():
      out.extend(c for c in e.configs if c not in out)
    return tuple(out)

  def to_data(self) -> dict[str, Any]:
    """The study as the tables of a spec file (JSON-ready; numbers the file does not give are left out), such that
    ``from_data(study.to_data()) == study``."""
    paper: dict[str, Any] = {k: self.paper[k] for k in _PAPER_SCALARS if self.paper.get(k) is not None}
    hold = {lab: {k: v for k, v in per.items() if v is not None}
            for lab, per in (self.paper.get("hold_success") or {}).items()}
    if any(hold.values()):
      paper["hold_success"] = {lab: per for lab, per in hold.items() if per}
    for key in ("differences", "pvalues"):
      if self.paper.get(key):
        paper[key] = dict(self.paper[key])
    data: dict[str, Any] = {
        "configurations": {n: {"reward": r, "sensing": s} for n, (r, s) in self.configurations.items()},
        "aliases": dict(self.aliases),
        "experiments": {n: {"stats_key": e.stats_key, "configs": list(e.configs), "labels": dict(e.labels),
                            "tests": [list(t) for t in e.tests], "differences": [list(d) for d in e.differences]}
                        for n, e in self.experiments.items()},
    }
    if paper:
      data["paper"] = paper
    return data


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


def _table(value: Any, where: str) -> Mapping[str, Any]:
  """``value`` if it is a table (absent: an empty one), else a ValueError naming ``where``."""
  if value is None:
    return {}
  if not isinstance(value, Mapping):
    raise ValueError(f"{where} must be a table, got {value!r}")
  return value


def _configurations(data: Mapping[str, Any], source: str) -> dict[str, tuple[str, str]]:
  configurations = {}
  for name, entry in _table(data.get("configurations"), f"{source}: configurations").items():
    if not isinstance(entry, Mapping) or set(entry) != {"reward", "sensing"}:
      raise ValueError(f"{source}: configurations.{name} must be {{ reward = ..., sensing = ... }}, got {entry!r}")
    configurations[str(name)] = (str(entry["reward"]), str(entry["sensing"]))
  if not configurations:
    raise ValueError(f"{source}: [configurations] is empty")
  return configurations


def _experiment(name: str, e: Any, configurations: Mapping[str, tuple[str, str]], source: str) -> Experiment:
  where = f"{source}: experiments.{name}"
  e = _table(e, where)
  missing = {"stats_key", "configs", "labels", "tests", "differences"} - set(e)
  if missing:
    raise ValueError(f"{where} lacks {sorted(missing)}")
  if not isinstance(e["configs"], list):
    raise ValueError(f"{where}.configs must be a list of configuration names, got {e['configs']!r}")
  configs = tuple(e["configs"])
  bad = [c for c in configs if c not in configurations]
  if bad or not configs:
    raise ValueError(f"{where}.configs: {bad or configs!r} not among the configurations {list(configurations)}")
  labels = {str(k): str(v) for k, v in _table(e["labels"], f"{where}.labels").items()}
  if sorted(labels.values()) != sorted(configs):
    raise ValueError(f"{where}.labels must give each of its configs {list(configs)} one label, got {labels}")
  return Experiment(name=name, stats_key=str(e["stats_key"]), configs=configs, labels=labels,
                    tests=_pairs(e["tests"], f"{where}.tests", labels),
                    differences=_pairs(e["differences"], f"{where}.differences", labels))


def _paper(raw: Mapping[str, Any], experiments: Mapping[str, Experiment], source: str) -> dict[str, Any]:
  paper: dict[str, Any] = {k: raw.get(k) for k in _PAPER_SCALARS}
  every_label = [lab for e in experiments.values() for lab in e.labels]
  hold = _table(raw.get("hold_success"), f"{source}: paper.hold_success")
  for lab, entry in hold.items():
    if lab not in every_label or not isinstance(entry, Mapping) or set(entry) - set(HOLD_KEYS):
      got = sorted(entry) if isinstance(entry, Mapping) else entry
      raise ValueError(f"{source}: paper.hold_success.{lab} must be a label of an experiment {every_label} with keys "
                       f"from {list(HOLD_KEYS)}, got {got!r}")
  paper["hold_success"] = {lab: {k: hold.get(lab, {}).get(k) for k in HOLD_KEYS} for lab in dict.fromkeys(
      [*every_label, *hold])}
  # A reference number must name something the study computes: "a-b" one of its differences, "a>b" one of its tests.
  named = {"differences": [f"{a}-{b}" for e in experiments.values() for a, b in e.differences],
           "pvalues": [f"{a}>{b}" for e in experiments.values() for a, b in e.tests]}
  for key in ("differences", "pvalues"):
    paper[key] = {}
    for k, v in _table(raw.get(key), f"{source}: paper.{key}").items():
      if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{source}: paper.{key}.{k} must be a number, got {v!r}")
      if str(k) not in named[key]:
        raise ValueError(f"{source}: paper.{key}.{k} is not one of the experiments' "
                         f"{'differences' if key == 'differences' else 't-tests'}: {named[key]}")
      paper[key][str(k)] = float(v)
  return paper


def from_data(data: Mapping[str, Any], source: str = "<data>") -> Study:
  """A :class:`Study` from the tables of a spec file (parsed TOML, or :meth:`Study.to_data`'s JSON round trip).

  Raises:
    ValueError: anything malformed, naming the field.
  """
  configurations = _configurations(data, source)
  aliases = {str(k): str(v) for k, v in _table(data.get("aliases"), f"{source}: aliases").items()}
  for k, v in aliases.items():
    if v not in configurations:
      raise ValueError(f"{source}: aliases.{k} names {v!r}, not one of the configurations {list(configurations)}")
  experiments = {str(name): _experiment(str(name), e, configurations, source)
                 for name, e in _table(data.get("experiments"), f"{source}: experiments").items()}
  if not experiments:
    raise ValueError(f"{source}: [experiments] is empty")
  if "all" in experiments:
    raise ValueError(f"{source}: 'all' names the union of the experiments and cannot be an experiment")
  keys = [e.stats_key for e in experiments.values()]
  if len(set(keys)) != len(keys):
    raise ValueError(f"{source}: the experiments' stats_key values must differ, got {keys}")
  paper = _paper(_table(data.get("paper"), f"{source}: paper"), experiments, source)
  return Study(configurations=configurations, aliases=aliases, experiments=experiments, paper=paper, source=source)


def parse(text: str, source: str = "<text>") -> Study:
  """A :class:`Study` from spec text. Raises ValueError naming the field of anything malformed."""
  try:
    data = tomllib.loads(text)
  except tomllib.TOMLDecodeError as e:
    raise ValueError(f"{source}: not valid TOML: {e}") from None
  return from_data(data, source)


def load(path: str | Path | None = None) -> Study:
  """The study of spec file ``path`` (None: the paper's)."""
  if path is None:
    return parse(paper_spec_text(), "experiments/paper.toml")
  return parse(Path(path).read_text(), str(path))


#: The paper's study.
PAPER_STUDY: Study = load()
