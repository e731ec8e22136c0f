"""Shared test setup: JAX's persistent compilation cache and a small shared scene."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import jax
import pytest

_CACHE = os.environ.get("MJX_GRASP_JAX_CACHE", str(Path(__file__).resolve().parents[1] / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

SHARED = Path(__file__).resolve().parents[2] / "shared"

sys.path.insert(0, os.path.dirname(__file__))


@pytest.fixture(scope="session")
def paper_cases_path() -> Path:
  path = SHARED / "data" / "paper_test_cases.csv"
  if not path.exists():
    pytest.skip("../shared/data/paper_test_cases.csv is not present")
  return path


@pytest.fixture(scope="session")
def tiny_sweep_run(tmp_path_factory) -> Path:
  """The test sweep of tests/tiny_sweep.py, run once per session through ``sweep.main`` on one device, with no
  checkpoint before the group's last chunk. tests/test_sweep.py (its artifacts, resume, tail, --models-from) and
  tests/test_sharding.py (the sharded runs against it) read it; neither changes it. Its compiled programs go with
  the call (a later module compiles them again or reads them from the persistent compile cache)."""
  from mjx_grasp import sweep
  from tiny_sweep import ARGS

  out = tmp_path_factory.mktemp("tiny_sweep") / "single"
  assert sweep.main([*ARGS, "--devices", "1", "--checkpoint-every", "1e9", "--out", str(out)]) == 0
  return out


@pytest.fixture(scope="module")
def program_cache():
  """Compiled programs shared by the sweeps of one test module (``sweep.main(..., cache=)``), dropped after it."""
  from mjx_grasp.study.programs import ProgramCache

  cache = ProgramCache()
  yield cache
  cache.clear()


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
  """After each test module, the process lets go of JAX's compiled programs (``jax.clear_caches()``; the project
  keeps none outside the caches its callers own, such as ``program_cache``). Every program XLA compiles for the CPU
  holds memory mappings of its code while it is cached (about 210 more per batched MuJoCo Warp step program,
  counted in /proc/self/maps; clearing the caches gave them back). Without this, the whole suite in one process was
  aborted by XLA late in the run (SIGABRT inside a compile or a cache write, in whichever test came late enough,
  with 7.6 GB resident), and each of those tests passed alone: Linux's limit of 65,530 mappings per process
  (vm.max_map_count) is the suspected cause. A later module that needs a program again compiles it again or reads
  it from the persistent cache."""
  yield
  import gc

  jax.clear_caches()
  gc.collect()
