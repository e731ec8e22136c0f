"""Every bad input of the scripted baseline's and the test cases' CLIs gets one line ``error: ...`` and exit status 2
before any work (no JAX compilation, no simulation here), and the helpers behind it: the batch planner of
``scripted.run_scripted``, the filter of mujoco-mjx's "Failed to import warp" line, and the plots of a short run.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mjx_grasp
from mjx_grasp import cases, plots, scripted, stats
from mjx_grasp.study import run as study_run

import study_specs  # tests/ is on sys.path (conftest)

ROOT = Path(__file__).resolve().parents[1]


def _one_line_error(err: str, *fragments: str) -> str:
  lines = err.strip().splitlines()
  assert len(lines) == 1, err
  assert lines[0].startswith("error: "), err
  assert "Traceback" not in err
  for fragment in fragments:
    assert fragment in lines[0], (fragment, lines[0])
  return lines[0]


def _scripted(capsys, *argv: str) -> str:
  """Run scripted.main in-process (every case here fails before the scene is built) and return its error line."""
  assert scripted.main(list(argv)) == 2
  captured = capsys.readouterr()
  assert captured.out == ""
  return captured.err


@pytest.fixture()
def files(tmp_path):
  """Bad case files and a good output path."""
  f = {"out": tmp_path / "rows.csv", "regular": tmp_path / "regular.txt", "dir": tmp_path / "a_dir"}
  f["regular"].write_text("x\n")
  f["dir"].mkdir()
  f["binary"] = tmp_path / "binary.csv"
  f["binary"].write_bytes(bytes(range(256)) * 4)
  f["utf16"] = tmp_path / "utf16.csv"
  f["utf16"].write_text(",".join(cases.CSV_COLUMNS) + "\n", encoding="utf-16")
  f["empty"] = tmp_path / "empty.csv"
  f["empty"].write_bytes(b"")
  f["latin1"] = tmp_path / "latin1.csv"
  f["latin1"].write_bytes(",".join(cases.CSV_COLUMNS).encode() + b"\ncaf\xe9\n")
  f["json"] = tmp_path / "cases.json"
  f["json"].write_text('{"cases": []}\n')
  f["missing_column"] = tmp_path / "missing_column.csv"
  with open(f["missing_column"], "w", newline="") as fh:
    csv.writer(fh).writerows([[c for c in cases.CSV_COLUMNS if c != "mass"], ["box"] + ["0"] * 12])
  return f


# ---------------------------------------------------------------------------------------------------------------
# scripted --out, --set, --batch, --cases


def test_scripted_out_under_a_regular_file(capsys, files):
  out = files["regular"] / "rows.csv"
  _one_line_error(_scripted(capsys, "--out", str(out)), "--out", str(out), "not a directory")
  assert files["regular"].read_text() == "x\n"


def test_scripted_out_is_a_directory(capsys, files):
  _one_line_error(_scripted(capsys, "--out", str(files["dir"])), "--out", str(files["dir"]), "is a directory")
  assert list(files["dir"].iterdir()) == []


def test_scripted_out_in_missing_directory(capsys, tmp_path):
  out = tmp_path / "missing" / "rows.csv"
  _one_line_error(_scripted(capsys, "--out", str(out)), "--out", str(out), "does not exist")
  assert not out.parent.exists()


def test_scripted_set_unknown_field(capsys, files):
  _one_line_error(_scripted(capsys, "--out", str(files["out"]), "--set", "sim.bogus=1"), "--set", "sim.bogus")
  assert not files["out"].exists()


def test_scripted_set_bad_number(capsys, files):
  _one_line_error(_scripted(capsys, "--out", str(files["out"]), "--set", "sim.timestep=fast"),
                  "sim.timestep", "fast")
  assert not files["out"].exists()


@pytest.mark.parametrize("value", ["0", "-3", "x", "1.5"])
def test_scripted_batch_not_positive_int(capsys, files, value):
  _one_line_error(_scripted(capsys, "--out", str(files["out"]), f"--batch={value}"), "--batch", value)
  assert not files["out"].exists()


@pytest.mark.parametrize("name, fragment", [("binary", "binary"), ("utf16", "UTF-16"), ("empty", "empty file"),
                                            ("latin1", "not UTF-8"), ("json", "not a test-case CSV"),
                                            ("missing_column", "missing column(s) mass"),
                                            ("dir", "is a directory")])
def test_scripted_bad_cases_file(capsys, files, name, fragment):
  _one_line_error(_scripted(capsys, "--out", str(files["out"]), "--cases", str(files[name])), str(files[name]),
                  fragment)
  assert not files["out"].exists()


def test_scripted_cases_file_missing(capsys, files, tmp_path):
  path = tmp_path / "nothere.csv"
  _one_line_error(_scripted(capsys, "--out", str(files["out"]), "--cases", str(path)), str(path), "cannot read")
  assert not files["out"].exists()


def test_scripted_subprocess_prints_one_line(tmp_path):
  """The module entry point: exit 2, one stderr line, no traceback, nothing on stdout (no warp noise either)."""
  out = tmp_path / "missing" / "rows.csv"
  result = subprocess.run([sys.executable, "-m", "mjx_grasp.scripted", "--out", str(out)], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)
  assert result.returncode == 2, result.stderr
  _one_line_error(result.stderr, "--out", str(out))
  assert result.stdout == ""
  assert not out.parent.exists()


# ---------------------------------------------------------------------------------------------------------------
# python -m mjx_grasp.cases --check / --out


@pytest.mark.parametrize("name, fragment", [("binary", "binary"), ("utf16", "UTF-16"), ("empty", "empty file"),
                                            ("latin1", "not UTF-8"), ("json", "not a test-case CSV")])
def test_cases_check_unreadable_file(capsys, files, name, fragment):
  assert cases.main(["--check", str(files[name])]) == 2
  _one_line_error(capsys.readouterr().err, str(files[name]), fragment)


@pytest.mark.parametrize("name", ["binary", "utf16", "empty", "latin1"])
def test_load_test_cases_names_the_file(files, name):
  with pytest.raises(cases.CaseFileFormatError, match=files[name].name):
    cases.load_test_cases(files[name])


@pytest.mark.parametrize("where, fragment", [("dir", "is a directory"), ("under_file", "not a directory"),
                                             ("missing", "does not exist")])
def test_cases_out_bad_path(capsys, files, where, fragment):
  out = {"dir": files["dir"], "under_file": files["regular"] / "cases.csv",
         "missing": files["dir"] / "missing" / "cases.csv"}[where]
  assert cases.main(["--out", str(out)]) == 2
  _one_line_error(capsys.readouterr().err, "--out", str(out), fragment)
  assert files["regular"].read_text() == "x\n" and list(files["dir"].iterdir()) == []


def test_cases_check_subprocess_binary(files):
  result = subprocess.run([sys.executable, "-m", "mjx_grasp.cases", "--check", str(files["binary"])],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
  assert result.returncode == 2, result.stderr
  _one_line_error(result.stderr, str(files["binary"]), "binary")


def test_check_output_path_accepts_a_new_or_existing_file(files):
  assert cases.check_output_path(files["out"]) is None
  assert cases.check_output_path(files["regular"]) is None


# ---------------------------------------------------------------------------------------------------------------
# The batch planner of run_scripted


def test_plan_batches_unsplit():
  for n, limit, applies in ((240, 64, False), (64, 64, True), (5, None, True), (1, 1, True)):
    (chunk,) = scripted.plan_batches(n, limit, applies)
    assert chunk.n_real == n
    np.testing.assert_array_equal(chunk.indices, np.arange(n))


def test_plan_batches_split_pads_the_last_chunk():
  plan = scripted.plan_batches(150, 64, True)
  assert [len(c.indices) for c in plan] == [64, 64, 64]
  assert [c.n_real for c in plan] == [64, 64, 22]
  np.testing.assert_array_equal(plan[2].indices[:22], np.arange(128, 150))
  assert (plan[2].indices[22:] == 149).all()
  # Dropping the padding gives every case once, in order.
  np.testing.assert_array_equal(np.concatenate([c.indices[:c.n_real] for c in plan]), np.arange(150))
  exact = scripted.plan_batches(240, 60, True)
  assert len(exact) == 4 and all(c.n_real == 60 for c in exact)


def test_plan_batches_rejects_bad_sizes():
  with pytest.raises(ValueError, match="limit"):
    scripted.plan_batches(10, 0, True)
  with pytest.raises(ValueError, match="n_cases"):
    scripted.plan_batches(0, 64, True)


def test_cpu_batch_limit_applies():
  assert scripted.cpu_batch_limit_applies("jax", "cpu", "0.10.2")
  assert not scripted.cpu_batch_limit_applies("jax", "cpu", "0.11.0")
  assert not scripted.cpu_batch_limit_applies("jax", "gpu", "0.10.2")
  assert not scripted.cpu_batch_limit_applies("warp", "cpu", "0.10.2")


# ---------------------------------------------------------------------------------------------------------------
# The filter of mujoco-mjx's warp noise (mjx_grasp/__init__.py)

WARP_LINE = "Failed to import warp: No module named 'warp'"


def test_filter_warp_noise_drops_only_that_line():
  text = f"{WARP_LINE}\nFailed to import mujoco_warp: No module named 'warp'\nsomething else\n"
  assert mjx_grasp.filter_warp_noise(text) == "something else\n"
  other = "Failed to import warp: CUDA driver too old\n"
  assert mjx_grasp.filter_warp_noise(other) == other
  assert mjx_grasp.filter_warp_noise("") == ""


def test_quiet_loader_reprints_the_rest():
  class Loader:
    def create_module(self, spec):
      return None

    def exec_module(self, module):
      print(WARP_LINE)
      print("kept")

  out = io.StringIO()
  with contextlib.redirect_stdout(out):
    mjx_grasp._QuietLoader(Loader()).exec_module(object())
  assert out.getvalue() == "kept\n"


def test_import_without_warp_prints_nothing():
  """mujoco.mjx with warp made unimportable (as where it is not installed): its line does not reach stdout."""
  code = ("import importlib.abc, sys\n"
          "class Block(importlib.abc.MetaPathFinder):\n"
          "  def find_spec(self, name, path, target=None):\n"
          "    if name == 'warp' or name.startswith('warp.'):\n"
          "      raise ModuleNotFoundError(\"No module named 'warp'\", name='warp')\n"
          "sys.meta_path.insert(0, Block())\n"
          "import mjx_grasp\n"
          "import mujoco.mjx\n"
          "import mujoco.mjx.warp as w\n"
          "assert not w.WARP_INSTALLED\n")
  result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
  assert result.returncode == 0, result.stderr
  assert "Failed to import" not in result.stdout, result.stdout


# ---------------------------------------------------------------------------------------------------------------
# Plots of a short run


def _short_run():
  """A smoke-sized run: 2 configs x 2 seeds, 3 or 4 training episodes per seed, 6 test cases."""
  rng = np.random.default_rng(1)
  ep = {c: [] for c in ("config", "seed", "episode", "object_type", "lift_success", "hold_success", "nonfinite")}
  res = {c: [] for c in ("config", "seed", "case_id", "object_type", "wrist_case", "lift_success", "hold_success",
                         "nonfinite", "knocked_retries")}
  for cfg in ("eps_delta", "beta"):
    for seed, n_eps in ((0, 3), (1, 4)):
      for e in range(n_eps):
        hold = int(rng.random() < 0.7)
        for k, v in zip(ep, (cfg, seed, e, ("box", "sphere")[e % 2], hold, hold, 0)):
          ep[k].append(v)
      for i in range(6):
        # Rates near 100 % and 50 % with a spread across the seeds: mean +- 2 SE leaves [0, 100].
        hold = int(i < {("eps_delta", 0): 6, ("eps_delta", 1): 5, ("beta", 0): 5, ("beta", 1): 3}[cfg, seed])
        for k, v in zip(res, (cfg, seed, i, ("box", "cylinder", "sphere")[i % 3], "ABCDEFGH"[i], hold, hold, 0, 0)):
          res[k].append(v)
  return {k: np.asarray(v) for k, v in res.items()}, {k: np.asarray(v) for k, v in ep.items()}


def test_fit_window():
  assert plots.fit_window([3, 4], 30) == 3
  assert plots.fit_window([0, 2], 30) == 2
  assert plots.fit_window([40, 4], 30) == 30
  assert plots.fit_window([], 30) == 30
  assert plots.fit_window([1], 30) == 1


def test_clipped_error_stays_in_0_100():
  values = np.array([99.0, 1.0, 50.0, 100.0, np.nan])
  err = plots.clipped_error(values, np.array([5.0, 5.0, 5.0, np.nan, 3.0]))
  np.testing.assert_allclose(err[:, :4], [[5.0, 1.0, 5.0, 0.0], [1.0, 5.0, 5.0, 0.0]])
  assert (err[:, 4] >= 0).all()
  assert ((values[:4] - err[0, :4]) >= 0).all() and ((values[:4] + err[1, :4]) <= 100).all()


def test_short_run_training_curves_shrink_the_window(tmp_path):
  results, episodes = _short_run()
  summary = stats.summarize(results, episodes, experiments={"reward": {"eps_delta": "eps_delta", "beta": "beta"}},
                            tests={}, differences={})
  empty = summary["training"]["hold_success"]["all"]["eps_delta"]
  assert empty["window"] == 30 and empty["x"] == []  # the stats' window is longer than the run
  fitted = plots.fit_training_curves(summary["training"], episodes, summary["window"])
  curve = fitted["hold_success"]["all"]["eps_delta"]
  assert curve["window"] == 3 and curve["n_seeds"] == 2 and len(curve["x"]) == 1
  box = fitted["hold_success"]["box"]["beta"]  # 2 box episodes in each seed
  assert box["window"] == 2 and len(box["x"]) >= 1
  paths = plots.make_figures(summary, tmp_path / "figures", episodes=episodes)
  assert {"train_reward_hold_success", "test_overall_reward", "test_by_case_reward"} <= set(paths)
  assert all(Path(p).stat().st_size > 0 for p in paths.values())


def test_empty_panel_says_why(monkeypatch, tmp_path):
  results, episodes = _short_run()
  summary = stats.summarize(results, episodes, experiments={"reward": {"eps_delta": "eps_delta"}}, tests={},
                            differences={})
  figs = []
  monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig) or Path(path))
  plots.plot_training_curves(summary["training"]["hold_success"], {"eps_delta": "eps_delta"}, tmp_path / "t.png")
  texts = [t.get_text() for ax in figs[0].axes for t in ax.texts]
  assert texts and all("no seed has 30 episodes" in t for t in texts)


def test_bar_figures_clip_error_bars_and_keep_labels_inside(monkeypatch, tmp_path):
  results, _ = _short_run()
  summary = stats.summarize(results, None, experiments={"reward": {"eps_delta": "eps_delta", "beta": "beta"}},
                            tests={}, differences={})
  exp = summary["experiments"]["reward"]
  figs = []
  monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig) or Path(path))
  plots.plot_overall(exp, tmp_path / "o.png")
  plots.plot_success_by_case(exp, tmp_path / "c.png")
  for fig in figs:
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
      if not ax.get_visible():
        continue
      for coll in ax.collections:  # error bars: LineCollections of (x, y0)-(x, y1) segments
        for seg in getattr(coll, "get_segments", lambda: [])():
          ys = np.asarray(seg)[:, 1]
          assert (ys >= -1e-9).all() and (ys <= 100 + 1e-9).all(), ys
      box = ax.get_window_extent(renderer)
      for t in ax.texts:  # value labels on the bars, inside the panel
        e = t.get_window_extent(renderer)
        assert box.y0 - 1 <= e.y0 and e.y1 <= box.y1 + 1, (t.get_text(), e, box)
    fb = fig.bbox
    for t in _drawn_texts(fig):  # nothing cut off at the figure's edges
      e = t.get_window_extent(renderer)
      assert fb.x0 - 1 <= e.x0 and e.x1 <= fb.x1 + 1 and fb.y0 - 1 <= e.y0 and e.y1 <= fb.y1 + 1, t.get_text()


def _drawn_texts(fig):
  """The figure's non-empty texts that are drawn: titles, axis and tick labels in view, legends, value labels."""
  texts = [fig._suptitle] if fig._suptitle is not None else []
  for legend in fig.legends:
    texts += legend.get_texts()
  for ax in fig.axes:
    if not ax.get_visible():
      continue
    texts += [ax.title, ax.xaxis.label, ax.yaxis.label, *ax.texts]
    if ax.get_legend() is not None:
      texts += ax.get_legend().get_texts()
    for axis, (lo, hi) in ((ax.xaxis, sorted(ax.get_xlim())), (ax.yaxis, sorted(ax.get_ylim()))):
      texts += [t.label1 for t in axis.get_major_ticks() if lo - 1e-9 <= t.get_loc() <= hi + 1e-9]
  return [t for t in texts if t.get_visible() and t.get_text()]


