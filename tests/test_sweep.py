"""The sweep CLI end to end on CPU: one tiny sweep, the same sweep interrupted and resumed, and the user errors.

Every sweep here runs in this process through ``sweep.main`` with the sizes of tests/tiny_sweep.py, so the jitted
training and test programs are compiled once (``sweep.programs`` keeps them per static configuration) and reused by
the interrupted and resumed runs. The uninterrupted run is conftest's ``tiny_sweep_run``, shared with
tests/test_sharding.py.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
from pathlib import Path

import pytest

from mjx_grasp import results as results_lib
from mjx_grasp import rewards
from mjx_grasp import stats as stats_lib
from mjx_grasp import sweep
from mjx_grasp.types import REWARD_FRAMEWORKS

sys.path.insert(0, os.path.dirname(__file__))
from tiny_sweep import ARGS, CHUNK, CONFIGS, GROUP, REWARD, SEEDS, SENSING, STEPS, TEST_CASES  # noqa: E402,F401


def _rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
  with open(path, newline="") as f:
    reader = csv.DictReader(f)
    return list(reader.fieldnames or []), list(reader)


@pytest.fixture(scope="module")
def full_run(tiny_sweep_run) -> Path:
  """The test sweep, uninterrupted (conftest's ``tiny_sweep_run``: no checkpoint before the group's last chunk; the
  resumed run below checkpoints every chunk, and the results must agree)."""
  return tiny_sweep_run


@pytest.fixture(scope="module")
def resumed_run(full_run, tmp_path_factory, program_cache) -> dict:
  """The same sweep stopped after its first checkpointed chunk, checked for refusals, then resumed."""
  out = tmp_path_factory.mktemp("sweep") / "resumed"
  seen = []
  code = sweep.main([*ARGS, "--checkpoint-every", "0", "--out", str(out)], stop_after_chunks=1, on_chunk=seen.append,
                    cache=program_cache)
  run = results_lib.RunDir(out)
  state = {"interrupt_code": code, "chunks_seen": len(seen), "finished_after_interrupt": run.is_finished(),
           "checkpoints_after_interrupt": [c for c, _ in run.checkpoints(GROUP)]}
  # An unfinished run is neither overwritten nor resumed with different settings (nor another grouping).
  state["rerun_code"] = sweep.main([*ARGS, "--out", str(out)], cache=program_cache)
  state["mismatch_code"] = sweep.main([*ARGS, "--seeds", str(SEEDS + 1), "--out", str(out), "--resume"],
                                      cache=program_cache)
  state["grouping_mismatch_code"] = sweep.main([*ARGS, "--sensing-groups", "separate", "--out", str(out), "--resume"],
                                               cache=program_cache)
  state["resume_code"] = sweep.main([*ARGS, "--out", str(out), "--resume"], cache=program_cache)
  state["out"] = out
  return state


def test_artifacts(full_run):
  run = results_lib.RunDir(full_run)
  assert run.is_finished()
  for p in (run.config_path, run.train_episodes_path, run.test_results_path, run.stats_path, run.report_path):
    assert p.is_file() and p.stat().st_size > 0, p
  cfg = json.loads(run.config_path.read_text())
  assert cfg["total_env_steps"] == STEPS and cfg["cases"]["n_cases"] == TEST_CASES
  assert cfg["configs"] == list(CONFIGS) and cfg["seeds"] == list(range(SEEDS))
  assert {"jax", "jaxlib", "mujoco", "brax", "flax", "optax", "python", "device_kind"} <= set(cfg["versions"])
  assert "revision" in cfg["git"]
  assert cfg["config"]["beta"]["env"]["reward"]["framework"] == "beta"
  assert cfg["config"]["eps_delta"]["sac"]["num_envs"] == 1
  # Only the last chunk was checkpointed (--checkpoint-every 1e9), after several chunks of episodes.
  done = json.loads(run.done_path.read_text())["groups"][GROUP]
  chunks = done["chunks"]
  assert chunks >= 2 and [c for c, _ in run.checkpoints(GROUP)] == [chunks]
  # The test programs were compiled during training and ran as compiled (no call fell back to the jitted ones).
  assert done["tests_compiled_ahead"] is True
  # One group for both sensing frameworks, on the padded observation of full and none.
  assert cfg["sensing_groups"] == "shared"
  assert cfg["groups"] == {GROUP: {"configs": list(CONFIGS), "num_models": len(CONFIGS) * SEEDS,
                                   "sensing": [SENSING[c] for c in CONFIGS], "layout_frameworks": ["full", "none"]}}


def test_the_spec_comes_back_from_config_json(full_run):
  """config.json holds the run's whole spec: ``SweepSpec.from_record`` gives back the one the command line made
  (render and --models-from read a run through it)."""
  spec = sweep.spec_from_args(sweep.build_parser().parse_args([*ARGS, "--out", str(full_run)]))
  assert sweep.SweepSpec.from_record(results_lib.RunDir(full_run).read_config()) == spec


def test_test_results_schema(full_run):
  header, rows = _rows(full_run / "test_results.csv")
  expected = ["config", "reward", "sensing", "seed", "case_id", "object_type", "wrist_case", "lift_success",
              "hold_success", "episode_length", "nonfinite", "invalid", "knocked_retries", "final_epsilon_f",
              "final_epsilon_tau", "final_delta_cur", "final_delta_task"]
  assert set(expected) <= set(header)
  assert header[:4] == ["config", "reward", "sensing", "seed"]
  assert len(rows) == len(CONFIGS) * SEEDS * TEST_CASES
  keys = {(r["config"], r["seed"], r["case_id"]) for r in rows}
  assert len(keys) == len(rows)
  assert {r["object_type"] for r in rows} == {"box", "cylinder", "sphere"}
  for r in rows:
    assert r["lift_success"] in ("0", "1") and r["hold_success"] in ("0", "1")
    assert r["sensing"] == SENSING[r["config"]] and r["reward"] == REWARD[r["config"]]
  table = stats_lib.load_test_results(full_run / "test_results.csv")
  assert table["seed"].dtype.kind == "i"


def test_train_episodes(full_run):
  header, rows = _rows(full_run / "train_episodes.csv")
  assert set(stats_lib.TRAIN_REQUIRED_COLUMNS) <= set(header)
  assert set(sweep.TRAIN_COLUMNS) == set(header)
  assert [c for c in header if c.startswith("mean_")] == [f"mean_{t}" for t in rewards.TERM_NAMES]
  # Per-episode term means: the reward's mean times the length is the return (beta adds its +1 outside the terms).
  shaped = [r for r in rows if r["config"] == "eps_delta" and r["nonfinite"] in ("0", "False") and int(r["length"]) > 0]
  assert shaped
  for r in shaped:
    ret = float(r["return"])
    assert abs(float(r["mean_reward"]) * int(r["length"]) - ret) < 1e-4 * max(1.0, abs(ret)), r
    assert float(r["mean_epsilon_f"]) >= 0.0 and math.isfinite(float(r["mean_delta"]))
  done = json.loads((full_run / "DONE").read_text())
  # The rows are the logged episodes; the counter is the train state's own count of ended episodes.
  assert len(rows) == done["groups"][GROUP]["episodes"] == done["train_episodes"]
  per_model = {}
  for r in rows:
    per_model.setdefault((r["config"], r["seed"]), []).append(int(r["episode"]))
  assert set(per_model) == {(c, str(s)) for c in CONFIGS for s in range(SEEDS)}, "every model ends an episode"
  for eps in per_model.values():
    assert eps == list(range(len(eps))), "episodes numbered 0, 1, ... per model across chunks"
  for r in rows:
    assert r["object_type"] in ("box", "cylinder", "sphere")
    assert 0 < int(r["env_step"]) <= STEPS
    assert r["sensing"] == SENSING[r["config"]] and r["reward"] == REWARD[r["config"]]


def test_stats_figures_report(full_run):
  s = json.loads((full_run / "stats.json").read_text())
  test = s["experiments"]["reward"]["tests"]["eps_delta>beta"]
  assert {"statistic", "pvalue", "n", "mean_a", "mean_b"} <= set(test)
  assert test["n"] + test["n_dropped_nonfinite"] <= SEEDS * TEST_CASES
  # The sensing experiment of the frameworks run (full = eps_delta, none), from the one group's results.
  assert s["experiments"]["sensing"]["configs"] == {"full": "eps_delta", "none": "none"}
  assert "full-none" in s["experiments"]["sensing"]["differences"]
  assert 0.0 <= s["evaluation"]["fraction_knocked_retry"] <= 1.0
  figures = sorted((full_run / "figures").glob("*.png"))
  assert figures
  for f in figures:
    data = f.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000, f
  report = (full_run / "report.md").read_text()
  assert "83.6" in report
  assert "figures/" in report


def test_resume_reproduces(full_run, resumed_run):
  assert resumed_run["interrupt_code"] == 130
  assert resumed_run["chunks_seen"] == 1
  assert not resumed_run["finished_after_interrupt"]
  assert resumed_run["checkpoints_after_interrupt"] == [1]
  assert resumed_run["rerun_code"] == 2, "an unfinished run is not overwritten without --resume or --force"
  assert resumed_run["mismatch_code"] == 2, "a resume with other settings is refused"
  assert resumed_run["grouping_mismatch_code"] == 2, "a resume with another sensing grouping is refused"
  assert resumed_run["resume_code"] == 0
  out = resumed_run["out"]
  for name in ("test_results.csv", "train_episodes.csv"):
    assert (out / name).read_text() == (full_run / name).read_text(), name


def test_tail_program_trains_the_last_models_as_the_group_program_does(full_run, tmp_path, program_cache):
  """With ``sac.tail_share`` = 0.34 the group's last 3 or fewer unfinished models (of 6) train in a 3-model program,
  with finished models as padding: the same episodes and test results as the run without one (tail_share 0). (Here
  the tail's one chunk ends no episode; tests/test_warp.py's tail sweep checks the rows of tail chunks.)"""
  out = tmp_path / "tail"
  assert sweep.main([*ARGS, "--set", "sac.tail_share=0.34", "--checkpoint-every", "1e9", "--out", str(out)],
                    cache=program_cache) == 0
  done = json.loads((out / "DONE").read_text())["groups"][GROUP]
  base = json.loads((full_run / "DONE").read_text())["groups"][GROUP]
  assert base["tail_models"] == 0 and base["tail_chunks"] == 0  # the default share is too small for 6 models
  assert done["tail_models"] == 3 and 0 < done["tail_chunks"] < done["chunks"]
  assert done["chunks"] == base["chunks"] and done["iterations"] == base["iterations"]
  for name in ("test_results.csv", "train_episodes.csv"):
    assert (out / name).read_text() == (full_run / name).read_text(), name


def test_tail_gather_and_scatter_keep_every_model():
  """train.take_models / put_models: a gather of some models and the scatter back leave the others untouched."""
  import numpy as np

  from mjx_grasp import train

  tree = {"a": np.arange(12.0).reshape(6, 2), "b": np.arange(6)}
  index = np.array([4, 1, 5], np.int32)
  sub = train.take_models(tree, index)
  assert np.array_equal(sub["a"], tree["a"][index]) and np.array_equal(sub["b"], [4, 1, 5])
  back = {k: np.asarray(v) for k, v in train.put_models(tree, index, {"a": -sub["a"], "b": -sub["b"]}).items()}
  assert np.array_equal(back["b"], [0, -1, 2, 3, -4, -5])
  assert np.array_equal(back["a"][[0, 2, 3]], tree["a"][[0, 2, 3]]) and np.array_equal(back["a"][4], [-8.0, -9.0])


def test_tail_size_follows_the_share():
  from mjx_grasp import train
  from mjx_grasp.config import SACConfig

  assert train.tail_size(SACConfig(), 280) == 35 and train.tail_size(SACConfig(), 16) == 2
  assert train.tail_size(SACConfig(), 15) == 0 and train.tail_size(SACConfig(tail_share=0.0), 280) == 0
  with pytest.raises(ValueError, match=r"sac.tail_share must be in \[0, 1\)"):
    train.validate(SACConfig(tail_share=1.0))


def test_refuses_finished_run(full_run, capsys):
  assert sweep.main([*ARGS, "--out", str(full_run)]) == 2
  assert "finished run" in capsys.readouterr().err
  assert sweep.main([*ARGS, "--out", str(full_run), "--resume"]) == 0  # nothing to do


def test_models_from_tests_a_finished_runs_models_without_training(full_run, tmp_path, capsys, program_cache):
  """``--models-from``: the finished run's models, tested again (here on the same cases), give the same test
  results, and its training episodes are the new run's; a run of other settings, an unfinished one or ``--out``
  itself is refused before anything is written."""
  out = tmp_path / "retest"
  assert sweep.main([*ARGS, "--models-from", str(full_run), "--out", str(out)], cache=program_cache) == 0
  assert "no training" in capsys.readouterr().out
  for name in ("test_results.csv", "train_episodes.csv"):
    assert (out / name).read_text() == (full_run / name).read_text(), name
  stored = json.loads((out / "config.json").read_text())
  assert stored["models_from"]["path"] == str(full_run.absolute())
  assert "trained in" in (out / "report.md").read_text()
  bad = tmp_path / "bad"
  assert sweep.main([*ARGS, "--seeds", str(SEEDS + 1), "--models-from", str(full_run), "--out", str(bad)]) == 2
  err = capsys.readouterr().err
  assert "--models-from" in err and "n_seeds" in err and "\n" not in err.strip()
  assert sweep.main([*ARGS, "--models-from", str(full_run), "--out", str(full_run)]) == 2
  assert "--out itself" in capsys.readouterr().err
  assert sweep.main([*ARGS, "--models-from", str(tmp_path / "nothing"), "--out", str(bad)]) == 2
  assert "holds no run" in capsys.readouterr().err
  assert not bad.exists(), "nothing is written for a refused --models-from"


def test_user_errors(tmp_path, capsys):
  assert sweep.main(["--configs", "eps_delta,nonsense", "--out", str(tmp_path / "x")]) == 2
  err = capsys.readouterr().err
  assert "unknown configuration 'nonsense'" in err and "eps_delta" in err
  assert sweep.main(["--set", "env.reward.mu=abc", "--out", str(tmp_path / "x")]) == 2
  assert "error" in capsys.readouterr().err
  assert sweep.main(["--set", "env.sensing.framework=full", "--out", str(tmp_path / "x")]) == 2
  assert "--configs" in capsys.readouterr().err
  assert sweep.main(["--experiment", "nonsense", "--out", str(tmp_path / "x")]) == 2
  err = capsys.readouterr().err
  assert "unknown experiment 'nonsense'" in err and "rewards, sensing, all" in err
  for bad in ("-1", "soon", "nan"):
    with pytest.raises(SystemExit) as e:
      sweep.main(["--checkpoint-every", bad, "--out", str(tmp_path / "x")])
    assert e.value.code == 2
    assert "--checkpoint-every" in capsys.readouterr().err
  assert not (tmp_path / "x").exists(), "nothing is written for a user error"


def test_run_dir_compatibility(tmp_path):
  run = results_lib.RunDir(tmp_path / "r")
  run.path.mkdir()
  run.write_config({"seeds": [0, 1], "config": {"a": {"sac": {"lr": 1e-4}}}, "versions": {"jax": "1"}})
  run.check_compatible({"seeds": [0, 1], "config": {"a": {"sac": {"lr": 1e-4}}}, "versions": {"jax": "2"}})
  with pytest.raises(results_lib.RunMismatchError, match=r"config\.a\.sac\.lr"):
    run.check_compatible({"seeds": [0, 1], "config": {"a": {"sac": {"lr": 3e-4}}}})
  for chunk in (1, 2, 3):
    run.checkpoint_path("g", chunk).mkdir(parents=True)
  run.prune_checkpoints("g")
  assert [c for c, _ in run.checkpoints("g")] == [2, 3]
  assert run.latest_checkpoint("g")[0] == 3


def test_concat_csv_joins_parts_as_written(tmp_path):
  cols = ["config", "seed", "note", "value"]
  a = [{"config": "eps", "seed": 0, "note": "plain", "value": 0.5}, {"config": "eps", "seed": 1, "value": 1e-300}]
  b = [{"config": "none", "seed": 2, "note": 'a "quoted",\nmulti-line note', "value": float("nan")}]
  parts = [tmp_path / "a.csv", tmp_path / "empty.csv", tmp_path / "b.csv"]
  for path, rows in zip(parts, (a, [], b)):
    results_lib.write_csv(path, rows, cols)
  assert results_lib.concat_csv(tmp_path / "all.csv", parts, cols) == 3
  results_lib.write_csv(tmp_path / "direct.csv", a + b, cols)
  assert (tmp_path / "all.csv").read_bytes() == (tmp_path / "direct.csv").read_bytes()
  header, rows = results_lib.read_csv(tmp_path / "all.csv")
  assert header == cols and rows[2]["note"] == 'a "quoted",\nmulti-line note' and rows[1]["note"] == ""
  (tmp_path / "other.csv").write_text("config,seed\r\neps,0\r\n")
  with pytest.raises(ValueError, match="other.csv: header"):
    results_lib.concat_csv(tmp_path / "bad.csv", [parts[0], tmp_path / "other.csv"], cols)
  assert not list(tmp_path.glob("*bad.csv*")), "nothing is left of a join that failed"


def test_slot_sampling_trains_one_env_per_object_type():
  """env.object_sampling=slot: a model's envs are three groups, each stepped on the scene of its object type alone
  (traced only: compiling three grasp envs costs minutes on CPU; tests/test_train.py runs grouped training)."""
  import functools

  import jax

  from mjx_grasp import config as config_lib
  from mjx_grasp import rollout, train
  from mjx_grasp.env import GraspEnv

  cfg = config_lib.apply_overrides(config_lib.default_config(), ["env.object_sampling=slot", "sac.num_envs=4",
                                                                   "sac.replay_size=64"])
  groups = sweep.training_env(GraspEnv.create(cfg), sweep.typed_envs(cfg))
  assert isinstance(groups, rollout.EnvGroups) and groups.sizes == (2, 1, 1)
  assert [g.env.object_type for g in groups.envs] == ["box", "cylinder", "sphere"]
  assert [g.env.scene.mj_model.npair for g in groups.envs] == [15, 15, 23]
  fns = train.make_train(groups, cfg.sac)
  params = groups.envs[0].env.default_params()
  state = jax.eval_shape(fns.init, jax.random.PRNGKey(0), params)
  assert [s.obs.shape for s in state.env_states] == [(2, 70), (1, 70), (1, 70)]
  _, log = jax.eval_shape(functools.partial(fns.run_chunk, num_iters=2), state, env_params=params)
  assert log.episode.done.shape == (2, 4)
  with pytest.raises(ValueError, match="env.object_sampling must be one of"):
    config_lib.apply_overrides(config_lib.default_config(), ["env.object_sampling=batch"])


def test_merge_case_columns_puts_each_type_back_in_case_order():
  import numpy as np

  rows_a, rows_b = np.array([0, 3]), np.array([1, 2, 4])
  a = {"x": np.array([[10, 13], [20, 23]]), "t": np.zeros((2, 2, 2))}
  b = {"x": np.array([[11, 12, 14], [21, 22, 24]]), "t": np.ones((2, 3, 2))}
  out = sweep.merge_case_columns([(rows_a, a), (rows_b, b)], 5)
  np.testing.assert_array_equal(out["x"], [[10, 11, 12, 13, 14], [20, 21, 22, 23, 24]])
  np.testing.assert_array_equal(out["t"][:, :, 0], [[0, 1, 1, 0, 1]] * 2)


def test_trained_padded_models_never_moved_their_unused_inputs(full_run, program_cache):
  """The none models of the padded group: after real training their first-layer rows of the 63 tactile inputs are
  still exactly 0 (actor, critics, target critics), while their joint rows learned."""
  import jax
  import numpy as np

  from mjx_grasp import train

  spec = sweep.spec_from_args(sweep.build_parser().parse_args(ARGS))
  cfgs = {c: sweep.build_config(c, spec.overrides) for c in spec.configs}
  (group,) = sweep.make_groups(cfgs, spec.seeds)
  progs = program_cache.programs(group.cfg)  # this module's runs' programs: nothing new is compiled
  keys, params = sweep.model_keys(spec.base_seed, group.model_seeds), sweep.group_params(group)
  start = jax.tree_util.tree_map(np.array, progs.batched.init(keys, params))
  latest = results_lib.RunDir(full_run).latest_checkpoint(GROUP)
  ts, _ = train.load_checkpoint(latest[1], jax.eval_shape(progs.batched.init, keys, params))
  none = [m for m, s in enumerate(group.model_sensings) if s == "none"]
  assert none == [4, 5] and progs.env.observation_size == 70
  assert int(np.min(np.asarray(ts.grad_steps))) > 0
  for name in ("policy_params", "q_params", "target_q_params"):
    trained = [np.asarray(x) for x in _first_kernels(getattr(ts, name))]
    initial = _first_kernels(getattr(start, name))
    for k, k0 in zip(trained, initial):
      np.testing.assert_array_equal(k[none, 7:70], 0.0)
      np.testing.assert_array_equal(k0[none, 7:70], 0.0)
      assert np.any(k[none, :7] != k0[none, :7])
      assert np.all(np.any(k[:4, 7:70] != 0.0, axis=(1, 2))), "the full models observe every input"


def _first_kernels(params):
  p = params["params"]
  return [p[k]["hidden_0"]["kernel"] for k in sorted(p)] if "MLP_0" in p else [p["hidden_0"]["kernel"]]


def test_sensing_groups_shared_or_separate():
  """The paper's 7 configurations: one group on the padded 70-value observation (the default), or with
  ``--sensing-groups separate`` one group per sensing framework on its own observation, as before."""
  from mjx_grasp import sensing

  args = sweep.build_parser().parse_args(["--seeds", "2"])
  spec = sweep.spec_from_args(args)
  assert spec.sensing_groups == "shared" and len(spec.configs) == 7
  cfgs = {c: sweep.build_config(c, spec.overrides) for c in spec.configs}
  (one,) = sweep.make_groups(cfgs, spec.seeds, spec.shared_sensing)
  assert one.num_models == 14 and one.configs == spec.configs
  assert one.cfg.env.sensing.layout_frameworks == ("full", "normal", "binary", "none")
  assert sensing.layout(one.cfg.env.sensing).obs_size == 70
  assert one.model_sensings == [s for c in spec.configs for s in [sweep.CONFIGS[c][1]] * 2]
  assert one.model_rewards == [r for c in spec.configs for r in [sweep.CONFIGS[c][0]] * 2]
  params = sweep.group_params(one)
  assert params.sensing_framework.tolist() == [0] * 8 + [1, 1, 2, 2, 3, 3]
  weights = {n: tuple(map(float, rewards.reward_weights(n, one.cfg.env.reward))) for n in REWARD_FRAMEWORKS}
  got = list(zip(*(w.tolist() for w in params.reward)))
  assert got == [weights[r] for r in ["eps_delta"] * 2 + ["eps"] * 2 + ["delta"] * 2 + ["beta"] * 2 + ["eps_delta"] * 6]

  spec = sweep.spec_from_args(sweep.build_parser().parse_args(["--seeds", "2", "--sensing-groups", "separate"]))
  assert not spec.shared_sensing
  groups = sweep.make_groups(cfgs, spec.seeds, spec.shared_sensing)
  assert [g.name for g in groups] == ["eps_delta+eps+delta+beta", "normal", "binary", "none"]
  for g, size in zip(groups, (70, 56, 56, 7)):
    assert g.cfg.env.sensing.layout_frameworks == () and g.cfg.env.sensing.framework == g.sensings[0]
    assert sensing.channels(g.cfg.env.sensing).obs_size == size
    assert set(sweep.group_params(g).sensing_framework.tolist()) == {("full", "normal", "binary", "none").index(
        g.sensings[0])}
  record = sweep.run_config(spec, cfgs, groups, {"n_cases": 0})
  assert record["sensing_groups"] == "separate" and record["groups"]["none"]["sensing"] == ["none"]
  with pytest.raises(SystemExit):
    sweep.build_parser().parse_args(["--sensing-groups", "mixed"])


def test_background_write_reraises_its_error():
  """The thread that writes a group's last checkpoint hands its error to whoever waits for it."""
  done = []
  sweep.start_thread(lambda: done.append(1)).join()
  assert done == [1]
  t = sweep.start_thread(lambda: 1 / 0)
  with pytest.raises(ZeroDivisionError):
    t.join()


