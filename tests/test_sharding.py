"""The sweep spread over several devices: 5 forced CPU host devices in a subprocess against one device here.

XLA's device count is fixed when jax starts, and this pytest process already runs jax on one CPU device, so the
sharded sweeps run in a subprocess started with ``XLA_FLAGS=--xla_force_host_platform_device_count=5``. Every sweep
has the sizes of ``tests/test_sweep.py`` (its ARGS: 3 configurations of one padded-observation group x 2 seeds = 6
models), so the one-device runs here reuse the session's compiled programs (conftest's ``program_cache``), and the
subprocess compiles the sharded programs once for both its runs. The sharded runs use
``--devices 4``: 6 models do not divide 4 devices, so the group is padded to 8 models and the padding must stay out
of every output.

Runs compared with the one-device run (``single``: conftest's ``tiny_sweep_run``, the run tests/test_sweep.py checks):
  - ``sharded``: the whole sweep on 3 devices;
  - ``sharded_then_single``: interrupted after its first chunk on 3 devices, resumed here on 1 device.
(A resume from 1 device onto 3 takes the same code path, restore then re-shard, and is left out to keep CI short.)

Equality: every row key (configuration, seed, episode or test case) and every discrete column (successes,
lengths, episode steps, object, flags, retries) must be equal, and the first chunk's training episodes bitwise
equal. Float columns (returns, final metrics) are only checked to be finite in both or in neither: they are not
bitwise equal, and no useful tolerance holds. A device's block of models is one vmapped program whose batch size (2
models on each of 3 devices, 4 on one) changes how XLA vectorizes the per-model arithmetic, so results differ in the
last bits (about 1e-6 relative in ``make_batched`` of the toy env of test_train) once gradient steps start, and
contact physics amplifies such differences: on one test case, final metrics differ by up to 20 % while the outcomes
agree. The discrete outcomes of these runs agree; a longer run could flip one for the same reason.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from tiny_sweep import ARGS, CONFIGS, GROUP  # noqa: E402

from mjx_grasp import results as results_lib  # noqa: E402
from mjx_grasp import sweep  # noqa: E402

FORCED_DEVICES = 5
SHARDED = 4  # devices of the sharded runs: 6 models padded to 8
#: Float columns of the two tables (and every ``final_*`` and ``mean_*`` column); every other column must match
#: exactly.
FLOAT_COLUMNS = {"return", "hold_slip_mm"}

_SCRIPT = textwrap.dedent("""
    import json, sys
    import jax
    jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    from mjx_grasp import sweep
    from mjx_grasp.study.programs import ProgramCache
    args, base = json.loads(sys.argv[2]), sys.argv[3]
    codes = {"devices": len(jax.devices())}
    codes["too_many"] = sweep.main([*args, "--devices", "%(too_many)d", "--out", base + "/never"])
    shard, cache = ["--devices", "%(sharded)d"], ProgramCache()  # both sharded runs: one compile of each program
    codes["sharded"] = sweep.main([*args, *shard, "--out", base + "/sharded"], cache=cache)
    codes["interrupt"] = sweep.main([*args, *shard, "--checkpoint-every", "0", "--out", base + "/sharded_then_single"],
                                    stop_after_chunks=1, cache=cache)
    print("CODES " + json.dumps(codes))
