"""Tests of mjx_grasp.plots and mjx_grasp.report on a synthetic run (no jax, no MuJoCo)."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import numpy as np
import pytest

from mjx_grasp import plots, report, stats

OBJECTS = ("box", "cylinder", "sphere")
P_HOLD = {"eps_delta": 0.8, "eps": 0.7, "delta": 0.72, "beta": 0.35, "normal": 0.82, "binary": 0.78, "none": 0.74}
SEEDS = (3, 4, 5)


def _results(rng):
  cols = {c: [] for c in ("config", "seed", "case_id", "object_type", "wrist_case", "lift_success", "hold_success",
                          "nonfinite", "knocked_retries")}
  for cfg, p in P_HOLD.items():
    for s in SEEDS:
      for i in range(240):
        hold = int(rng.random() < p)
        for k, v in zip(cols, (cfg, s, i, OBJECTS[i // 80], "ABCDEFGH"[i % 8], int(hold or rng.random() < 0.2),
                               hold, int(rng.random() < 0.01), int(rng.random() < 0.03))):
          cols[k].append(v)
  return {k: np.asarray(v) for k, v in cols.items()}


def _episodes(rng):
  cols = {c: [] for c in ("config", "seed", "episode", "object_type", "lift_success", "hold_success", "nonfinite")}
  for cfg, p in P_HOLD.items():
    for s in SEEDS:
      for e in range(90):
        hold = int(rng.random() < p * min(1.0, e / 60))
        for k, v in zip(cols, (cfg, s, e, OBJECTS[rng.integers(3)], hold, hold, 0)):
          cols[k].append(v)
  return {k: np.asarray(v) for k, v in cols.items()}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
  rng = np.random.default_rng(0)
  run_dir = tmp_path_factory.mktemp("run")
  summary = stats.summarize(_results(rng), _episodes(rng))
  figures = plots.make_figures(summary, run_dir / "figures")
  return run_dir, summary, figures


def test_figures_are_nonempty_pngs(run):
  _, _, figures = run
  expected = {f"{kind}_{exp}" for kind in ("test_by_case", "test_overall") for exp in ("reward", "sensing")}
  expected |= {f"train_{exp}_{m}" for exp in ("reward", "sensing") for m in ("hold_success", "lift_success")}
  assert set(figures) == expected
  for path in figures.values():
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    assert len(data) > 10_000, path  # a blank canvas of this size compresses far below this


def test_training_figure_without_curves_still_written(tmp_path):
  empty = {"all": {"a": {"x": [], "mean": [], "se": [], "lower": [], "upper": [], "n_seeds": 0, "window": 30}}}
  path = plots.plot_training_curves(empty, {"a": "a"}, tmp_path / "t.png")
  assert path.is_file() and path.stat().st_size > 0


def _links(text):
  return re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)


def test_report_contents(run):
  run_dir, summary, figures = run
  media = run_dir / "media" / "episode.gif"
  media.parent.mkdir(exist_ok=True)
  media.write_bytes(b"GIF89a")
  info = {"n_seeds": 3, "total_env_steps": 2_000, "device": "CPU (test)", "versions": {"jax": "0.0", "numpy": "x"}}
  path = report.write_report(run_dir, summary, figures, info, media=[("rendered episode", media)])
  assert path == run_dir / "report.md"
  text = path.read_text()
  # The paper's numbers.
  for s in ("83.6", "95.4", "93.1", "62.3", "96.8", "61.3", "+42.9", "+6.6", "3.17e-10", "2.05e-12", "0.223",
            "7.02e-11", "1.31e-46", "≈ 0.0"):
    assert s in text, s
  # This run's numbers, in the report's formats.
  exp = summary["experiments"]["reward"]
  r = exp["rates"]["eps_delta"]["all"]["all"]
  assert f"{100 * r['rate']:.1f} ± {200 * r['se']:.1f}" in text
  rs = exp["rates"]["beta"]["sphere"]["all"]
  assert f"{100 * rs['rate']:.1f} ± {200 * rs['se']:.1f}" in text
  d = exp["differences"]["eps_delta-beta"]
  assert f"{100 * d['diff']:+.1f} ± {200 * d['se']:.1f}" in text
  t = summary["experiments"]["sensing"]["tests"]["normal>binary"]
  assert report.format_pvalue(t["pvalue"]) in text and f"| {t['n']} |" in text
  nf = summary["counts"]["beta"]["n_nonfinite"]
  assert f"| beta | 720 | {nf} |" in text
  # Settings, and the honest note about the run's size.
  assert "CPU (test)" in text and "versions.jax" in text
  assert "Not the paper's protocol" in text and "3 seed(s)" in text and "2,000 env steps" in text
  # Every embedded figure exists relative to the run directory, and every figure is embedded.
  links = _links(text)
  for link in links:
    assert not Path(link).is_absolute() and (run_dir / link).is_file(), link
  assert {Path(p).name for p in figures.values()} <= {Path(link).name for link in links}
  assert "media/episode.gif" in links


def test_report_full_protocol_has_no_size_warning(run, tmp_path):
  _, summary, figures = run
  full = copy.deepcopy(summary)
  full["n_seeds"] = {c: 40 for c in full["n_seeds"]}
  text = report.write_report(tmp_path, full, figures, {"total_env_steps": 25_000}).read_text()
  assert "Not the paper's protocol" not in text and "matches the paper's protocol" in text
  # The steps are unknown: that is itself a gap worth saying.
  assert report.protocol_gaps(full, {}) == ["the number of training steps per model is not recorded"]


def test_report_marks_missing_figure(run, tmp_path):
  _, summary, _ = run
  text = report.write_report(tmp_path, summary, [("ghost", tmp_path / "nope.png")], {}).read_text()
  assert "figure missing" in text and "![ghost]" not in text


def test_format_pvalue():
  assert report.format_pvalue(3.1681e-10) == "3.17e-10"
  assert report.format_pvalue(0.2232) == "0.223"
  assert report.format_pvalue(0.0, paper=True) == "≈ 0.0"
  assert report.format_pvalue(None) == "—"