# ---------------------------------------------------------------------------------------------------------------
# python -m mjx_grasp.sweep: the run specification and --out, checked before anything is written or compiled

SWEEP = ["--preset", "smoke", "--seeds", "1", "--steps", "1", "--no-render"]


def _sweep_error(err: str, *fragments: str) -> str:
  """The sweep's one error line (``python -m mjx_grasp.sweep: error: ...``) holding every fragment."""
  lines = err.strip().splitlines()
  assert len(lines) == 1, err
  assert lines[0].startswith("python -m mjx_grasp.sweep: error: "), err
  assert "Traceback" not in err
  for fragment in fragments:
    assert fragment in lines[0], (fragment, lines[0])
  return lines[0]


@pytest.fixture()
def no_training(monkeypatch):
  """Fail loudly should a sweep get past its checks (nothing here may train or compile)."""
  from mjx_grasp import sweep

  def refuse(*args, **kwargs):
    raise AssertionError("the sweep got past its checks and would have trained")

  monkeypatch.setattr(study_run, "_sweep_groups", refuse)
  return sweep


def _sweep(capsys, sweep, *argv: str) -> str:
  """Run sweep.main in-process (every case fails before config.json is written) and return its stderr."""
  assert sweep.main([*SWEEP, *argv]) == 2
  captured = capsys.readouterr()
  assert captured.out == ""
  return captured.err


