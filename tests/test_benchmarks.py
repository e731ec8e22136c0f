"""Helpers of the benchmark scripts that a test can check without a GPU."""

from __future__ import annotations

import json

from benchmarks import sweep as bench_sweep


def test_sweep_benchmark_keeps_the_models_results(tmp_path):
  row = {"config": "eps_delta", "object_type": "all", "wrist_case": "all", "metric": "hold_success", "rate": 0.5,
         "se": 0.01, "n_valid": 240, "n_nonfinite": 0, "n_invalid": 0, "n_seeds": 2, "per_seed": [0.4, 0.6]}
  by_case = dict(row, wrist_case="A")
  (tmp_path / "stats.json").write_text(json.dumps(
      {"success": {"hold_success": [row, by_case]}, "evaluation": {"n_rows": 480}}))
  got = bench_sweep.run_results(tmp_path)
  assert got["evaluation"] == {"n_rows": 480}
  assert got["success"] == [{k: v for k, v in row.items() if k not in ("wrist_case", "per_seed")}]
  assert bench_sweep.run_results(tmp_path / "missing") == {}


def test_analysis_benchmark_times_the_sweeps_tables(tmp_path):
  from benchmarks import analysis

  assert analysis.main(["--out", str(tmp_path), "--models-per-config", "2", "--cases", "6", "--train-episodes", "50",
                        "--chunks", "3"]) == 0
  got = json.loads((tmp_path / "analysis.json").read_text())
  assert got["test_rows"] == 7 * 2 * 6 and got["train_episodes"] == 50
  assert set(got["best_s"]) >= {"join_test_tables", "join_episode_files", "read_train_episodes", "statistics",
                                "figures", "report"}
  assert abs(got["total_s"] - sum(got["best_s"].values())) < 1e-9
  assert set(got["ratios"]) == {"join_episode_files", "read_train_episodes"} and min(got["ratios"].values()) > 0
  run = tmp_path / "run"
  assert (run / "report.md").is_file() and (run / "stats.json").is_file()
  with open(run / "train_episodes.csv") as f:
    assert sum(1 for _ in f) == 50 + 1


def test_graph_mode_benchmark_records_a_failing_mode_and_goes_on(tmp_path, monkeypatch):
  """A graph mode the stack cannot run (on an H100, "jax" fails in its first call) is recorded with its error; the
  modes after it are still measured and compared."""
  import jax

  from benchmarks import warp_graph

  real, calls = warp_graph.timed, []

  def timed(fn, *args, **kw):
    calls.append(fn)
    if len(calls) == 2:  # the second mode's physics
      raise jax.errors.JaxRuntimeError("INTERNAL: CUDA error: operation not supported")
    return real(fn, *args, **kw)

  monkeypatch.setattr(warp_graph, "timed", timed)
  assert warp_graph.main(["--out", str(tmp_path), "--batch", "2", "--modes", "auto,jax,auto", "--periods", "1"]) == 0
  rows = json.loads((tmp_path / "warp_graph.json").read_text())["rows"]
  assert [(r["mode"], "error" in r) for r in rows] == [("auto", False), ("jax", True), ("auto", False)]
  assert "operation not supported" in rows[1]["error"] and rows[2]["s_per_call"] > 0


def test_sensor_substeps_benchmark_times_both_modes_on_the_same_states(tmp_path):
  """A tiny run of the benchmark under MuJoCo Warp (on the CPU): both modes timed, alternating, with the ratio."""
  import pytest

  pytest.importorskip("warp")
  from benchmarks import sensor_substeps

  # dt 1/120: two physics steps per tick, so "read" still skips the sensors of one of them (MuJoCo Warp on the CPU
  # costs tens of milliseconds per step whatever the batch).
  assert sensor_substeps.main(["--out", str(tmp_path), "--batch", "2", "--warm-periods", "1", "--rounds", "2",
                               "--set", "sim.timestep=1/120"]) == 0
  got = json.loads((tmp_path / "sensor_substeps.json").read_text())
  assert [r["sensor_substeps"] for r in got["rows"]] == ["all", "read"]
  assert all(len(r["calls_s"]) == 2 and r["s_per_period"] == min(r["calls_s"]) > 0 for r in got["rows"])
  all_s, read_s = (r["s_per_period"] for r in got["rows"])
  assert got["read_time_vs_all"] == pytest.approx(read_s / all_s)
  assert 0.0 <= got["acting_share"] <= 1.0 and got["batch"] == 2 and got["impl"] == "warp"