def test_precompiled_programs_fall_back_on_other_shapes():
  """evaluate.Precompiled runs its compiled programs for the shapes it was built for, the jitted ones otherwise."""
  import jax
  import jax.numpy as jnp
  import numpy as np

  from mjx_grasp import evaluate

  reset = jax.jit(lambda keys, cases, params: keys * 2.0 + cases + params)
  step = jax.jit(lambda state, policy, params: state + policy * params, donate_argnums=0)
  x = jnp.arange(3.0)
  pre = evaluate.Precompiled((reset, step), x, x, x, x)
  r, s = pre
  state = r(x, x, x)
  np.testing.assert_allclose(np.asarray(s(state, x, x)), np.asarray(x * 4 + x * x))
  assert pre.fallbacks == 0
  y = jnp.arange(4.0)  # another shape: the jitted program, the same answer
  np.testing.assert_allclose(np.asarray(r(y, y, y)), np.asarray(y * 4))
  assert pre.fallbacks == 1


def test_device_copy_survives_the_donation_of_its_source():
  """A checkpoint's state is copied on the device before the next chunk donates the original."""
  import jax
  import jax.numpy as jnp
  import numpy as np

  x = {"a": jnp.arange(6.0), "b": jnp.ones((3, 2), jnp.int32)}
  c = sweep.device_copy(x)
  jax.jit(lambda t: jax.tree_util.tree_map(lambda v: v * 2, t), donate_argnums=0)(x)
  assert not c["a"].is_deleted() and not c["b"].is_deleted()
  np.testing.assert_array_equal(np.asarray(c["a"]), np.arange(6.0))
  assert int(np.asarray(c["b"]).sum()) == 6


