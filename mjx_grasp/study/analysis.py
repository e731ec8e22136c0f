"""Statistics, figures and the report of a finished run's tables.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from mjx_grasp.results import RunDir
from mjx_grasp.study.plan import SweepSpec


def _count_flag(table: dict[str, np.ndarray], name: str) -> int:
  return int(np.asarray(table[name]).astype(bool).sum()) if name in table else 0


def experiments_of(spec: SweepSpec) -> dict[str, dict[str, str]]:
  """The stats experiments of a run: ``{stats key: {label: config}}`` of its study's experiments, restricted to
  configurations run."""
  out = {}
  for name in spec.experiments:
    experiment = spec.study.experiments[name]
    labels = {lab: c for lab, c in experiment.labels.items() if c in spec.configs}
    if labels:
      out[experiment.stats_key] = labels
  # An experiment of one framework compares nothing; keep those only when no experiment has two.
  if any(len(v) >= 2 for v in out.values()):
    out = {k: v for k, v in out.items() if len(v) >= 2}
  return out


def write_analysis(run: RunDir, spec: SweepSpec, config_info: dict[str, Any], say: Callable[[str], None]
                   ) -> dict[str, Any]:
  """stats.json, figures and report.md from the run's CSV tables."""
  from mjx_grasp import plots, report, stats

  # stats leaves out the rows that are no policy outcome (nonfinite, invalid) itself; here they are only counted.
  all_results = stats.load_test_results(run.test_results_path)
  episodes = stats.load_train_episodes(run.train_episodes_path)
  n_invalid, n_invalid_train = _count_flag(all_results, "invalid"), _count_flag(episodes, "invalid")
  n = max(len(all_results["config"]), 1)
  retries = np.asarray(all_results.get("knocked_retries", np.zeros(n)))
  evaluation = {
      "n_rows": int(len(all_results["config"])),
      "fraction_knocked_retry": float(np.mean(retries > 0)) if len(retries) else 0.0,
      "fraction_nonfinite": float(np.mean(np.asarray(all_results["nonfinite"]).astype(bool))),
      # Of them, MuJoCo Warp buffer overflows (sim.warp_contacts_per_world / warp_constraints_per_world too small).
      "fraction_overflow": float(np.mean(np.asarray(all_results.get("overflow", np.zeros(n))).astype(bool))),
      "fraction_invalid": n_invalid / n,
      "fraction_unfinished": (float(np.mean(1 - np.asarray(all_results["finished"])))
                              if "finished" in all_results else 0.0),
      "n_invalid_excluded": n_invalid,
      "n_invalid_training_episodes_excluded": n_invalid_train,
  }
  summary = stats.summarize(all_results, episodes, experiments=experiments_of(spec), study=spec.study)
  summary["evaluation"] = evaluation
  summary["end_reasons"] = stats.end_reasons(all_results)
  summary["run"] = config_info
  stats.write_stats_json(summary, run.stats_path)
  figures = plots.make_figures(summary, run.figures_dir, episodes=episodes)
  info = dict(config_info)
  info["test cases needing a knocked-over retry"] = f"{100 * evaluation['fraction_knocked_retry']:.1f}%"
  info["test cases ending non-finite (excluded)"] = f"{100 * evaluation['fraction_nonfinite']:.1f}%"
  if evaluation["fraction_overflow"]:
    info["of them, MuJoCo Warp buffer overflows"] = f"{100 * evaluation['fraction_overflow']:.1f}%"
  info["test cases knocked over on every retry (invalid, excluded)"] = f"{100 * evaluation['fraction_invalid']:.1f}%"
  report.write_report(run.path, summary, figures, info, study=spec.study)
  say(f"wrote {run.stats_path.name}, {len(figures)} figures and {run.report_path.name}")
  return summary
