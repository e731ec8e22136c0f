"""MuJoCo Warp's kernels built ahead (``mjx_grasp.warp_kernels``): found without launching, compiled in parallel, and
complete: a real step afterwards compiles nothing. Runs on the CPU (Warp compiles CPU kernels the same way)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytest.importorskip("warp", reason="MuJoCo Warp (warp-lang, the 'warp' extra) is not installed")

import warp as wp  # noqa: E402

from mjx_grasp import model as model_lib  # noqa: E402
from mjx_grasp import sweep, warp_kernels  # noqa: E402
from mjx_grasp.config import SimConfig  # noqa: E402

WARP = SimConfig(impl="warp")

@pytest.fixture(scope="module")
def spec():
  return warp_kernels.scene_spec(model_lib.build(WARP, worlds=4))


def test_one_step_s_modules_are_found_without_launching(spec):
  saved = wp.launch
  found = warp_kernels.kernel_modules(spec, "cpu")
  assert wp.launch is saved  # the recorders are gone again
  names = {module.name for module, _ in found.values()}
  # The collision kernels of the cylinder (CCD, the slowest to compile), the smooth dynamics, the constraint solver
  # and the contact sensors are all launched by one step of this scene.
  assert sum(n.startswith("ccd_kernel_builder") for n in names) == 2
  for part in ("smooth", "solver", "constraint", "sensor", "forward"):
    assert f"mujoco.mjx.third_party.mujoco_warp._src.{part}" in names
  assert any(n.startswith("_contact_match_builder") for n in names)
  # Block sizes are the launches' own (tiled solver kernels ask for theirs).
  assert any(bd is not None for _, bd in found.values())


def test_a_build_leaves_nothing_for_the_step_to_compile(spec, tmp_path, monkeypatch):
  """The build compiles into the kernel cache; a second build finds everything there; a fresh process that steps
  the scene for real then loads every module from the cache and compiles none."""
  import mujoco

  monkeypatch.setenv("WARP_CACHE_PATH", str(tmp_path / "cache"))
  first = warp_kernels.Background([spec], device="cpu", workers=2)
  report = first.wait(timeout=600)
  assert report is not None, first.error
  assert report.device == "cpu" and report.workers == 2 and report.modules >= 30
  assert report.compiled > 0
  again = warp_kernels.Background([spec], device="cpu", workers=2).wait(timeout=600)
  assert again is not None and again.modules == report.modules and again.compiled == 0

  mjb = tmp_path / "scene.mjb"
  mujoco.mj_saveModel(spec.mj_model, str(mjb), None)
  env = dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "cache"), JAX_PLATFORMS="cpu")
  out = subprocess.run([sys.executable, "-c", _STEP_AND_COUNT_LOG, str(mjb), str(spec.naconmax), str(spec.njmax),
                        str(spec.warn_overflow)], capture_output=True, text=True, env=env, timeout=600)
  assert out.returncode == 0, out.stderr[-2000:]
  loads = [line for line in out.stdout.splitlines() if line.startswith("Module ") and " load on device " in line]
  assert loads, out.stdout[-2000:]
  compiled = [line for line in loads if line.endswith("(compiled)")]
  assert not compiled, compiled


# A fresh process steps the scene for real on the CPU (MuJoCo Warp directly, as the sweep's physics call does), against
# the kernel cache of $WARP_CACHE_PATH. Warp prints one line per module load, ending "(compiled)" or "(cached)": the
# step's own account of what it built.
_STEP_AND_COUNT_LOG = """
import sys, mujoco, warp as wp
from mujoco.mjx.third_party import mujoco_warp as mjw
wp.config.quiet = False
m = mujoco.MjModel.from_binary_path(sys.argv[1])
with wp.ScopedDevice("cpu"):
    mw = mjw.put_model(m)
    mw.opt.warn_overflow = int(sys.argv[4])
    d = mjw.make_data(m, nworld=1, naconmax=int(sys.argv[2]), njmax=int(sys.argv[3]))
    mjw.step(mw, d)
    wp.synchronize()
"""


def test_a_failed_build_reports_why_and_bad_input_is_refused(spec, capsys):
  failed = warp_kernels.Background([spec], device="cuda:7", workers=1)
  assert failed.wait(timeout=300) is None
  assert "cuda:7" in failed.error
  with pytest.raises(ValueError, match="specs"):
    warp_kernels.Background([])
  for bad in (0, -1, 2.5, True):
    with pytest.raises(ValueError, match="workers"):
      warp_kernels.default_workers(bad)
  for argv, fragment in ((["--workers", "0"], "--workers must be a positive"),
                         (["--worlds", "0"], "--worlds must be a positive"),
                         (["--set", "sim.cone=square"], "sim.cone must be one of"),
                         (["--set", "sim.bogus=1"], "unknown config field 'sim.bogus'")):
    with pytest.raises(SystemExit) as exit_info:
      warp_kernels.main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and fragment in err and "Traceback" not in err, err
  with pytest.raises(ValueError, match="scene.impl"):
    warp_kernels.scene_spec(model_lib.build(SimConfig(impl="jax")))


def test_the_sweep_refuses_a_bad_thread_count(tmp_path, capsys):
  with pytest.raises(sweep.UserError, match="warp_kernel_threads"):
    sweep.run_sweep(None, tmp_path / "run", warp_kernel_threads=-1)
  with pytest.raises(SystemExit):
    sweep.build_parser().parse_args(["--warp-kernel-threads", "-1"])
  assert "--warp-kernel-threads" in capsys.readouterr().err
