"""A study of one's own: a spec file given to ``--experiment`` decides the run's configurations, its statistics and
its report, and the run directory keeps it (no training, no env compile here)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from mjx_grasp import report, results, specs, stats, sweep
from mjx_grasp.study import analysis, plan

import study_specs  # tests/ is on sys.path (conftest)

ROOT = Path(__file__).resolve().parents[1]

SPEC = study_specs.TWO_CONFIGS
P_HOLD = {"touch": 0.8, "blind": 0.3}
SEEDS = (0, 1, 2)
OBJECTS = ("box", "cylinder", "sphere")


@pytest.fixture()
def spec_file(tmp_path):
  path = tmp_path / "my_study.toml"
  path.write_text(SPEC)
  return path


def _args(*argv: str):
  return sweep.build_parser().parse_args([*argv, "--physics", "cpu"])


def _results(configs=tuple(P_HOLD), seed: int = 0) -> dict[str, np.ndarray]:
  """A synthetic test-results table: configs x 3 seeds x 48 cases."""
  rng = np.random.default_rng(seed)
  cols: dict[str, list] = {c: [] for c in stats.TEST_READ_COLUMNS}
  for cfg in configs:
    for s in SEEDS:
      for i in range(48):
        hold = int(rng.random() < P_HOLD[cfg])
        row = {"config": cfg, "reward": "eps_delta", "sensing": "full", "seed": s, "case_id": i,
               "object_type": OBJECTS[i // 16], "wrist_case": "ABCDEFGH"[i % 8], "lift_success": hold,
               "hold_success": hold, "episode_length": 27, "nonfinite": 0, "knocked_retries": 0,
               "final_epsilon_f": 0.1, "final_epsilon_tau": 0.1, "final_delta": 0.1}
        for k, v in row.items():
          cols[k].append(v)
  return {k: np.asarray(v) for k, v in cols.items()}


def _episodes(configs=tuple(P_HOLD), seed: int = 0) -> dict[str, np.ndarray]:
  rng = np.random.default_rng(seed)
  cols: dict[str, list] = {c: [] for c in stats.TRAIN_READ_COLUMNS}
  for cfg in configs:
    for s in SEEDS:
      for e in range(40):
        hold = int(rng.random() < P_HOLD[cfg])
        row = {"config": cfg, "seed": s, "episode": e, "env_step": 10 * e, "object_type": OBJECTS[e % 3],
               "lift_success": hold, "hold_success": hold, "return": 1.0, "nonfinite": 0}
        for k, v in row.items():
          cols[k].append(v)
  return {k: np.asarray(v) for k, v in cols.items()}


# -- the command line ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", ["", ":grip", ":all"])
def test_a_spec_file_gives_the_plan_its_configurations_and_study(spec_file, suffix):
  spec = sweep.spec_from_args(_args("--experiment", f"{spec_file}{suffix}"))
  assert spec.configs == ("touch", "blind") and spec.experiments == ("grip",)
  assert spec.study == specs.load(spec_file) and spec.study != specs.PAPER_STUDY
  assert spec.study.source == str(spec_file)
  assert analysis.experiments_of(spec) == {"grip_stats": {"sensed": "touch", "unsensed": "blind"}}


def test_the_spec_file_wins_over_the_presets_configurations(spec_file):
  assert plan.PRESETS["smoke"].configs == ("eps_delta", "beta")
  spec = sweep.spec_from_args(_args("--preset", "smoke", "--experiment", str(spec_file)))
  assert spec.configs == ("touch", "blind") and spec.preset == "smoke" and len(spec.seeds) == 2


def test_configs_pick_configurations_of_the_study_in_use(spec_file):
  spec = sweep.spec_from_args(_args("--experiment", str(spec_file), "--configs", "blind,t"))
  assert spec.configs == ("blind", "touch") and spec.experiments == ("grip",)
  with pytest.raises(sweep.UserError, match=r"unknown configuration 'eps_delta'; choose from \['touch', 'blind', 't'\]"):
    sweep.spec_from_args(_args("--experiment", str(spec_file), "--configs", "eps_delta"))
  # The paper's configurations and preset stay as they were.
  paper = sweep.spec_from_args(_args("--preset", "smoke", "--configs", "full,none"))
  assert paper.configs == ("eps_delta", "none") and paper.study is specs.PAPER_STUDY
  assert paper.experiments == ("rewards", "sensing")
  smoke = sweep.spec_from_args(_args("--preset", "smoke"))
  assert smoke.configs == ("eps_delta", "beta") and smoke.study is specs.PAPER_STUDY


def test_the_papers_experiment_names_are_unchanged():
  spec = sweep.spec_from_args(_args("--experiment", "sensing"))
  assert spec.configs == ("eps_delta", "normal", "binary", "none") and spec.experiments == ("sensing",)
  assert spec.study is specs.PAPER_STUDY
  assert sweep.SweepSpec(configs=("eps_delta",), seeds=(0,)).experiments == ("rewards", "sensing")


@pytest.mark.parametrize("text, expected", [
    ("rewards", (None, "rewards")), ("a/b.toml", ("a/b.toml", "all")), ("a/b.toml:grip", ("a/b.toml", "grip")),
    ("a/b.toml:", ("a/b.toml", "all")), ("C:/x/b.toml", ("C:/x/b.toml", "all")),
    ("C:/x/b.toml:grip", ("C:/x/b.toml", "grip")), ("b.tomlx", (None, "b.tomlx")),
])
def test_split_experiment(text, expected):
  assert sweep.split_experiment(text) == expected


def test_help_names_the_spec_file_syntax():
  text = sweep.build_parser().format_help()
  assert "FILE.toml:NAME" in text and "Your own study: a spec file" in text


def test_a_sweep_spec_refuses_what_its_study_lacks(spec_file):
  study = specs.load(spec_file)
  with pytest.raises(sweep.UserError, match=r"unknown experiment\(s\) \['rewards'\].*\['grip'\]"):
    sweep.SweepSpec(configs=("touch",), seeds=(0,), experiments=("rewards",), study=study)
  with pytest.raises(sweep.UserError, match="unknown configuration 'eps_delta'"):
    sweep.SweepSpec(configs=("eps_delta",), seeds=(0,), study=study)
  bad = specs.parse(SPEC.replace('"beta"', '"gamma"'), "bad.toml")
  with pytest.raises(sweep.UserError, match=r"configurations\.blind\.reward is 'gamma'"):
    sweep.SweepSpec(configs=("touch",), seeds=(0,), study=bad)


# -- statistics, analysis and report -------------------------------------------------------------------------------


def test_stats_compute_exactly_the_studys_test_and_difference(spec_file):
  study = specs.load(spec_file)
  table = _results()
  out = stats.summarize(table, study=study)
  assert set(out["experiments"]) == {"grip_stats"}
  exp = out["experiments"]["grip_stats"]
  assert exp["configs"] == {"sensed": "touch", "unsensed": "blind"} and exp["missing"] == []
  assert set(exp["tests"]) == {"sensed>unsensed"} and set(exp["differences"]) == {"sensed-unsensed"}
  t = stats.paired_ttest(table, "touch", "blind")
  assert exp["tests"]["sensed>unsensed"]["pvalue"] == pytest.approx(t["pvalue"]) and t["pvalue"] < 1e-6
  d = stats.rate_difference(table, "touch", "blind")
  assert exp["differences"]["sensed-unsensed"]["diff"] == pytest.approx(d["diff"]) and d["diff"] > 0.3
  # The study has no reference numbers: nothing to compare with.
  assert study.paper["hold_success"]["sensed"] == {k: None for k in specs.HOLD_KEYS}
  assert study.paper["differences"] == {} and study.paper["pvalues"] == {} and study.paper["n_seeds"] is None
  # The paper's defaults over the same table find none of its configurations.
  paper = stats.summarize(table)
  assert set(paper["experiments"]) == {"reward", "sensing"} and paper["experiments"]["reward"]["tests"] == {}


def test_report_without_reference_numbers_has_no_paper_column(spec_file, tmp_path):
  study = specs.load(spec_file)
  summary = stats.summarize(_results(), study=study)
  info = {"n_seeds": 3, "total_env_steps": 64}
  text = report.write_report(tmp_path, summary, None, info, study=study).read_text()
  assert "paper" not in text.lower(), [line for line in text.splitlines() if "paper" in line.lower()]
  assert "## Results\n" in text and "### Grip_stats experiment" in text
  assert "| Framework | Config | Seeds | All | box | cylinder | sphere |" in text
  assert "| Difference | This run |\n" in text and "| sensed − unsensed |" in text
  assert "| Test | Pairs | t | Mean diff [pts] | p (run) | p < 0.01 |\n" in text and "μ(sensed) > μ(unsensed)" in text
  assert report.protocol_gaps(summary, info, study=study) == []
  # The same results under the paper's study keep every reference column and the protocol note.
  paper = report.write_report(tmp_path / "paper", stats.summarize(_results(("touch",))), None, info).read_text()
  assert "## Results beside the paper" in paper and "Not the paper's protocol" in paper


def test_report_shows_only_the_reference_numbers_a_study_gives(spec_file, tmp_path):
  text = SPEC + '\n[paper]\nn_seeds = 5\n[paper.pvalues]\n"sensed>unsensed" = 0.004\n'
  study = specs.parse(text, "ref.toml")
  summary = stats.summarize(_results(), study=study)
  out = report.write_report(tmp_path, summary, None, {"total_env_steps": 64}, study=study).read_text()
  assert "| p (paper) |" in out and "| 0.004 |" in out and "Paper: " not in out
  assert "| Difference | This run |\n" in out  # no difference given: no column
  assert "All (paper)" not in out and "All (run)" not in out
  assert "Not the paper's protocol" in out and "3 seed(s) per configuration (the paper: 5)" in out
  assert "env steps per model" not in out and "matches the paper's protocol" not in out


def test_analysis_of_a_run_uses_its_study(spec_file, tmp_path):
  spec = sweep.spec_from_args(_args("--experiment", str(spec_file), "--seeds", "3"))
  run = results.RunDir(tmp_path / "run")
  run.path.mkdir()
  table, episodes = _results(), _episodes()
  results.write_columns(run.test_results_path, table, list(table))
  results.write_columns(run.train_episodes_path, episodes, list(episodes))
  said = []
  summary = analysis.write_analysis(run, spec, {"n_seeds": 3}, said.append)
  on_disk = json.loads(run.stats_path.read_text())
  assert set(on_disk["experiments"]) == set(summary["experiments"]) == {"grip_stats"}
  assert set(on_disk["experiments"]["grip_stats"]["tests"]) == {"sensed>unsensed"}
  text = run.report_path.read_text()
  assert "Results beside the paper" not in text and "| sensed − unsensed |" in text and "(paper)" not in text
  assert said and "stats.json" in said[-1]


# -- the run directory keeps the study ------------------------------------------------------------------------------


def _record(spec: sweep.SweepSpec) -> dict:
  cfgs = {n: sweep.build_config(n, spec.overrides, spec.study) for n in spec.configs}
  groups = sweep.make_groups(cfgs, spec.seeds, spec.shared_sensing)
  cases_info = {"source": "the authors' 240 cases", "set": "authors", "n_cases": 6, "objects_per_type": None,
                "num_cases": 6}
  return json.loads(json.dumps(sweep.run_config(spec, cfgs, groups, cases_info)))


def test_the_record_round_trip_keeps_the_study(spec_file):
  spec = sweep.spec_from_args(_args("--experiment", f"{spec_file}:grip", "--preset", "smoke", "--test-cases", "6"))
  record = _record(spec)
  assert {g["sensing"][0] for g in record["groups"].values()} <= {"binary", "none"}
  assert record["config"]["blind"]["env"]["reward"]["framework"] == "beta"
  spec_file.unlink()  # the record alone reproduces the run
  back = sweep.SweepSpec.from_record(record)
  assert back == spec and back.study == spec.study and back.experiments == ("grip",)
  assert back.study.experiments["grip"].tests == (("sensed", "unsensed"),) and back.study.aliases == {"t": "touch"}
  assert analysis.experiments_of(back) == analysis.experiments_of(spec)
  # A record written before runs recorded their study ran the paper's.
  paper = sweep.spec_from_args(_args("--preset", "smoke", "--test-cases", "6"))
  old = {k: v for k, v in _record(paper).items() if k != "study"}
  assert sweep.SweepSpec.from_record(old) == paper and sweep.SweepSpec.from_record(old).study is specs.PAPER_STUDY


def test_a_run_recorded_without_a_study_resumes_as_the_papers(tmp_path):
  paper = sweep.spec_from_args(_args("--preset", "smoke", "--test-cases", "6"))
  record = _record(paper)
  run = results.RunDir(tmp_path / "run")
  run.path.mkdir()
  run.write_config({k: v for k, v in record.items() if k != "study"})
  with pytest.raises(results.RunMismatchError, match="study"):
    run.check_compatible(record)
  run.check_compatible(record, sweep.record_defaults())


def test_another_study_is_refused_on_resume_naming_the_field(spec_file, tmp_path):
  spec = sweep.spec_from_args(_args("--experiment", str(spec_file), "--preset", "smoke", "--test-cases", "6"))
  run = results.RunDir(tmp_path / "run")
  run.path.mkdir()
  run.write_config(_record(spec))
  spec_file.write_text(SPEC.replace('differences = [["sensed", "unsensed"]]', "differences = []"))
  changed = sweep.spec_from_args(_args("--experiment", str(spec_file), "--preset", "smoke", "--test-cases", "6"))
  with pytest.raises(results.RunMismatchError, match=r"study\.experiments\.grip\.differences"):
    run.check_compatible(_record(changed), sweep.record_defaults())


@pytest.fixture()
def seen_specs(monkeypatch):
  """Stand in for the training: record the spec each sweep would run and return its run directory."""
  from mjx_grasp.study import run as study_run

  seen = []

  def record_spec(run, spec, *args, **kwargs):
    seen.append(spec)
    return run

  monkeypatch.setattr(study_run, "_sweep_groups", record_spec)
  return seen


SMOKE = ["--preset", "smoke", "--seeds", "1", "--steps", "1", "--test-cases", "3", "--no-render", "--physics", "cpu"]


def test_resume_and_models_from_take_the_recorded_study_when_the_file_is_gone(spec_file, tmp_path, seen_specs,
                                                                               capsys):
  first = tmp_path / "first"
  argv = [*SMOKE, "--experiment", f"{spec_file}:grip"]
  assert sweep.main([*argv, "--out", str(first)]) == 0
  assert json.loads((first / "config.json").read_text())["study"] == specs.load(spec_file).to_data()
  study = seen_specs[0].study
  spec_file.unlink()
  assert sweep.main([*argv, "--out", str(first), "--resume"]) == 0
  assert seen_specs[1] == seen_specs[0] and seen_specs[1].study == study
  assert "the study recorded in the run is used" in capsys.readouterr().out
  # --models-from a finished run of that study, on other test cases.
  run = results.RunDir(first)
  for group in json.loads(run.config_path.read_text())["groups"]:
    run.checkpoint_path(group, 1).mkdir(parents=True)
    run.episodes_path(group, 1).parent.mkdir(parents=True, exist_ok=True)
    run.episodes_path(group, 1).write_text("config\n")
  run.mark_finished()
  second = tmp_path / "second"
  assert sweep.main([*argv, "--cases", "generated", "--out", str(second), "--models-from", str(first)]) == 0
  assert seen_specs[2].study == study and seen_specs[2].configs == ("touch", "blind")
  # Without a run that records it, a missing file is an error.
  assert sweep.main([*argv, "--out", str(tmp_path / "third")]) == 2
  assert "no such file" in capsys.readouterr().err


def test_render_reads_the_study_of_the_run(spec_file, tmp_path, seen_specs):
  from mjx_grasp.render import runs

  out = tmp_path / "run"
  assert sweep.main([*SMOKE, "--experiment", str(spec_file), "--out", str(out)]) == 0
  spec_file.unlink()
  info = runs.open_run(out)
  assert info.spec.study == seen_specs[0].study and info.spec == seen_specs[0]
  assert runs.resolve_model(info, "t", 0) == ("touch", 0)
  with pytest.raises(sweep.UserError, match="unknown configuration 'eps_delta'"):
    runs.resolve_model(info, "eps_delta", 0)


# -- the docs' example ----------------------------------------------------------------------------------------------


def test_the_usage_docs_example_is_a_valid_spec(tmp_path):
  text = (ROOT / "docs" / "usage.md").read_text()
  section = text[text.index("## Your own study: a spec file"):]
  example = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
  path = tmp_path / "my_study.toml"
  path.write_text(example)
  study = sweep.load_study(path)
  assert len(study.configurations) >= 2 and study.experiments
  name = next(iter(study.experiments))
  assert f"--experiment my_study.toml:{name}" in section
  spec = sweep.spec_from_args(_args("--experiment", f"{path}:{name}"))
  assert spec.configs == study.experiments[name].configs
