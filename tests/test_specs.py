"""The paper's study as data (experiments/paper.toml): read once, checked, and the one source of the sweep's
configurations and experiments and of the statistics' tests and paper numbers."""

from __future__ import annotations

import importlib.resources
import re
import tomllib
from pathlib import Path

import pytest

from mjx_grasp import specs, stats
from mjx_grasp.study import plan

ROOT = Path(__file__).resolve().parents[1]


def test_the_installed_spec_is_the_checkouts_file():
  installed = importlib.resources.files("mjx_grasp.experiments").joinpath("paper.toml").read_text()
  assert installed == (ROOT / "experiments" / "paper.toml").read_text() == specs.paper_spec_text()


def test_a_source_checkout_without_install_reads_the_file(monkeypatch):
  def missing(name):
    raise ModuleNotFoundError(name)

  monkeypatch.setattr(importlib.resources, "files", missing)
  assert specs.paper_spec_text() == (ROOT / "experiments" / "paper.toml").read_text()


def test_every_package_is_installed():
  # A wheel holds only the packages that pyproject.toml lists: every folder of mjx_grasp with an __init__.py, and the
  # top-level experiments/ mapped into the package.
  cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
  found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "mjx_grasp").rglob("__init__.py")}
  assert found | {"mjx_grasp.experiments"} == set(cfg["packages"])
  assert cfg["package-dir"] == {"mjx_grasp.experiments": "experiments"}
  assert "*.toml" in cfg["package-data"]["mjx_grasp.experiments"]


def test_the_sweep_and_the_statistics_read_the_spec():
  study = specs.PAPER_STUDY
  assert list(study.experiments) == ["rewards", "sensing"]
  assert plan.CONFIGS == {
      "eps_delta": ("eps_delta", "full"), "eps": ("eps", "full"), "delta": ("delta", "full"),
      "beta": ("beta", "full"), "normal": ("eps_delta", "normal"), "binary": ("eps_delta", "binary"),
      "none": ("eps_delta", "none")}
  assert plan.EXPERIMENT_CONFIGS["all"] == ("eps_delta", "eps", "delta", "beta", "normal", "binary", "none")
  assert plan.PAPER_EXPERIMENTS == ("rewards", "sensing") and plan.ALIASES == {"full": "eps_delta"}
  for name, e in study.experiments.items():
    assert plan.EXPERIMENT_CONFIGS[name] == e.configs and plan.STATS_EXPERIMENT[name] == e.stats_key
    assert stats.EXPERIMENTS[e.stats_key] == dict(e.labels)
    assert stats.PAPER_TESTS[e.stats_key] == e.tests and stats.PAPER_DIFFERENCES[e.stats_key] == e.differences
  assert stats.SENSING_EXPERIMENT["full"] == "eps_delta"
  assert stats.PAPER["n_seeds"] == 40 and stats.PAPER["n_test_cases"] == 240


_GOOD = """
[configurations]
a = { reward = "eps_delta", sensing = "full" }
b = { reward = "beta", sensing = "full" }
[experiments.x]
stats_key = "x"
configs = ["a", "b"]
labels = { A = "a", B = "b" }
tests = [["A", "B"]]
differences = [["A", "B"]]
[paper.hold_success.A]
all = 50.0
"""


def test_a_small_spec_parses():
  study = specs.parse(_GOOD)
  assert study.all_configs() == ("a", "b")
  assert study.experiments["x"].tests == (("A", "B"),)
  assert study.paper["hold_success"]["A"] == {"all": 50.0, "box": None, "cylinder": None, "sphere": None}
  assert study.paper["hold_success"]["B"]["all"] is None
  extra = '\n[paper.pvalues]\n"A>B" = 0.01\n[paper.differences]\n"A-B" = 3.0\n'
  assert specs.parse(_GOOD + extra).paper["pvalues"] == {"A>B": 0.01}  # a reference of a test the study runs


@pytest.mark.parametrize("change, field", [
    (('configs = ["a", "b"]', 'configs = ["a", "c"]'), "experiments.x.configs"),
    (('labels = { A = "a", B = "b" }', 'labels = { A = "a" }'), "experiments.x.labels"),
    (('tests = [["A", "B"]]', 'tests = [["A", "C"]]'), "experiments.x.tests"),
    (('differences = [["A", "B"]]', 'differences = "A-B"'), "experiments.x.differences"),
    (('sensing = "full" }\n[exp', 'sense = "full" }\n[exp'), "configurations.b"),
    (('stats_key = "x"\n', ''), "experiments.x lacks"),
    (("[paper.hold_success.A]", "[paper.hold_success.Z]"), "paper.hold_success.Z"),
    (("[experiments.x]", "[experiments.all]"), "'all'"),
    (("[experiments.x]", "[experiments.x"), "not valid TOML"),
    (("all = 50.0", "all = 50.0\n[paper.pvalues]\n\"B>A\" = 0.01"), "paper.pvalues.B>A is not one of"),
    (("all = 50.0", "all = 50.0\n[paper.differences]\n\"A-C\" = 3.0"), "paper.differences.A-C is not one of"),
])
def test_a_bad_spec_is_refused_naming_the_field(change, field):
  old, new = change
  assert old in _GOOD
  with pytest.raises(ValueError, match=field.replace(".", r"\.").replace("[", r"\[")):
    specs.parse(_GOOD.replace(old, new, 1), "my.toml")


@pytest.mark.parametrize("study", [specs.PAPER_STUDY, specs.parse(_GOOD, "good.toml")], ids=["paper", "small"])
def test_the_tables_of_a_study_round_trip_through_json(study):
  import json

  data = json.loads(json.dumps(study.to_data(), allow_nan=False))
  back = specs.from_data(data, "the record")
  assert back == study and hash(back) == hash(study) and back.source == "the record"
  assert back.paper == study.paper and back.experiments == study.experiments
  assert "null" not in json.dumps(data)  # numbers a file does not give are left out, as in the file


def test_equal_studies_are_those_of_equal_content():
  a, b = specs.parse(_GOOD, "a.toml"), specs.parse(_GOOD, "b.toml")
  assert a == b and a.source != b.source
  assert specs.parse(_GOOD.replace("all = 50.0", "all = 51.0")) != a


def test_the_papers_frameworks_are_the_librarys():
  assert plan.check_study(specs.PAPER_STUDY) is specs.PAPER_STUDY
  with pytest.raises(plan.UserError, match=r"my\.toml: configurations\.a\.sensing is 'skin'; the sensing frameworks "
                                           r"are full, normal, binary, none"):
    plan.check_study(specs.parse(_GOOD.replace('sensing = "full"', 'sensing = "skin"', 1), "my.toml"))


@pytest.mark.parametrize("change, field", [
    (("[configurations]\n", "configurations = 3\n[x]\n"), "configurations must be a table"),
    (("[paper.hold_success.A]\nall = 50.0", '[paper.pvalues]\n"A>B" = "small"'), "paper.pvalues.A>B must be a number"),
    (('configs = ["a", "b"]', 'configs = "a"'), "experiments.x.configs must be a list"),
    (('labels = { A = "a", B = "b" }', 'labels = "A"'), "experiments.x.labels must be a table"),
])
def test_a_spec_of_wrong_types_is_refused_naming_the_field(change, field):
  old, new = change
  assert old in _GOOD
  with pytest.raises(ValueError, match=re.escape(field)):
    specs.parse(_GOOD.replace(old, new, 1), "my.toml")