def _untouched(path: Path) -> None:
  """``path`` (a run directory asked for) was not created, or is still an empty directory."""
  assert not path.exists() or (path.is_dir() and list(path.iterdir()) == []), list(path.iterdir())


@pytest.mark.parametrize("override, fragments", [
    ("sac.learning_rate=-1", ("> 0", "-1")),
    ("sac.learning_rate=nan", ("finite", "nan")),
    ("sac.learning_rate=inf", ("finite", "inf")),
    ("sac.batch_size=0", (">= 1", "0")),
    ("sac.batch_size=1.5", ("integer", "1.5")),
    ("sac.hidden_layers=(0,)", (">= 1", "(0,)")),
    ("sac.hidden_layers=()", ("at least one", "()")),
    ("sac.hidden_layers=abc", ("integers", "abc")),
    ("sac.num_envs=0", (">= 1",)),
    ("sac.num_envs=x", ("integer", "'x'")),
    ("sac.total_env_steps=0", (">= 1",)),
    ("sac.discounting=0", ("(0, 1]",)),
    ("sac.discounting=1.5", ("(0, 1]", "1.5")),
    ("sac.tau=0", ("(0, 1]",)),
    ("sac.entropy_coef=-1", (">= 0", "-1")),
    ("sac.replay_size=0", (">= 1",)),
    ("sim.timestep=0", ("divide the 1/60 s", "0")),
    ("sim.timestep=1/0", ("a number", "1/0")),
    ("sim.timestep=-1/240", ("> 0", "-0.00416")),
    ("sim.timestep=nan", ("finite", "nan")),
    ("sim.timestep=10", ("divide the 1/60 s", "10")),
    ("sim.timestep=1/250", ("divide the 1/60 s", "0.004")),
    ("env.lift_steps=0", (">= 1",)),
    ("env.hold_steps=-1", (">= 1", "-1")),
    ("env.reward.samples=0", (">= 1",)),
    ("sim.noslip_iterations=-1", ("[0, 1000]", "-1")),
])
@pytest.mark.parametrize("out_exists", [False, True])
def test_sweep_bad_config_value(capsys, no_training, tmp_path, override, fragments, out_exists):
  out = tmp_path / "run"
  if out_exists:
    out.mkdir()
  field = override.split("=", 1)[0]
  _sweep_error(_sweep(capsys, no_training, "--set", override, "--out", str(out)), field, *fragments)
  _untouched(out)