def test_cpu_lapack_warning_names_the_batch_and_the_remedy():
  from mjx_grasp import model

  warn = model.cpu_lapack_warning
  msg = warn(model.CPU_LAPACK_SAFE_BATCH + 1, "jax", "cpu", "0.10.2")
  assert msg is not None and f"{model.CPU_LAPACK_SAFE_BATCH + 1} envs" in msg and "jax 0.11" in msg
  assert "sac.num_envs" in msg and "--test-cases" in msg
  assert warn(model.CPU_LAPACK_SAFE_BATCH, "jax", "cpu", "0.10.2") is None  # small enough
  assert warn(240, "jax", "cpu", "0.11.2") is None  # jaxlib 0.11 runs the batch inline
  assert warn(240, "jax", "gpu", "0.10.2") is None  # cuSOLVER, not LAPACK
  assert warn(240, "warp", "cpu", "0.10.2") is None  # MuJoCo Warp factorizes in its own kernels
  assert warn(240, "jax", "cpu", "0.10.dev") is not None and warn(240, "jax", "cpu", "unknown") is None


def test_call_estimate_counts_training_testing_and_what_follows():
  """The whole-call ETA: the group's training ETA, then every untested group's tests at a multiple of the measured
  env-period rate, later groups' training at the measured policy-step rate, the analysis and the caller's rendering."""
  est = sweep.CallEstimate(test_periods={"a": 1000, "b": 3000}, budgets={"a": 500, "b": 2000}, after_s=60.0)
  base = dict(group="a", group_index=1, num_groups=2, chunk=1, max_chunks=9, iteration=10, env_steps=100,
              budget=500, grad_steps=0, episodes=0, chunk_env_steps=100, chunk_grad_steps=0, chunk_seconds=10.0,
              elapsed=10.0, eta=40.0, models_finished=0, num_models=2, chunk_env_periods=200)
  assert est.remaining(sweep.ChunkProgress(**base, compiled=True), []) is None  # compile time is not a rate
  prog = sweep.ChunkProgress(**{**base, "chunk": 2}, compiled=False)
  # Training at 20 periods/s (the tests at TEST_RATE_FACTOR times that) and 10 steps/s.
  f = 20.0 * sweep.TEST_RATE_FACTOR
  assert est.remaining(prog, []) == pytest.approx(40 + 1000 / f + 2000 / 10 + 3000 / f + sweep.ANALYSIS_S + 60)
  later = sweep.ChunkProgress(**{**base, "group": "b", "chunk": 3, "eta": 5.0}, compiled=False)
  assert est.remaining(later, ["a"]) == pytest.approx(5 + 3000 / f + sweep.ANALYSIS_S + 60)
  assert "whole call ETA ~0:01:15" in dataclasses.replace(prog, call_eta=75.0).line()
  # Chunks of reset phases only (no policy step yet): the ETA is unknown, not a rate of zero's huge number.
  from mjx_grasp.study.progress import eta_seconds

  assert eta_seconds(400, 10.0) == pytest.approx(40.0) and eta_seconds(400, 0.0) == math.inf
  idle = dataclasses.replace(prog, chunk_env_steps=0, eta=eta_seconds(400, 0.0))
  assert "ETA ?" in idle.line() and est.remaining(idle, []) == math.inf


