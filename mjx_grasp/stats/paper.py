"""A study's experiments, tests and reference numbers (the paper's by default), and the statistics of an
experiment: one-sided paired t-tests and point differences of success rates."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import scipy.stats

from mjx_grasp import specs
from mjx_grasp.specs import Study
from mjx_grasp.stats.rates import rate_row, success_table
from mjx_grasp.stats.tables import check_columns, configs_of, unscored


def study_experiments(study: Study = specs.PAPER_STUDY) -> dict[str, dict[str, str]]:
  """``{stats key: {label: config name}}`` of the study's experiments."""
  return {e.stats_key: dict(e.labels) for e in study.experiments.values()}


def study_tests(study: Study = specs.PAPER_STUDY) -> dict[str, tuple[tuple[str, str], ...]]:
  """``{stats key: (a, b) label pairs}`` of the one-sided paired t-tests "mu_a > mu_b" of the study's experiments."""
  return {e.stats_key: e.tests for e in study.experiments.values()}


def study_differences(study: Study = specs.PAPER_STUDY) -> dict[str, tuple[tuple[str, str], ...]]:
  """``{stats key: (a, b) label pairs}`` of the point differences "a - b" of overall hold success."""
  return {e.stats_key: e.differences for e in study.experiments.values()}


# The paper's study as module tables (public names; every function here takes the study instead).
#: The paper's experiments, tests and numbers, from its spec (``experiments/paper.toml``, :mod:`mjx_grasp.specs`).
#: Experiments by stats key ("reward", "sensing"): label -> config name of this project's sweep.
EXPERIMENTS: dict[str, dict[str, str]] = study_experiments(specs.PAPER_STUDY)
REWARD_EXPERIMENT: dict[str, str] = EXPERIMENTS["reward"]
SENSING_EXPERIMENT: dict[str, str] = EXPERIMENTS["sensing"]
#: One-sided paired t-tests of the paper (Tables II and III), as (a, b) experiment labels for "mu_a > mu_b".
PAPER_TESTS: dict[str, tuple[tuple[str, str], ...]] = study_tests(specs.PAPER_STUDY)
#: Point differences of overall hold success the paper states in its text, as (a, b) labels for "a - b".
PAPER_DIFFERENCES: dict[str, tuple[tuple[str, str], ...]] = study_differences(specs.PAPER_STUDY)
#: The paper's numbers (Koenig et al., IROS 2022, Sec. V; SPEC §9), in percent. ``None`` where the paper gives none.
#: Keys of ``hold_success`` and ``differences`` use the experiment labels above ("full" is the eps_delta models).
PAPER: dict[str, Any] = dict(specs.PAPER_STUDY.paper)


def _keyed(results: Mapping[str, np.ndarray], config: str, metric: str) -> dict[tuple[int, str], tuple[float, bool]]:
  """``{(seed, case_id): (outcome, nonfinite)}`` for one configuration; duplicate keys are an error."""
  cfg = np.asarray(results["config"]).astype(str)
  m = cfg == config
  seed = np.asarray(results["seed"])[m]
  case_id = np.asarray(results["case_id"])[m]
  y = np.asarray(results[metric])[m].astype(np.float64)
  nf = unscored(results)[m]
  out: dict[tuple[int, str], tuple[float, bool]] = {}
  for k, cid, v, bad in zip(seed, case_id, y, nf):
    key = (int(k), str(cid))
    if key in out:
      raise ValueError(f"config {config!r}: duplicate row for (seed, case_id) = {key}")
    out[key] = (float(v), bool(bad))
  return out


def paired_ttest(results: Mapping[str, np.ndarray], a: str, b: str, metric: str = "hold_success"
                 ) -> dict[str, Any]:
  """One-sided paired t-test of "mean outcome of config a > config b" on per-grasp outcomes.

  As the original analysis (OI §5.4): ``scipy.stats.ttest_rel(x, y, alternative="greater")`` on the binary
  per-grasp outcome vectors. Unlike the original, which paired rows by their order in concatenated files, pairs
  are matched explicitly by ``(seed, case_id)``; keys present in only one configuration are left out and counted,
  and pairs where either grasp is nonfinite or invalid are dropped.

  Args:
    results: test-results table (needs config, seed, case_id, metric; nonfinite optional).
    a: configuration whose mean is hypothesised greater.
    b: the other configuration.
    metric: outcome column.

  Returns:
    Dict with a, b, metric, statistic, pvalue, n (pairs used), mean_a, mean_b, mean_diff (mean of a - b over the
    pairs used), n_dropped_nonfinite, n_unmatched. statistic/pvalue are NaN with fewer than 2 pairs or when every
    difference is equal (scipy's convention for a zero-variance difference).

  Raises:
    ValueError: a configuration has two rows with the same (seed, case_id).
  """
  check_columns(results, ("config", "seed", "case_id", metric), "paired_ttest")
  xa, xb = _keyed(results, a, metric), _keyed(results, b, metric)
  common = sorted(set(xa) & set(xb))  # sorted: the result must not depend on row order
  n_unmatched = len(set(xa) ^ set(xb))
  kept = [k for k in common if not (xa[k][1] or xb[k][1])]
  x = np.array([xa[k][0] for k in kept], dtype=np.float64)
  y = np.array([xb[k][0] for k in kept], dtype=np.float64)
  if len(kept) >= 2:
    with np.errstate(invalid="ignore", divide="ignore"):
      res = scipy.stats.ttest_rel(x, y, alternative="greater")
    statistic, pvalue = float(res.statistic), float(res.pvalue)
  else:
    statistic = pvalue = math.nan
  return {
      "a": a, "b": b, "metric": metric,
      "statistic": statistic, "pvalue": pvalue, "n": len(kept),
      "mean_a": float(x.mean()) if len(kept) else math.nan,
      "mean_b": float(y.mean()) if len(kept) else math.nan,
      "mean_diff": float((x - y).mean()) if len(kept) else math.nan,
      "n_dropped_nonfinite": len(common) - len(kept),
      "n_unmatched": n_unmatched,
  }