def test_agreement_benchmark_compares_each_implementation_with_mujoco_c(tmp_path):
  """Three cases (a sphere, a cylinder, a box) at dt 1/60 (one physics step per tick: the test checks the benchmark,
  not the physics' accuracy) under MuJoCo C, MuJoCo Warp (on the CPU) and MuJoCo C again: the JSON's structure,
  percentages in [0, 100], the CSV's rows agreeing with the JSON, and MuJoCo C against itself agreeing in full (the
  same outcomes, positions, forces and contact counts)."""
  import csv

  import pytest

  pytest.importorskip("warp")
  from benchmarks import agreement

  assert list(agreement.select_rows(240, "3")) == [0, 120, 239]
  assert agreement.main(["--out", str(tmp_path), "--impls", "warp,c", "--rows", "20,100,200", "--timestep", "1/60",
                         "--squeeze", "paper"]) == 0
  got = json.loads((tmp_path / "agreement.json").read_text())
  s = got["settings"]
  assert s["n_cases"] == 3 and s["reference"] == "c" and s["impls"] == ["warp", "c"]
  assert s["sim"]["timestep"] == pytest.approx(1 / 60) and "impl" not in s["sim"]
  assert [(r["impl"], r["resolved_impl"]) for r in got["runs"]] == [("c", "c"), ("warp", "warp"), ("c", "c")]
  assert all(r["wall_s"] > 0 and r["nonfinite"] == 0 for r in got["runs"])
  assert {"platform", "jax", "mujoco"} <= set(got["info"])
  warp, self_c = got["comparisons"]
  for comp in (warp, self_c):
    g = comp["groups"]
    assert list(g) == ["box", "cylinder", "sphere", "all"]
    assert sum(g[t]["n"] for t in ("box", "cylinder", "sphere")) == g["all"]["n"] == 3
    for cell in g.values():
      for k, v in cell.items():
        if k.endswith("_pct") and v is not None:
          assert 0.0 <= v <= 100.0, (comp["impl"], k, v)
  c_all = self_c["groups"]["all"]
  assert c_all["hold_agreement_pct"] == c_all["end_reason_agreement_pct"] == 100.0
  assert c_all["pos_diff_mm_median"] == c_all["pos_diff_mm_p90"] == 0.0
  assert c_all["n_force"] >= 1 and c_all["grip_force_rel_diff_pct_p90"] == 0.0  # the held cylinder grips
  assert c_all["n_touching"] >= 1 and c_all["same_contact_counts_pct"] == 100.0
  assert c_all["contacts_per_touching_pad"] == c_all["contacts_per_touching_pad_ref"] >= 1.0
  with open(tmp_path / "agreement_cases.csv") as f:
    rows = list(csv.DictReader(f))
  assert [r["impl"] for r in rows] == ["c"] * 3 + ["warp"] * 3 + ["c"] * 3
  assert {r["case_id"] for r in rows} == {"20", "100", "200"}
  ref = {r["case_id"]: r for r in rows[:3]}
  same = [r["hold_success"] == ref[r["case_id"]]["hold_success"] for r in rows[3:6]]
  assert warp["groups"]["all"]["hold_agreement_pct"] == pytest.approx(100.0 * sum(same) / 3, abs=0.05)
  assert all(float(r["pos_diff_mm"]) >= 0.0 and int(r["same_hold"]) == s_ for r, s_ in zip(rows[3:6], same))


def test_warp_step_arena_serves_a_recorded_steps_arrays_in_order():
  """benchmarks.warp_step's ``Arena``: in replay the same requests get the recorded arrays back (zeroed or filled as
  asked), a request that differs is allocated anew and counted, and Warp's own functions come back on exit."""
  import numpy as np
  import pytest

  wp = pytest.importorskip("warp")
  from benchmarks.warp_step import Arena

  orig = {n: getattr(wp, n) for n in Arena.NAMES}
  with Arena() as arena:
    assert all(getattr(wp, n) is not orig[n] for n in Arena.NAMES)
    arena.start("record")
    a, b = wp.zeros((3, 2), dtype=float, device="cpu"), wp.full(4, 2.0, dtype=float, device="cpu")
    c = wp.empty(shape=(5,), dtype=int, device="cpu")
    a.fill_(7.0)
    arena.start("replay")
    a2, b2 = wp.zeros((3, 2), dtype=float, device="cpu"), wp.full(4, 3.0, dtype=float, device="cpu")
    c2 = wp.empty(shape=(6,), dtype=int, device="cpu")
    assert a2 is a and b2 is b and c2 is not c and arena.misses == 1 and len(arena.recorded) == 3
    np.testing.assert_array_equal(a2.numpy(), 0.0)
    np.testing.assert_array_equal(b2.numpy(), 3.0)
  assert all(getattr(wp, n) is orig[n] for n in Arena.NAMES)


def test_warp_step_puts_each_kernel_of_both_routes_side_by_side():
  """benchmarks.warp_step's per-kernel table: every name of either route, its time in each (0 where a route has no
  such launch), the largest difference first."""
  from benchmarks.warp_step import kernels_side_by_side

  warp = [{"name": "a", "ms": 1.0, "count": 2}, {"name": "b", "ms": 0.5, "count": 1}]
  jax_ = [{"name": "a", "ms": 1.1, "count": 2}, {"name": "c", "ms": 0.7, "count": 3}]
  rows = kernels_side_by_side(warp, jax_)
  assert [r["name"] for r in rows] == ["c", "b", "a"]
  assert rows[0] == {"name": "c", "warp_ms": 0.0, "jax_ms": 0.7, "warp_count": 0, "jax_count": 3}
  assert rows[1]["jax_ms"] == 0.0 and rows[1]["warp_count"] == 1
