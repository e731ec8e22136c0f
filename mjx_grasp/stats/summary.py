"""stats.json: everything the plots and the report need, as strict JSON."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from mjx_grasp.stats.curves import training_curves
from mjx_grasp import specs
from mjx_grasp.specs import Study
from mjx_grasp.stats.paper import experiment_stats, study_differences, study_experiments, study_tests
from mjx_grasp.stats.rates import failure_counts, success_table
from mjx_grasp.stats.tables import configs_of


def summarize(results: Mapping[str, np.ndarray], episodes: Mapping[str, np.ndarray] | None = None,
              experiments: Mapping[str, Mapping[str, str]] | None = None,
              tests: Mapping[str, Iterable[tuple[str, str]]] | None = None,
              differences: Mapping[str, Iterable[tuple[str, str]]] | None = None,
              window: int = 30, study: Study = specs.PAPER_STUDY) -> dict[str, Any]:
  """Everything the plots and the report need, as a JSON-ready dict (see :func:`to_jsonable`).

  Args:
    results: test-results table.
    episodes: training-episodes table, or None to skip training curves.
    experiments: ``{experiment name: {label: config}}``; default the study's experiments by stats key.
    tests: ``{experiment name: (a, b) pairs}``; default the study's.
    differences: ``{experiment name: (a, b) pairs}``; default the study's.
    window: moving-average kernel size for training curves.
    study: the study whose experiments, tests and differences the defaults are (default: the paper's).

  Returns:
    Dict with keys configs, n_seeds ({config: seeds with test rows}), n_cases ({config: distinct case ids}),
    success ({"hold_success": rows, "lift_success": rows} of :func:`success_table`), counts
    (:func:`failure_counts`), experiments ({name: :func:`experiment_stats`}), training (:func:`training_curves`
    output or None), window.
  """
  experiments = study_experiments(study) if experiments is None else experiments
  tests = study_tests(study) if tests is None else tests
  differences = study_differences(study) if differences is None else differences
  configs = configs_of(results)
  cfg = np.asarray(results["config"]).astype(str)
  out: dict[str, Any] = {
      "configs": configs,
      "n_seeds": {c: int(len(np.unique(np.asarray(results["seed"])[cfg == c]))) for c in configs},
      "n_cases": {c: int(len(np.unique(np.asarray(results["case_id"])[cfg == c]))) for c in configs},
      "success": {m: success_table(results, m) for m in ("hold_success", "lift_success") if m in results},
      "counts": failure_counts(results),
      "experiments": {name: experiment_stats(results, exp, tests.get(name, ()), differences.get(name, ()))
                      for name, exp in experiments.items()},
      "training": None,
      "window": window,
  }
  if episodes is not None:
    out["training"] = training_curves(episodes, window=window)
  return to_jsonable(out)


def to_jsonable(obj: Any) -> Any:
  """Convert numpy arrays/scalars to lists/Python numbers and NaN/inf to None, recursively (strict JSON)."""
  if isinstance(obj, Mapping):
    return {str(k): to_jsonable(v) for k, v in obj.items()}
  if isinstance(obj, (list, tuple)):
    return [to_jsonable(v) for v in obj]
  if isinstance(obj, np.ndarray):
    return [to_jsonable(v) for v in obj.tolist()]
  if isinstance(obj, (np.bool_, bool)):
    return bool(obj)
  if isinstance(obj, (np.integer, int)):
    return int(obj)
  if isinstance(obj, (np.floating, float)):
    v = float(obj)
    return v if math.isfinite(v) else None
  if isinstance(obj, np.str_):
    return str(obj)
  return obj


def write_stats_json(stats: Mapping[str, Any], path: str | os.PathLike) -> None:
  """Write a :func:`summarize` dict as strict JSON (no NaN literals)."""
  with open(path, "w") as f:
    json.dump(to_jsonable(stats), f, indent=1, allow_nan=False)