def test_agreement_benchmark_replays_a_trained_models_test_episodes(full_run, tmp_path):
  """``benchmarks.agreement --policy``: a trained model of the test sweep, on the run's own test cases with its reset
  keys and physics, under MuJoCo C against MuJoCo C: the same episodes as the sweep's test results of that model,
  and full agreement with itself."""
  import csv

  from benchmarks import agreement

  assert agreement.main(["--out", str(tmp_path), "--policy", f"{full_run}:eps_delta:1", "--impls", "c"]) == 0
  got = json.loads((tmp_path / "agreement.json").read_text())
  assert got["settings"]["policy"] == f"{full_run}:eps_delta:1" and got["settings"]["n_cases"] == TEST_CASES
  (comp,) = got["comparisons"]
  assert comp["squeeze"] == "policy" and comp["groups"]["all"]["hold_agreement_pct"] == 100.0
  assert comp["groups"]["all"]["pos_diff_mm_p90"] == 0.0
  with open(tmp_path / "agreement_cases.csv") as f:
    replayed = [r for r in csv.DictReader(f)][:TEST_CASES]
  with open(full_run / "test_results.csv") as f:
    recorded = {r["case_id"]: r for r in csv.DictReader(f) if r["config"] == "eps_delta" and r["seed"] == "1"}
  assert sorted(recorded) == sorted(r["case_id"] for r in replayed)
  for r in replayed:
    want = recorded[r["case_id"]]
    assert (r["end_reason"], r["hold_success"], r["lift_success"]) == (
        want["end_reason"], want["hold_success"], want["lift_success"]), r["case_id"]
