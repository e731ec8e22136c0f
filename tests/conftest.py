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
def program_cache():
  """Compiled programs shared by the in-process sweeps of the session (``sweep.main(..., cache=)``): conftest's
  ``tiny_sweep_run``, tests/test_sweep.py's runs and tests/test_sharding.py's one-device resume all have the static
  settings of tests/tiny_sweep.py, so its programs compile once for all of them. Dropped with the rest of the
  session's compiled code by ``_release_compiled_programs`` when the process holds too much of it."""
  from mjx_grasp.study.programs import ProgramCache

  cache = ProgramCache()
  yield cache
  cache.clear()


@pytest.fixture(scope="session")
def tiny_sweep_run(tmp_path_factory, program_cache) -> Path:
  """The test sweep of tests/tiny_sweep.py, run once per session through ``sweep.main`` on one device, with no
  checkpoint before the group's last chunk. tests/test_sweep.py (its artifacts, resume, tail, --models-from) and
  tests/test_sharding.py (the sharded runs against it) read it; neither changes it. Its compiled programs stay in
  the session's ``program_cache`` for the later sweeps of the same settings: the programs that earlier modules left
  are let go of first (``_release``), so that these (about 15,500 memory mappings) stay below
  ``_release_compiled_programs``'s limit until tests/test_sweep.py has run."""
  from mjx_grasp import sweep
  from tiny_sweep import ARGS

  _release(program_cache)
  out = tmp_path_factory.mktemp("tiny_sweep") / "single"
  assert sweep.main([*ARGS, "--devices", "1", "--checkpoint-every", "1e9", "--out", str(out)],
                    cache=program_cache) == 0
  return out


def _max_map_count() -> int:
  try:
    return int(Path("/proc/sys/vm/max_map_count").read_text())
  except (OSError, ValueError):
    return 65_530  # Linux's default


#: The process's memory mappings (``/proc/self/maps`` lines) and resident memory above which the compiled programs
#: are let go of after a test module: half the kernel's limit on mappings (vm.max_map_count, 65,530 by default), and
#: half the machine's memory. (Measured 2026-12-23: the test sweep's programs hold about 15,500 mappings, its tail
#: program about 7,000 more; of test_sharding, test_sweep and test_warp none added more than 16,000.)
#: Under pytest-xdist each worker gets its share of both.
_WORKERS = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
MAX_MAPPINGS = _max_map_count() // 2
MAX_RSS_BYTES = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // (2 * _WORKERS)


def _mappings() -> int:
  try:
    with open("/proc/self/maps") as f:
      return sum(1 for _ in f)
  except OSError:  # no procfs: count as over the limit, so the programs are released as before
    return MAX_MAPPINGS + 1


def _rss_bytes() -> int:
  try:
    with open("/proc/self/statm") as f:
      return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
  except (OSError, ValueError, IndexError):
    return MAX_RSS_BYTES + 1


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs(program_cache):
  """After a test module, the process lets go of JAX's compiled programs (``jax.clear_caches()``, and the session's
  ``program_cache``) once it holds more than MAX_MAPPINGS memory mappings or MAX_RSS_BYTES of resident memory; below
  both, the next modules reuse them. Every program XLA compiles for the CPU holds memory mappings of its code while
  it is cached (about 210 more per batched MuJoCo Warp step program, counted in /proc/self/maps; clearing the caches
  gave them back). Without any release, the whole suite in one process was aborted by XLA late in the run (SIGABRT
  inside a compile or a cache write, in whichever test came late enough, with 7.6 GB resident), and each of those
  tests passed alone: Linux's limit of 65,530 mappings per process (vm.max_map_count) is the suspected cause. A
  later module that needs a released program compiles it again or reads it from the persistent cache."""
  yield
  if _mappings() > MAX_MAPPINGS or _rss_bytes() > MAX_RSS_BYTES:
    _release(program_cache)


def _release(program_cache) -> None:
  """Let go of every compiled program of the process: the session's ``program_cache`` and JAX's caches."""
  import gc

  program_cache.clear()
  jax.clear_caches()
  gc.collect()


#: Modules that read the session's test sweep (``tiny_sweep_run``): one xdist worker runs them all, so that it runs
#: once.
_SWEEP_MODULES = ("test_sweep.py", "test_sharding.py")
#: The modules that take longest on two cores (cold compile cache), started first so that the workers of
#: ``pytest -n 2 --dist loadgroup`` end at about the same time; the rest follow in their usual order.
_FIRST = ("test_warp.py", "test_sweep.py", "test_sharding.py", "test_metrics.py", "test_physics.py", "test_train.py",
          "test_env.py", "test_benchmarks.py", "test_render.py", "test_contact_physics.py")


def pytest_collection_modifyitems(config, items):
  """Each module is one xdist group (``--dist loadgroup``: its module-scoped fixtures are built once, in one worker;
  the sweep modules share one), and the slowest modules come first. Without xdist only the order changes."""
  first = {name: i for i, name in enumerate(_FIRST)}
  items.sort(key=lambda item: first.get(item.path.name, len(first)))  # stable: each module keeps its order
  for item in items:
    name = item.path.name
    item.add_marker(pytest.mark.xdist_group("tiny_sweep" if name in _SWEEP_MODULES else name))
