"""The study tools that read a finished run (tools/)."""
import csv

import pytest

from mjx_grasp import stats
from tools import case_outcomes

_HEADER = ["config", "seed", "case_id", "object_type", "wrist_case", "hold_success", "lift_success", "end_reason",
           "nonfinite", "invalid"]


def _write(path, rows):
  with open(path, "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(_HEADER)
    w.writerows(rows)


def test_case_outcomes_hand_built(tmp_path):
  rows = []
  for config in ("eps_delta", "none"):
    for seed in range(3):
      rows.append([config, seed, 0, "box", "A", 1, 1, "held", 0, 0])                          # always held
      rows.append([config, seed, 1, "cylinder", "B", 0, 0, "dropped_in_lift", 0, 0])         # always dropped
      held = int(config == "eps_delta" and seed == 0)
      rows.append([config, seed, 2, "cylinder", "C", held, held, "held" if held else "moved_in_refine", 0, 0])
  # A non-finite episode of case 1 that would have read as a success is left out, never scored.
  rows.append(["none", 9, 1, "cylinder", "B", 1, 1, "nonfinite", 1, 0])
  _write(tmp_path / "test_results.csv", rows)
  table = stats.load_table(tmp_path / "test_results.csv")
  r = case_outcomes.case_outcomes(table)
  assert r["always_fail"] == [1]
  assert r["always_succeed"] == [0]
  by_id = {c["case_id"]: c for c in r["cases"]}
  assert by_id[2]["rate"] == {"eps_delta": pytest.approx(1 / 3), "none": 0.0}
  assert by_id[1]["n"] == {"eps_delta": 3, "none": 3}
  assert by_id[1]["fail_reasons"] == {"dropped_in_lift": 6}
  assert by_id[2]["fail_reasons"] == {"moved_in_refine": 5}
  text = case_outcomes.format_table(r, "cylinder")
  assert "| 0 | box" not in text and "- cylinder: 1 of 2 (1)" in text
  assert case_outcomes.main([str(tmp_path), "--json", str(tmp_path / "o.json")]) == 0
  assert (tmp_path / "o.json").is_file()


def test_case_outcomes_bad_input(tmp_path, capsys):
  with pytest.raises(ValueError, match="metric"):
    case_outcomes.case_outcomes({}, "reward")
  with pytest.raises(SystemExit, match="no test results"):
    case_outcomes.main([str(tmp_path)])
  (tmp_path / "test_results.csv").write_text("config,case_id\neps_delta,0\n")
  assert case_outcomes.main([str(tmp_path)]) == 2
  assert "case_outcomes:" in capsys.readouterr().err