def test_sweep_impl_without_noslip_solver(capsys, no_training, tmp_path):
  """MJX-JAX has no noslip solver: noslip under it is refused before config.json, naming the implementation."""
  out = tmp_path / "run"
  _sweep_error(_sweep(capsys, no_training, "--set", "sim.impl=jax", "--set", "sim.noslip_iterations=5", "--out",
                      str(out)), "sim.noslip_iterations=5", "sim.impl='jax'")
  _untouched(out)


@pytest.mark.parametrize("key, value", [
    ("sac.learning_rate", "0"), ("sac.learning_rate", "-inf"), ("sac.batch_size", "-2"), ("sac.tau", "1.5"),
    ("sac.learning_starts", "-1"), ("sac.grad_steps_per_iter", "two"), ("sim.iterations", "0"),
    ("sim.ls_iterations", "0.5"), ("sim.friction_ground", "-0.1"), ("env.close_period", "0"),
    ("env.knock_retries", "-1"), ("env.reward.num_edges", "0"), ("env.reward.delta_clip", "0"),
    ("env.sensing.force_noise_std", "nan"), ("sac.reward_scaling", "0"),
])
def test_apply_overrides_names_the_field_and_value(key, value):
  from mjx_grasp import config

  with pytest.raises(ValueError) as e:
    config.apply_overrides(config.default_config(), [f"{key}={value}"])
  message = str(e.value)
  assert key in message and value.strip("-") in message, message


