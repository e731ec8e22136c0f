"""Rendering test episodes on CPU: two short episodes through the CLI, report examples, and the user errors.

The "trained model" is a tiny run directory written here without training: a sweep's config.json for one
configuration and two seeds, a checkpoint whose policy networks are freshly initialized (the rest of the train state
is zeros, which rendering never reads), and a test_results.csv with made-up outcomes. Its 2 test cases are a sphere at
case A and a box at case H, and a 1-step refine, lift and hold keep the episodes at about 8 policy steps. The env's
traced step is compiled once for the module (it has a host callback, which JAX's persistent cache does not store);
its physics is MuJoCo C, the sweep's CPU default, whose step compiles in a fraction of MJX-JAX's time (38 s against
96 s for the module's fixture, cold, on the 2-core machine); the frames are 64x48.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mjx_grasp import render
from mjx_grasp import results as results_lib
from mjx_grasp import sweep

CONFIG = "eps_delta"
SEEDS = (0, 1)
FPS = 4
SIZE = ("--width", "64", "--height", "48")
OVERRIDES = ("sim.impl=c", "sim.timestep=1/120", "sac.hidden_layers=(32,32)", "sac.total_env_steps=8", "sac.num_envs=1",
             "sac.batch_size=8", "sac.learning_starts=4", "env.refine_steps=1", "env.lift_steps=1",
             "env.hold_steps=1")
#: A frame (caption band included) whose pixel standard deviation is below this is blank.
MIN_PIXEL_STD = 8.0


@pytest.fixture(scope="module")
def backend() -> str:
  b = render.find_gl_backend()
  if b is None:
    pytest.skip(f"no offscreen OpenGL backend works here ({render.gl_problem()})")
  return b


def _write_run(path: Path, *, checkpoint: bool) -> Path:
  """A run directory as the sweep writes it, with an untrained checkpoint and made-up test results."""
  import jax

  from mjx_grasp import train

  spec = sweep.SweepSpec(configs=(CONFIG,), seeds=SEEDS, overrides=OVERRIDES, test_cases=2, preset="smoke")
  cfgs = {c: sweep.build_config(c, spec.overrides) for c in spec.configs}
  groups = sweep.make_groups(cfgs, spec.seeds)
  cases, cases_info = sweep.load_test_cases(spec)
  run = results_lib.RunDir(path)
  run.path.mkdir(parents=True)
  run.write_config(sweep.run_config(spec, cfgs, groups, cases_info))
  group = groups[0]
  if checkpoint:
    progs = sweep.build_programs(group.cfg)  # shapes only (nothing is compiled)
    keys = sweep.model_keys(spec.base_seed, group.model_seeds)
    like = jax.eval_shape(progs.batched.init, keys, sweep.group_params(group))
    policy = jax.vmap(progs.fns.networks.policy_network.init)(jax.random.split(jax.random.PRNGKey(7), len(SEEDS)))
    ts = jax.tree_util.tree_map(lambda x: np.zeros(x.shape, x.dtype), like).replace(policy_params=policy)
    train.save_checkpoint(run.checkpoint_path(group.name, 1), ts, sweep.checkpoint_meta(group, 1, True))
  # Seed 0: the sphere held, the box dropped; seed 1: not scored. So the report examples are seed 0's 2 episodes.
  rows = []
  ids, types = np.asarray(cases.case_id), np.asarray(cases.object_type)
  letters = np.asarray(cases.wrist_case)
  for seed in SEEDS:
    for cid, t, w in zip(ids, types, letters):
      obj = render.OBJECT_TYPES[int(t)]
      held = int(seed == 0 and obj == "sphere")
      rows.append({"config": CONFIG, "reward": CONFIG, "sensing": "full", "seed": seed, "case_id": int(cid),
                   "object_type": obj, "wrist_case": render.WRIST_CASES[int(w)], "lift_success": held,
                   "hold_success": held, "nonfinite": int(seed == 1), "invalid": 0})
  results_lib.write_csv(run.test_results_path, rows, list(rows[0]))
  (run.path / "report.md").write_text("# Grasp refinement sweep: results\n\n## Settings\n\nkept\n")
  return run.path


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
  return _write_run(tmp_path_factory.mktemp("render") / "run", checkpoint=True)


@pytest.fixture(scope="module")
def rendered(backend, run_dir, tmp_path_factory) -> dict:
  out = tmp_path_factory.mktemp("render") / "out"
  code = render.main(["--run", str(run_dir), "--config", CONFIG, "--seed", "0", "--cases", "A,H", "--objects",
                      "box,sphere", "--out", str(out), *SIZE, "--fps", str(FPS), "--compile-cache", "off"])
  manifest = json.loads((out / render.MANIFEST_JSON).read_text())
  return {"code": code, "out": out, "episodes": manifest["episodes"]}


def _gif_frames(path: Path) -> list[np.ndarray]:
  from PIL import Image, ImageSequence

  with Image.open(path) as im:
    return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]


def test_two_episodes_rendered(rendered):
  assert rendered["code"] == 0
  eps = rendered["episodes"]
  assert sorted((e["object_type"], e["wrist_case"]) for e in eps) == [("box", "H"), ("sphere", "A")]
  for e in eps:
    gif, png = rendered["out"] / e["animation"], rendered["out"] / e["signals"]
    assert gif.suffix == ".gif" and gif.is_file() and png.is_file()
    # Frames: every 15th tick of the 60 Hz record (4 per simulated second), plus the final tick.
    assert e["num_frames"] == len(render.frame_ticks(e["num_ticks"], FPS))
    assert e["num_ticks"] >= 20 * 6, "reset phases and at least 3 policy steps of 20 ticks"
    frames = _gif_frames(gif)
    assert len(frames) == e["num_frames"]
    assert frames[0].shape[1] == 64 and frames[0].shape[0] > 48  # caption band below the image
    for f in frames[:: max(1, len(frames) // 4)]:
      assert float(np.std(f[:48].astype(np.float64))) > MIN_PIXEL_STD, "blank frame"
    assert e["outcome"]["finished"]
  assert len(list(rendered["out"].glob("*.gif"))) == 2


def test_signals_strip(rendered):
  from PIL import Image

  for e in rendered["episodes"]:
    with Image.open(rendered["out"] / e["signals"]) as im:
      assert im.format == "PNG" and im.size[0] > 400 and im.size[1] > 600
      assert float(np.std(np.asarray(im.convert("L"), np.float64))) > MIN_PIXEL_STD


def test_report_examples(rendered, run_dir):
  # The same two episodes (seed 0's sphere success and box failure), now into DIR/renders and the report.
  assert render.main(["--run", str(run_dir), "--report-examples", *SIZE, "--fps", "2", "--quiet",
                      "--compile-cache", "off"]) == 0
  text = (run_dir / "report.md").read_text()
  assert "## Settings" in text and "kept" in text, "the rest of the report is kept"
  assert text.count("## Rendered test episodes") == 1
  section = text.split("## Rendered test episodes", 1)[1]
  assert "### box" in section and "### sphere" in section
  assert "success: eps_delta seed 0, sphere case A" in section and "failure: eps_delta seed 0, box case H" in section
  assert section.count("](renders/") == 4  # two GIFs and their signal strips
  for name in [p.split(")")[0] for p in section.split("](renders/")[1:]]:
    assert (run_dir / "renders" / name).is_file(), name
  # Running it again replaces the section rather than adding another.
  from mjx_grasp import report

  report.add_renders(run_dir, {"box": []})
  assert (run_dir / "report.md").read_text().count("## Rendered test episodes") == 1


def test_pick_examples(run_dir):
  info = render.open_run(run_dir)
  picks = render.pick_examples(info)
  assert set(picks) == {"box", "sphere"}
  assert [(k, e.seed) for k, e in picks["sphere"]] == [("success", 0)]
  assert [(k, e.seed) for k, e in picks["box"]] == [("failure", 0)]


def test_report_renders_argument(tmp_path):
  from mjx_grasp import report

  gif, png = tmp_path / "a.gif", tmp_path / "a_signals.png"
  gif.write_bytes(b"GIF89a"), png.write_bytes(b"\x89PNG")
  stats = {"configs": [], "experiments": {}}
  path = report.write_report(tmp_path, stats, None, {}, renders={"box": [("success: x", gif, png)]})
  text = path.read_text()
  assert "## Rendered test episodes" in text and "![success: x](a.gif)" in text and "(a_signals.png)" in text
  assert "## Rendered test episodes" not in report.write_report(tmp_path, stats, None, {}).read_text()


@pytest.mark.parametrize("args,needle", [
    (["--config", "beta", "--seed", "0", "--cases", "A"], "--config: unknown configuration 'beta'"),
    (["--config", CONFIG, "--seed", "5", "--cases", "A"], "--seed: unknown seed 5"),
    (["--config", CONFIG, "--seed", "0", "--cases", "A,Z"], "--cases: 'Z' is not a wrist-error case"),
    (["--config", CONFIG, "--seed", "0", "--cases", "A", "--objects", "cube"],
     "--objects: 'cube' is not an object type; choose from box,cylinder,sphere"),
    (["--config", CONFIG, "--seed", "0", "--cases", "B"], "no test case of this run"),
    (["--config", CONFIG, "--seed", "0"], "--cases required"),
])
def test_user_errors(run_dir, args, needle, tmp_path, capsys):
  assert render.main(["--run", str(run_dir), *args, "--out", str(tmp_path / "x")]) == 2
  err = capsys.readouterr().err
  assert needle in err, err
  assert not (tmp_path / "x").exists()


def test_run_without_checkpoints(tmp_path, capsys):
  path = _write_run(tmp_path / "run", checkpoint=False)
  assert render.main(["--run", str(path), "--config", CONFIG, "--seed", "0", "--cases", "A"]) == 2
  err = capsys.readouterr().err
  assert "has no checkpoints of configuration eps_delta" in err, err
  assert render.main(["--run", str(tmp_path / "nothing"), "--config", CONFIG, "--seed", "0", "--cases", "A"]) == 2
  assert "no such directory" in capsys.readouterr().err
  (tmp_path / "empty").mkdir()
  assert render.main(["--run", str(tmp_path / "empty"), "--config", CONFIG, "--seed", "0", "--cases", "A"]) == 2
  assert "not a sweep run directory" in capsys.readouterr().err