""" % {"too_many": FORCED_DEVICES + 1, "sharded": SHARDED})


def _table(path: Path, key: tuple[str, ...]) -> dict[tuple, dict[str, str]]:
  with open(path, newline="") as f:
    rows = list(csv.DictReader(f))
  table = {tuple(r[k] for k in key): r for r in rows}
  assert len(table) == len(rows), f"{path}: duplicate keys"
  return table


def _assert_same_results(a: Path, b: Path) -> None:
  """Equal per-seed training episodes and test results (floats finite alike; see the module docstring)."""
  first = results_lib.RunDir(a).episodes_path(GROUP, 1).name
  assert (a / "episodes" / first).read_text() == (b / "episodes" / first).read_text(), first
  for name, key in (("train_episodes.csv", ("config", "seed", "episode")),
                    ("test_results.csv", ("config", "seed", "case_id"))):
    ta, tb = _table(a / name, key), _table(b / name, key)
    assert sorted(ta) == sorted(tb), f"{name}: different (config, seed, ...) rows"
    for k, ra in ta.items():
      rb = tb[k]
      assert list(ra) == list(rb), name
      for col in ra:
        if col in FLOAT_COLUMNS or col.startswith(("final_", "mean_")):
          assert np.isfinite(float(ra[col])) == np.isfinite(float(rb[col])), f"{name} {k} {col}"
        else:
          assert ra[col] == rb[col], f"{name} {k} {col}: {ra[col]!r} vs {rb[col]!r}"


@pytest.fixture(scope="module")
def runs(tmp_path_factory, tiny_sweep_run, program_cache) -> dict:
  base = tmp_path_factory.mktemp("sharding")
  out: dict = {"base": base, "single": tiny_sweep_run}
  out["too_many_here"] = sweep.main([*ARGS, "--devices", "2", "--out", str(base / "never")])
  env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={FORCED_DEVICES}", JAX_PLATFORMS="cpu")
  proc = subprocess.run(
      [sys.executable, "-c", _SCRIPT, jax.config.jax_compilation_cache_dir, json.dumps(ARGS), str(base)],
      env=env, capture_output=True, text=True, timeout=2400)
  lines = [l for l in proc.stdout.splitlines() if l.startswith("CODES ")]
  assert proc.returncode == 0 and lines, f"subprocess failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n" \
                                         f"{proc.stderr[-3000:]}"
  out["sub"] = json.loads(lines[-1][len("CODES "):])
  out["sub_stderr"] = proc.stderr
  out["resume_here"] = sweep.main([*ARGS, "--devices", "1", "--out", str(base / "sharded_then_single"), "--resume"],
                                  cache=program_cache)
  return out


def test_exit_codes(runs):
  assert runs["sub"]["devices"] == FORCED_DEVICES
  assert runs["sub"]["sharded"] == 0 and runs["sub"]["interrupt"] == 130
  assert runs["resume_here"] == 0


def test_devices_option_errors(runs, capsys):
  assert runs["too_many_here"] == 2
  assert runs["sub"]["too_many"] == 2
  assert f"--devices {FORCED_DEVICES + 1}" in runs["sub_stderr"] and f"1 to {FORCED_DEVICES}" in runs["sub_stderr"]
  assert not (runs["base"] / "never").exists(), "nothing is written for a user error"


def test_sharded_equals_single(runs):
  _assert_same_results(runs["single"], runs["base"] / "sharded")


def test_resume_across_device_counts(runs):
  run = results_lib.RunDir(runs["base"] / "sharded_then_single")
  assert run.is_finished()
  _assert_same_results(runs["single"], run.path)
  # A resume on another device count is accepted: config.json keeps the first call's devices.
  assert run.read_config()["devices"]["count"] == SHARDED


def test_padding_never_reported(runs):
  run = results_lib.RunDir(runs["base"] / "sharded")
  cfg = run.read_config()
  assert cfg["devices"]["count"] == SHARDED and cfg["devices"]["sharded"]
  assert cfg["groups"][GROUP]["num_models"] == 6
  done = json.loads(run.done_path.read_text())
  assert done["groups"][GROUP]["devices"] == SHARDED and done["groups"][GROUP]["models_on_devices"] == 8
  _, test_rows = results_lib.read_csv(run.test_results_path)
  _, train_rows = results_lib.read_csv(run.train_episodes_path)
  seeds = {(r["config"], r["seed"]) for r in test_rows}
  assert seeds == {(c, str(s)) for c in CONFIGS for s in (0, 1)}
  assert len(test_rows) == 6 * 3
  assert {(r["config"], r["seed"]) for r in train_rows} <= seeds
  # The episode counter covers the group's 6 models only.
  assert done["train_episodes"] == len(train_rows) == done["groups"][GROUP]["episodes"]
  single = json.loads(results_lib.RunDir(runs["single"]).done_path.read_text())
  assert single["groups"][GROUP]["env_steps"] == done["groups"][GROUP]["env_steps"]