def test_apply_overrides_keeps_the_values_in_use():
  """The presets', the scripted baseline's and the tests' settings stay valid (0 refine steps: scripted)."""
  from mjx_grasp import config, sweep

  cfg = config.apply_overrides(config.default_config(), [
      *sweep.PRESETS["smoke"].overrides, "sim.timestep=1/120", "env.refine_steps=0", "sac.tail_share=0",
      "sac.grad_steps_per_iter=0", "sim.timestep=1/60", "sac.tau=1", "sac.discounting=1", "sac.entropy_coef=0"])
  assert cfg.sim.timestep == pytest.approx(1 / 60) and cfg.env.refine_steps == 0
  assert config.from_json(config.to_json(cfg)) == cfg


@pytest.mark.parametrize("argv, fragments", [
    (("--test-cases", "241"), ("--test-cases 241", "240 case(s)", "at most 240")),
    (("--test-objects", "11"), ("--test-objects 11", "at most 10")),
    (("--test-objects", "1", "--test-cases", "25"), ("--test-cases 25", "after --test-objects 1", "at most 24")),
    (("--cases", "generated", "--test-cases", "300"), ("--test-cases 300", "--cases generated", "at most 240")),
])
def test_sweep_test_selection_beyond_the_set(capsys, no_training, tmp_path, argv, fragments):
  out = tmp_path / "run"
  _sweep_error(_sweep(capsys, no_training, *argv, "--out", str(out)), *fragments)
  _untouched(out)