def _overall_row(results: Mapping[str, np.ndarray], config: str, metric: str) -> dict[str, Any] | None:
  """Rate statistics of one configuration over all its grasps; None if it has no rows."""
  m = np.asarray(results["config"]).astype(str) == config
  if not m.any():
    return None
  return rate_row(np.asarray(results["seed"])[m], np.asarray(results[metric])[m], unscored(results)[m])


def rate_difference(results: Mapping[str, np.ndarray], a: str, b: str, metric: str = "hold_success"
                    ) -> dict[str, Any]:
  """Overall success rate of config a minus config b, with a paired standard error across seeds.

  The difference is ``rate(a) - rate(b)`` with each rate as in :func:`success_table` (all objects and cases). Its
  ``se`` pairs the per-seed rates by seed id (seeds present in both), since seed k of every configuration shares
  its key.

  Returns:
    Dict with a, b, metric, rate_a, rate_b, diff, se (NaN with < 2 common seeds), n_common_seeds.
  """
  ra, rb = _overall_row(results, a, metric), _overall_row(results, b, metric)
  if ra is None or rb is None:
    return {"a": a, "b": b, "metric": metric, "rate_a": math.nan if ra is None else ra["rate"],
            "rate_b": math.nan if rb is None else rb["rate"], "diff": math.nan, "se": math.nan,
            "n_common_seeds": 0}
  pa, pb = dict(zip(ra["seeds"], ra["per_seed"])), dict(zip(rb["seeds"], rb["per_seed"]))
  common = sorted(set(pa) & set(pb))
  d = np.array([pa[k] - pb[k] for k in common])
  return {"a": a, "b": b, "metric": metric, "rate_a": ra["rate"], "rate_b": rb["rate"],
          "diff": ra["rate"] - rb["rate"],
          "se": float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan,
          "n_common_seeds": len(common)}


def experiment_stats(results: Mapping[str, np.ndarray], experiment: Mapping[str, str],
                     tests: Iterable[tuple[str, str]] = (), differences: Iterable[tuple[str, str]] = (),
                     metric: str = "hold_success") -> dict[str, Any]:
  """Success rates, t-tests and point differences of one experiment.

  Args:
    results: test-results table.
    experiment: ``{label: config name}``; labels missing from the data are listed in ``missing``.
    tests: (a, b) label pairs for one-sided paired t-tests "a > b".
    differences: (a, b) label pairs for "rate(a) - rate(b)".
    metric: outcome column.

  Returns:
    Dict with ``configs`` (the mapping), ``missing`` (labels without data), ``rates``
    (``{label: {object_type: {wrist_case: rate row}}}`` with "all" marginals), ``tests``
    (``{"a>b": paired_ttest result + labels}``) and ``differences`` (``{"a-b": rate_difference result}``).
    Tests and differences involving a missing label are omitted.
  """
  present = set(configs_of(results))
  labels = [lab for lab, c in experiment.items() if c in present]
  missing = [lab for lab, c in experiment.items() if c not in present]
  table = success_table(results, metric, configs=[experiment[lab] for lab in labels])
  rates: dict[str, dict[str, dict[str, dict]]] = {}
  for lab in labels:
    per = rates.setdefault(lab, {})
    for r in table:
      if r["config"] == experiment[lab]:
        per.setdefault(r["object_type"], {})[r["wrist_case"]] = r
  out_tests = {}
  for a, b in tests:
    if a in labels and b in labels:
      out_tests[f"{a}>{b}"] = {"label_a": a, "label_b": b,
                               **paired_ttest(results, experiment[a], experiment[b], metric)}
  out_diffs = {}
  for a, b in differences:
    if a in labels and b in labels:
      out_diffs[f"{a}-{b}"] = {"label_a": a, "label_b": b,
                               **rate_difference(results, experiment[a], experiment[b], metric)}
  return {"configs": dict(experiment), "labels": labels, "missing": missing, "metric": metric, "rates": rates,
          "tests": out_tests, "differences": out_diffs}
