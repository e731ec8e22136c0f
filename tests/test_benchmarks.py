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