def test_select_test_cases_counts():
  test_set = cases.load_test_cases(mjx_grasp.sweep.test_cases_path("authors"))
  assert mjx_grasp.sweep.objects_per_type(test_set) == {"box": 10, "cylinder": 10, "sphere": 10}
  mjx_grasp.sweep.check_test_selection(test_set, 10, 240)  # the whole set is allowed
  assert len(mjx_grasp.sweep.select_test_cases(test_set, 1, 24)) == 24


def test_a_presets_test_cases_beyond_the_set_are_noted_not_silently_clamped():
  spec = mjx_grasp.sweep.SweepSpec(configs=("eps_delta",), seeds=(0,), test_objects=1, test_cases=30)
  _, info = mjx_grasp.sweep.load_test_cases(spec)
  assert info["n_cases"] == 24 and "30 test cases asked, the set holds 24" in info["note"]
  _, info = mjx_grasp.sweep.load_test_cases(dataclasses.replace(spec, test_cases=6))
  assert info["n_cases"] == 6 and "note" not in info
  for name, source in (("generated", "generated"), ("authors", "the authors' 240 cases")):
    _, info = mjx_grasp.sweep.load_test_cases(dataclasses.replace(spec, cases=name))
    assert info["set"] == name and info["source"].startswith(source) and info["n_cases"] == 24


def test_sweep_out_is_a_file(capsys, no_training, files):
  out = files["regular"]
  _sweep_error(_sweep(capsys, no_training, "--out", str(out)), "--out", str(out), "is a file")
  assert out.read_text() == "x\n"


def test_sweep_out_under_a_file(capsys, no_training, files):
  out = files["regular"] / "run"
  _sweep_error(_sweep(capsys, no_training, "--out", str(out)), "--out", str(out), "is a file")
  assert files["regular"].read_text() == "x\n"


@pytest.mark.parametrize("flag", [None, "--force"])
def test_sweep_out_is_a_foreign_directory(capsys, no_training, tmp_path, flag):
  out = tmp_path / "mine"
  out.mkdir()
  (out / "notes.txt").write_text("keep\n")
  argv = ["--out", str(out)] + ([flag] if flag else [])
  _sweep_error(_sweep(capsys, no_training, *argv), "--out", str(out), "holds no run", "notes.txt")
  assert [p.name for p in out.iterdir()] == ["notes.txt"] and (out / "notes.txt").read_text() == "keep\n"


@pytest.mark.parametrize("text, fragment", [('{"format": "other.v1"}\n', "format 'other.v1'"),
                                            ("{not json\n", "not a run's")])
def test_sweep_out_holds_another_config_json(capsys, no_training, tmp_path, text, fragment):
  out = tmp_path / "other"
  out.mkdir()
  (out / "config.json").write_text(text)
  _sweep_error(_sweep(capsys, no_training, "--out", str(out), "--force"), "--out", str(out), fragment)
  assert [p.name for p in out.iterdir()] == ["config.json"] and (out / "config.json").read_text() == text


@pytest.mark.parametrize("exists", [False, True])
def test_sweep_resume_with_nothing_to_resume(capsys, no_training, tmp_path, exists):
  out = tmp_path / "run"
  if exists:
    out.mkdir()
  _sweep_error(_sweep(capsys, no_training, "--out", str(out), "--resume"), "--resume", "nothing to resume",
               str(out))
  _untouched(out)


