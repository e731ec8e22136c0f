"""Shared test setup: JAX's persistent compilation cache and a small shared scene."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import pytest

_CACHE = os.environ.get("MJX_GRASP_JAX_CACHE", str(Path(__file__).resolve().parents[1] / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

SHARED = Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture(scope="session")
def paper_cases_path() -> Path:
  path = SHARED / "data" / "paper_test_cases.csv"
  if not path.exists():
    pytest.skip("../shared/data/paper_test_cases.csv is not present")
  return path
