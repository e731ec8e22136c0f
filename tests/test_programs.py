"""The compiled programs of a sweep live in caches their callers own (no module keeps any)."""

from __future__ import annotations

import ast
from pathlib import Path

from mjx_grasp.study import plan
from mjx_grasp.study.programs import ProgramCache

PACKAGE = Path(__file__).resolve().parents[1] / "mjx_grasp"


def test_a_cache_builds_once_per_key_and_caches_are_independent():
  cfg = plan.group_key(plan.build_config("eps_delta", ["sac.hidden_layers=(8,8)"]))
  a, b = ProgramCache(), ProgramCache()
  progs = a.programs(cfg)
  assert a.programs(cfg) is progs
  assert b.programs(cfg) is not progs
  assert a.get("k", lambda: 1) == 1 and a.get("k", lambda: 2) == 1
  a.clear()
  assert a.get("k", lambda: 2) == 2 and a.programs(cfg) is not progs


def test_builds_of_different_keys_run_at_once_and_one_key_builds_once():
  import threading

  cache, started, release, calls = ProgramCache(), threading.Event(), threading.Event(), []

  def slow():
    calls.append("slow")
    started.set()
    release.wait(10)
    return "slow"

  worker = threading.Thread(target=lambda: cache.get("a", slow))
  worker.start()
  assert started.wait(10)
  # While "a" builds, another key builds at once (a lock held over every build would block here).
  assert cache.get("b", lambda: "fast") == "fast"
  waiter = threading.Thread(target=lambda: calls.append(cache.get("a", lambda: "again")))
  waiter.start()
  release.set()
  worker.join(10)
  waiter.join(10)
  assert calls == ["slow", "slow"] and cache.get("a", lambda: "x") == "slow"


def test_no_module_keeps_programs():
  # A module-level dict or list named like a cache (the sweep's and the rendering's programs were such) is state
  # that outlives every caller; the programs now live in ProgramCache objects.
  found = []
  for path in PACKAGE.rglob("*.py"):
    for node in ast.parse(path.read_text()).body:
      targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
      value = getattr(node, "value", None)
      if isinstance(value, (ast.Dict, ast.List)) and not (value.keys if isinstance(value, ast.Dict) else value.elts):
        found += [f"{path.name}:{t.id}" for t in targets if isinstance(t, ast.Name)]
  assert not found, f"module-level empty containers (caches?): {found}"