def test_sweep_resume_and_force(capsys, no_training, tmp_path):
  out = tmp_path / "run"
  _sweep_error(_sweep(capsys, no_training, "--out", str(out), "--resume", "--force"), "--resume", "--force")
  _untouched(out)


_STUDY = study_specs.TWO_CONFIGS


@pytest.mark.parametrize("text, suffix, extra, fragments", [
    (None, "", (), ("--experiment", "no such file", "study.toml", "rewards, sensing, all")),
    (_STUDY, ":nope", (), ("unknown experiment 'nope'", "study.toml", "choose from grip, all")),
    (_STUDY.replace("[experiments.grip]", "[experiments.grip"), "", (), ("study.toml", "not valid TOML")),
    (_STUDY.replace('labels = { sensed = "touch", unsensed = "blind" }', 'labels = { sensed = "touch" }'), ":grip", (),
     ("study.toml", "experiments.grip.labels", "['touch', 'blind']")),
    (_STUDY.replace('"beta"', '"sparse"'), "", (),
     ("study.toml", "configurations.blind.reward is 'sparse'", "eps_delta, eps, delta, beta")),
    (_STUDY.replace('sensing = "binary"', 'sensing = "tactile"'), "", (),
     ("study.toml", "configurations.touch.sensing is 'tactile'", "full, normal, binary, none")),
    (_STUDY, "", ("--configs", "eps_delta"), ("unknown configuration 'eps_delta'", "['touch', 'blind', 't']")),
    (b"\xff\xfe\x00binary", "", (), ("study.toml", "not a text file")),
])
def test_sweep_bad_experiment_file(capsys, no_training, tmp_path, text, suffix, extra, fragments):
  path = tmp_path / "study.toml"
  if isinstance(text, bytes):
    path.write_bytes(text)
  elif text is not None:
    path.write_text(text)
  out = tmp_path / "run"
  _sweep_error(_sweep(capsys, no_training, "--experiment", f"{path}{suffix}", *extra, "--out", str(out)), *fragments)
  _untouched(out)


def test_sweep_unknown_experiment_name(capsys, no_training, tmp_path):
  out = tmp_path / "run"
  _sweep_error(_sweep(capsys, no_training, "--experiment", "grasping", "--out", str(out)),
               "unknown experiment 'grasping'", "rewards, sensing, all", "FILE.toml[:EXPERIMENT]")
  _untouched(out)


@pytest.mark.parametrize("seed", [str(2 ** 64), "zero"])
def test_sweep_base_seed_out_of_range(capsys, tmp_path, seed):
  from mjx_grasp import sweep

  with pytest.raises(SystemExit) as e:
    sweep.main([*SWEEP, "--base-seed", seed, "--out", str(tmp_path / "run")])
  assert e.value.code == 2
  _sweep_error(capsys.readouterr().err, "--base-seed", seed)
  _untouched(tmp_path / "run")


def test_sweep_unfinished_run_is_still_refused_untouched(capsys, no_training, tmp_path):
  """A run directory of this project keeps its behaviour: without --resume or --force it is refused, unchanged."""
  out = tmp_path / "run"
  out.mkdir()
  text = '{"format": "mjx_grasp.sweep.v1", "seeds": [0]}\n'
  (out / "config.json").write_text(text)
  _sweep_error(_sweep(capsys, no_training, "--out", str(out)), "unfinished run", "--resume", "--force")
  assert [p.name for p in out.iterdir()] == ["config.json"] and (out / "config.json").read_text() == text


def test_sweep_failure_before_a_checkpoint_leaves_nothing(capsys, monkeypatch, tmp_path):
  """A fault after config.json was written and before the first checkpoint removes the run; the rerun is taken."""
  from mjx_grasp import sweep

  def fail(run, *args, **kwargs):
    assert run.exists()  # config.json was written
    (run.path / "episodes").mkdir()
    (run.path / "episodes" / "eps_delta+beta_chunk_0001.csv").write_text("config\n")
    raise RuntimeError("a fault in the first chunk")

  out = tmp_path / "run"
  monkeypatch.setattr(study_run, "_sweep_groups", fail)
  with pytest.raises(RuntimeError, match="first chunk"):
    sweep.main([*SWEEP, "--out", str(out)])
  assert not out.exists()
  monkeypatch.setattr(study_run, "_sweep_groups", lambda run, *args, **kwargs: run)
  assert sweep.main([*SWEEP, "--out", str(out)]) == 0
  assert (out / "config.json").is_file()
  capsys.readouterr()


def test_sweep_interrupted_before_the_first_checkpoint(capsys, monkeypatch, tmp_path):
  from mjx_grasp import sweep

  def interrupt(*args, **kwargs):
    raise KeyboardInterrupt

  out = tmp_path / "run"
  out.mkdir()
  monkeypatch.setattr(study_run, "_sweep_groups", interrupt)
  assert sweep.main([*SWEEP, "--out", str(out)]) == 130
  line = capsys.readouterr().err.strip()
  assert "\n" not in line and "()" not in line, line
  assert "interrupted (Ctrl-C) before the first checkpoint; nothing to resume" in line and str(out) in line, line
  _untouched(out)


def test_interrupted_message_counts_the_checkpoints(tmp_path):
  from mjx_grasp import results, sweep

  run = results.RunDir(tmp_path / "run")
  run.path.mkdir()
  run.write_config({"format": sweep.FORMAT})
  for chunk in (3, 4):
    run.checkpoint_path("eps_delta+beta", chunk).mkdir(parents=True)
  line = sweep.interrupted_message(run.path, "Ctrl-C")
  assert "2 checkpoint(s)" in line and "eps_delta+beta: 2" in line and "--resume" in line, line
  run.mark_finished()
  assert "nothing to resume" in sweep.interrupted_message(run.path, "Ctrl-C")


def test_sweep_subprocess_prints_one_line(tmp_path):
  """The module entry point: exit 2, one stderr line, no traceback, for a timestep that is no timestep."""
  out = tmp_path / "run"
  result = subprocess.run([sys.executable, "-m", "mjx_grasp.sweep", *SWEEP, "--set", "sim.timestep=0", "--out",
                           str(out)], capture_output=True, text=True, cwd=ROOT, timeout=300)
  assert result.returncode == 2, result.stderr
  _sweep_error(result.stderr, "sim.timestep", "0")
  assert not out.exists()


def test_heartbeat_speaks_while_a_long_call_is_silent_and_stops_after_it():
  import time

  from mjx_grasp import sweep

  lines = []
  with sweep.heartbeat(lines.append, "compiling the training program", every_s=0.1):
    time.sleep(0.45)
  n = len(lines)
  assert n >= 3 and all(line.startswith("compiling the training program: ") for line in lines), lines
  time.sleep(0.3)
  assert len(lines) == n  # no line once the block is over


# -- render ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("argv, fragments", [
    (("--run", "{missing}", "--config", "eps_delta", "--seed", "0", "--cases", "A"), ("--run", "no such directory")),
    (("--run", "{dir}", "--config", "eps_delta", "--seed", "0", "--cases", "A"), ("--run", "config.json")),
    (("--run", "{dir}", "--config", "eps_delta", "--seed", "0", "--cases", "Z"), ("--cases", "'Z'", "A-H")),
    (("--run", "{dir}", "--config", "eps_delta", "--seed", "0", "--cases", "A", "--objects", "cube"),
     ("--objects", "'cube'", "box,cylinder,sphere")),
    (("--run", "{dir}", "--config", "eps_delta", "--seed", "0", "--cases", "A", "--width", "-5"), ("--width", "-5")),
    (("--run", "{dir}", "--config", "eps_delta", "--seed", "0", "--cases", "A", "--fps", "0"), ("--fps", "(0, 60]")),
    (("--run", "{dir}", "--config", "eps_delta", "--cases", "A"), ("--seed", "required")),
    (("--run", "{dir}", "--config", "eps_delta", "--seed", "0", "--cases", "A", "--out", "{regular}/renders"),
     ("--out", "is a file, not a directory")),
    (("--run", "{dir}", "--config", "eps_delta", "--seed", "0", "--cases", "A", "--out", "{regular}"),
     ("--out", "is a file, not a directory")),
])
def test_render_refuses_bad_inputs_before_any_work(capsys, files, tmp_path, argv, fragments):
  from mjx_grasp import render

  names = {"missing": str(tmp_path / "no_run"), "dir": str(files["dir"]), "regular": str(files["regular"])}
  code = render.main([a.format(**names) for a in argv])
  err = capsys.readouterr().err
  lines = err.strip().splitlines()
  assert code == 2 and len(lines) == 1 and lines[0].startswith("python -m mjx_grasp.render: error: "), err
  for fragment in fragments:
    assert fragment in lines[0], (fragment, lines[0])
  assert files["regular"].read_text() == "x\n" and list(files["dir"].iterdir()) == []
