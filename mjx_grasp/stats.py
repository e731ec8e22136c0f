"""Statistics of a sweep: success tables, paired t-tests and smoothed training curves (numpy/scipy only).

Every function here works on a *table*: a ``dict[str, np.ndarray]`` of equally long columns, as read by
:func:`load_table` from the long-format CSV files the sweep writes. Names (configurations, object types, wrist
cases) are taken from the data as plain strings, so arbitrary configuration names work; an *experiment* is a
mapping ``label -> config name`` (e.g. ``{"full": "eps_delta", "normal": "normal", ...}``).

Conventions:
  * Success rates are fractions in [0, 1]; differences between rates are fractions too (the report prints
    percentage points). :data:`PAPER` holds the paper's numbers in percent, as printed in the paper.
  * Rows flagged ``nonfinite`` (the physics state blew up) or ``invalid`` (the object was knocked over on every
    retry) are never scored: they are excluded from success rates
    and t-tests and counted separately.
  * A rate's ``se`` is the standard error across seeds of the per-seed rates (the paper's "+-2 standard errors"
    over 40 models); ``se_grasp`` is the binomial standard error over all grasps, which is what the paper's seaborn
    bootstrap error bars approximate (OI §5.4).

This module imports only numpy, scipy and the spec reader (no jax), so results can be analysed without jax or MuJoCo installed.
"""

from __future__ import annotations

import csv
import gc
import gzip
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import scipy.stats

from mjx_grasp import specs

Table = dict[str, np.ndarray]

#: Columns a test-results table must have (one row per (config, seed, case)).
TEST_REQUIRED_COLUMNS: tuple[str, ...] = (
    "config", "seed", "case_id", "object_type", "wrist_case", "lift_success", "hold_success", "nonfinite")
#: Columns of ``test_results.csv`` that the statistics read; those not required are optional here (the sweep writes
#: more: ``sweep.TEST_KEY_COLUMNS`` and ``evaluate.records``).
TEST_READ_COLUMNS: tuple[str, ...] = (
    "config", "reward", "sensing", "seed", "case_id", "object_type", "wrist_case", "lift_success", "hold_success",
    "episode_length", "nonfinite", "knocked_retries", "final_epsilon_f", "final_epsilon_tau", "final_delta")
#: Columns a training-episodes table must have (one row per finished training episode).
TRAIN_REQUIRED_COLUMNS: tuple[str, ...] = ("config", "seed", "episode", "object_type", "hold_success")
#: Columns of ``train_episodes.csv`` that the statistics read (the sweep writes more: ``sweep.TRAIN_COLUMNS``).
TRAIN_READ_COLUMNS: tuple[str, ...] = (
    "config", "seed", "episode", "env_step", "object_type", "lift_success", "hold_success", "return", "nonfinite")

#: Columns always read as strings, even when every value looks like a number.
_STRING_COLUMNS = frozenset({"config", "reward", "sensing", "object_type", "wrist_case"})

#: Label used for "all object types" / "all wrist cases" in aggregated rows.
ALL = "all"

#: The paper's experiments, tests and numbers, from its spec (``experiments/paper.toml``, :mod:`mjx_grasp.specs`).
#: Experiments by stats key ("reward", "sensing"): label -> config name of this project's sweep.
EXPERIMENTS: dict[str, dict[str, str]] = {e.stats_key: dict(e.labels) for e in specs.PAPER_STUDY.experiments.values()}
REWARD_EXPERIMENT: dict[str, str] = EXPERIMENTS["reward"]
SENSING_EXPERIMENT: dict[str, str] = EXPERIMENTS["sensing"]
#: One-sided paired t-tests of the paper (Tables II and III), as (a, b) experiment labels for "mu_a > mu_b".
PAPER_TESTS: dict[str, tuple[tuple[str, str], ...]] = {
    e.stats_key: e.tests for e in specs.PAPER_STUDY.experiments.values()}
#: Point differences of overall hold success the paper states in its text, as (a, b) labels for "a - b".
PAPER_DIFFERENCES: dict[str, tuple[tuple[str, str], ...]] = {
    e.stats_key: e.differences for e in specs.PAPER_STUDY.experiments.values()}
#: The paper's numbers (Koenig et al., IROS 2022, Sec. V; SPEC §9), in percent. ``None`` where the paper gives none.
#: Keys of ``hold_success`` and ``differences`` use the experiment labels above ("full" is the eps_delta models).
PAPER: dict[str, Any] = dict(specs.PAPER_STUDY.paper)


# ----------------------------------------------------------------------------------------------------------------
# Tables
# ----------------------------------------------------------------------------------------------------------------


def _convert_column(name: str, values: Sequence[str]) -> np.ndarray:
  """Parse one CSV column: int64 if every value is an integer, else float64 if numeric, else str."""
  if name in _STRING_COLUMNS:
    return np.asarray(values, dtype=str)
  try:
    return np.asarray([int(v) for v in values], dtype=np.int64)
  except ValueError:
    pass
  try:
    # Empty fields become NaN so a missing final metric does not turn a whole column into strings.
    return np.asarray([float(v) if v.strip() != "" else math.nan for v in values], dtype=np.float64)
  except ValueError:
    return np.asarray(values, dtype=str)


def load_table(path: str | os.PathLike, required: Iterable[str] = ()) -> Table:
  """Read a long-format CSV file into a columnar table.

  Args:
    path: CSV file with a header row (gzip-compressed when the name ends in ``.gz``).
    required: column names that must be present.

  Returns:
    ``{column: (n_rows,) array}``; integer columns are int64, other numeric columns float64, the rest str.

  Raises:
    ValueError: a required column is missing or a row has the wrong number of fields.
  """
  # A protocol's table is millions of small objects without reference cycles; the cyclic collector would scan them
  # again and again as they are made (more than half the time of reading 345,000 training episodes).
  collecting = gc.isenabled()
  gc.disable()
  try:
    table = _read_columns(path)
  finally:
    if collecting:
      gc.enable()
  _check_columns(table, required, str(path))
  return table


def _read_columns(path: str | os.PathLike) -> Table:
  opener = gzip.open if str(path).endswith(".gz") else open
  with opener(path, "rt", newline="") as f:
    reader = csv.reader(f)
    try:
      header = next(reader)
    except StopIteration:
      raise ValueError(f"{path}: empty file, expected a header row") from None
    rows = list(reader)
  header = [h.strip() for h in header]
  for i, row in enumerate(rows):
    if len(row) != len(header):
      raise ValueError(f"{path}: row {i + 2} has {len(row)} fields, header has {len(header)}")
  columns = list(zip(*rows)) if rows else [()] * len(header)
  return {name: _convert_column(name, list(col)) for name, col in zip(header, columns)}


def _check_columns(table: Mapping[str, np.ndarray], required: Iterable[str], where: str) -> None:
  missing = [c for c in required if c not in table]
  if missing:
    raise ValueError(f"{where}: missing columns {missing}; has {sorted(table)}")


def load_test_results(path: str | os.PathLike) -> Table:
  """Read ``test_results.csv`` (columns :data:`TEST_READ_COLUMNS`; :data:`TEST_REQUIRED_COLUMNS` must be present)."""
  return load_table(path, TEST_REQUIRED_COLUMNS)


def end_reasons(results: Table) -> dict[str, Any]:
  """Why the test episodes ended, per configuration and object type: ``{config: {object_type: {"n": ...,
  "reasons": {reason: count}, "hold_slip_mm_median": median in-hand slip of the held episodes (None if none)}}}``,
  object type "all" included. Empty for results without an ``end_reason`` column (runs before it existed)."""
  if "end_reason" not in results:
    return {}
  cfg = np.asarray(results["config"]).astype(str)
  obj = np.asarray(results["object_type"]).astype(str)
  reason = np.asarray(results["end_reason"]).astype(str)
  slip = np.asarray(results.get("hold_slip_mm", np.full(len(cfg), np.nan)), dtype=np.float64)
  out: dict[str, Any] = {}
  for c in dict.fromkeys(cfg.tolist()):
    out[c] = {}
    for o in [*dict.fromkeys(obj[cfg == c].tolist()), ALL]:
      sel = (cfg == c) & ((obj == o) if o != ALL else True)
      names, counts = np.unique(reason[sel], return_counts=True)
      held = sel & (reason == "held") & np.isfinite(slip)
      out[c][o] = {"n": int(sel.sum()), "reasons": {str(k): int(v) for k, v in zip(names, counts)},
                   "hold_slip_mm_median": float(np.median(slip[held])) if held.any() else None}
  return out


def load_train_episodes(path: str | os.PathLike) -> Table:
  """Read ``train_episodes.csv`` (columns :data:`TRAIN_READ_COLUMNS`; :data:`TRAIN_REQUIRED_COLUMNS` must be present)."""
  return load_table(path, TRAIN_REQUIRED_COLUMNS)


def save_table(table: Mapping[str, np.ndarray], path: str | os.PathLike) -> None:
  """Write a columnar table as CSV (column order as in the mapping); floats keep full precision."""
  names = list(table)
  n = num_rows(table)
  with open(path, "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(names)
    cols = [np.asarray(table[c]) for c in names]
    for i in range(n):
      writer.writerow([repr(float(c[i])) if c.dtype.kind == "f" else str(c[i]) for c in cols])


def num_rows(table: Mapping[str, np.ndarray]) -> int:
  """Number of rows; raises ValueError if columns differ in length."""
  lengths = {len(np.asarray(v)) for v in table.values()}
  if len(lengths) > 1:
    raise ValueError(f"columns differ in length: { {k: len(np.asarray(v)) for k, v in table.items()} }")
  return lengths.pop() if lengths else 0


def select(table: Mapping[str, np.ndarray], mask: np.ndarray) -> Table:
  """Rows of ``table`` where the boolean ``mask`` is true."""
  return {k: np.asarray(v)[mask] for k, v in table.items()}


def _flag(table: Mapping[str, np.ndarray], name: str) -> np.ndarray:
  """Boolean flag column per row (all false if the column is absent)."""
  if name in table:
    return np.asarray(table[name]).astype(bool)
  return np.zeros(num_rows(table), dtype=bool)


def _nonfinite(table: Mapping[str, np.ndarray]) -> np.ndarray:
  """Rows that are no policy outcome: a non-finite physics state, or ``invalid`` (knocked over on every retry)."""
  return _flag(table, "nonfinite") | _flag(table, "invalid")


def _ordered(values: np.ndarray, order: Sequence[str] | None = None) -> list[str]:
  """Distinct values, in ``order`` where given (absent ones dropped), else sorted (row order must not matter)."""
  present = {str(v) for v in np.unique(values)} if len(values) else set()
  if order is not None:
    return [v for v in order if v in present]
  return sorted(present)


def configs_of(table: Mapping[str, np.ndarray]) -> list[str]:
  """Sorted configuration names present in a table."""
  return _ordered(np.asarray(table["config"]))


# ----------------------------------------------------------------------------------------------------------------
# Success rates
# ----------------------------------------------------------------------------------------------------------------


def _rate_row(seed: np.ndarray, success: np.ndarray, nonfinite: np.ndarray, invalid: np.ndarray | None = None
              ) -> dict[str, Any]:
  """Success statistics of one group of grasps.

  Args:
    seed: (n,) seed id per grasp.
    success: (n,) 0/1 outcome per grasp.
    nonfinite: (n,) bool, grasps to exclude (non-finite or invalid).
    invalid: (n,) bool, the invalid ones among them (counted apart), or None.

  Returns:
    Dict with n_grasps, n_valid, n_nonfinite, n_seeds, rate (mean over seeds of per-seed rates), se (standard error
    of the per-seed rates, NaN with one seed), pooled (successes / valid grasps), se_grasp (binomial SE of pooled),
    seeds and per_seed (the per-seed rates).
  """
  valid = ~nonfinite
  n_invalid = int(invalid.sum()) if invalid is not None else 0
  s, y = seed[valid], success[valid].astype(np.float64)
  seeds = np.unique(s)
  # Per-seed rates; a seed with no valid grasp in the group has no rate and is left out of the mean.
  per_seed = np.array([y[s == k].mean() for k in seeds], dtype=np.float64)
  n_valid = int(valid.sum())
  pooled = float(y.mean()) if n_valid else math.nan
  return {
      "n_grasps": int(len(seed)),
      "n_valid": n_valid,
      "n_nonfinite": int(nonfinite.sum()) - n_invalid,
      "n_invalid": n_invalid,
      "n_seeds": int(len(seeds)),
      "rate": float(per_seed.mean()) if len(per_seed) else math.nan,
      "se": float(per_seed.std(ddof=1) / math.sqrt(len(per_seed))) if len(per_seed) > 1 else math.nan,
      "pooled": pooled,
      "se_grasp": float(math.sqrt(pooled * (1.0 - pooled) / n_valid)) if n_valid else math.nan,
      "seeds": [int(k) for k in seeds],
      "per_seed": [float(v) for v in per_seed],
  }


def success_table(results: Mapping[str, np.ndarray], metric: str = "hold_success",
                  configs: Sequence[str] | None = None) -> list[dict[str, Any]]:
  """Success rates by config x object type x wrist case, with every marginal.

  For each configuration there is one row per (object_type, wrist_case) in
  ``({"all"} + object types) x ({"all"} + wrist cases)``; ``"all"`` aggregates over that key. Rates are means over
  seeds of the per-seed success fraction over the group's valid (finite) grasps.

  Args:
    results: test-results table (:data:`TEST_REQUIRED_COLUMNS`).
    metric: outcome column, ``"hold_success"`` or ``"lift_success"``.
    configs: configurations to include, in this order; default all present, sorted.

  Returns:
    List of dicts with keys config, object_type, wrist_case, metric and those of the rate statistics
    (n_grasps, n_valid, n_nonfinite, n_seeds, rate, se, pooled, se_grasp, seeds, per_seed).
  """
  _check_columns(results, ("config", "seed", "object_type", "wrist_case", metric), "success_table")
  cfg = np.asarray(results["config"]).astype(str)
  obj = np.asarray(results["object_type"]).astype(str)
  case = np.asarray(results["wrist_case"]).astype(str)
  seed = np.asarray(results["seed"])
  success = np.asarray(results[metric])
  nonfinite = _nonfinite(results)
  invalid = _flag(results, "invalid")
  objects = [ALL] + _ordered(obj)
  cases = [ALL] + _ordered(case)
  rows = []
  for c in _ordered(cfg, configs):
    in_c = cfg == c
    for o in objects:
      in_o = in_c if o == ALL else in_c & (obj == o)
      for w in cases:
        m = in_o if w == ALL else in_o & (case == w)
        if not m.any():
          continue
        rows.append({"config": c, "object_type": o, "wrist_case": w, "metric": metric,
                     **_rate_row(seed[m], success[m], nonfinite[m], invalid[m])})
  return rows


def lookup(rows: Iterable[Mapping[str, Any]], config: str, object_type: str = ALL, wrist_case: str = ALL,
           metric: str | None = None) -> dict[str, Any] | None:
  """The row of a success table for (config, object_type, wrist_case[, metric]); None if absent."""
  for r in rows:
    if (r["config"] == config and r["object_type"] == object_type and r["wrist_case"] == wrist_case
        and (metric is None or r.get("metric") == metric)):
      return dict(r)
  return None


def failure_counts(results: Mapping[str, np.ndarray], configs: Sequence[str] | None = None) -> dict[str, dict]:
  """Counts of cases that are not policy outcomes, per configuration.

  Args:
    results: test-results table; ``knocked_retries`` is optional (counted as 0 when absent).
    configs: configurations to include; default all present.

  Returns:
    ``{config: {"n_cases", "n_nonfinite", "n_invalid", "n_knocked_cases" (cases with >= 1 retry),
    "knocked_retries" (sum), "nonfinite_by_seed": {seed: count}}}``, plus an ``"all"`` entry summing every included
    configuration.
  """
  cfg = np.asarray(results["config"]).astype(str)
  seed = np.asarray(results["seed"])
  nonfinite = _flag(results, "nonfinite")
  invalid = _flag(results, "invalid")
  retries = (np.asarray(results["knocked_retries"]).astype(np.int64) if "knocked_retries" in results
             else np.zeros(len(cfg), dtype=np.int64))
  out: dict[str, dict] = {}
  chosen = _ordered(cfg, configs)
  for c in chosen:
    m = cfg == c
    out[c] = {
        "n_cases": int(m.sum()),
        "n_nonfinite": int(nonfinite[m].sum()),
        "n_invalid": int(invalid[m].sum()),
        "n_knocked_cases": int((retries[m] > 0).sum()),
        "knocked_retries": int(retries[m].sum()),
        "nonfinite_by_seed": {int(k): int(nonfinite[m & (seed == k)].sum()) for k in np.unique(seed[m])},
    }
  out[ALL] = {k: sum(out[c][k] for c in chosen) for k in ("n_cases", "n_nonfinite", "n_invalid", "n_knocked_cases",
                                                         "knocked_retries")}
  return out


# ----------------------------------------------------------------------------------------------------------------
# Paired t-tests
# ----------------------------------------------------------------------------------------------------------------


def _keyed(results: Mapping[str, np.ndarray], config: str, metric: str) -> dict[tuple[int, str], tuple[float, bool]]:
  """``{(seed, case_id): (outcome, nonfinite)}`` for one configuration; duplicate keys are an error."""
  cfg = np.asarray(results["config"]).astype(str)
  m = cfg == config
  seed = np.asarray(results["seed"])[m]
  case_id = np.asarray(results["case_id"])[m]
  y = np.asarray(results[metric])[m].astype(np.float64)
  nf = _nonfinite(results)[m]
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
  _check_columns(results, ("config", "seed", "case_id", metric), "paired_ttest")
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
  return _rate_row(np.asarray(results["seed"])[m], np.asarray(results[metric])[m], _nonfinite(results)[m])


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


# ----------------------------------------------------------------------------------------------------------------
# Two runs of one protocol compared
# ----------------------------------------------------------------------------------------------------------------


def _holm(pvalues: Sequence[float]) -> list[float]:
  """Holm-Bonferroni adjusted p-values (NaN entries stay NaN and are not counted)."""
  p = np.asarray(pvalues, dtype=np.float64)
  idx = [i for i in np.argsort(p) if np.isfinite(p[i])]
  out = np.full(len(p), math.nan)
  running = 0.0
  for rank, i in enumerate(idx):
    running = max(running, min(1.0, (len(idx) - rank) * p[i]))
    out[i] = running
  return [float(v) for v in out]


def _compare_groups(ra: Mapping[str, Any], rb: Mapping[str, Any]) -> dict[str, Any]:
  """Welch's t-test on per-model rates, the paired t-test on the models both runs have and Fisher's exact test on
  pooled grasps, for two :func:`_rate_row` dicts whose ``seeds`` are model ids shared by both runs."""
  xa, xb = np.asarray(ra["per_seed"]), np.asarray(rb["per_seed"])
  with np.errstate(invalid="ignore", divide="ignore"):
    if len(xa) >= 2 and len(xb) >= 2:
      res = scipy.stats.ttest_ind(xa, xb, equal_var=False)
      t, p_welch = float(res.statistic), float(res.pvalue)
    else:
      t = p_welch = math.nan
    pa, pb = dict(zip(ra["seeds"], ra["per_seed"])), dict(zip(rb["seeds"], rb["per_seed"]))
    common = sorted(set(pa) & set(pb))
    if len(common) >= 2:
      p_paired = float(scipy.stats.ttest_rel([pb[k] for k in common], [pa[k] for k in common]).pvalue)
    else:
      p_paired = math.nan
  if ra["n_valid"] and rb["n_valid"]:
    sa, sb = round(ra["pooled"] * ra["n_valid"]), round(rb["pooled"] * rb["n_valid"])
    table = [[sa, ra["n_valid"] - sa], [sb, rb["n_valid"] - sb]]
    odds, p_fisher = scipy.stats.fisher_exact(table)
    odds, p_fisher = float(odds), float(p_fisher)
  else:
    odds = p_fisher = math.nan
  return {
      "rate_a": ra["rate"], "se_a": ra["se"], "models_a": ra["n_seeds"], "grasps_a": ra["n_valid"],
      "nonfinite_a": ra["n_nonfinite"], "invalid_a": ra["n_invalid"],
      "rate_b": rb["rate"], "se_b": rb["se"], "models_b": rb["n_seeds"], "grasps_b": rb["n_valid"],
      "nonfinite_b": rb["n_nonfinite"], "invalid_b": rb["n_invalid"],
      "diff": rb["rate"] - ra["rate"], "t": t, "p_welch": p_welch, "models_paired": len(common),
      "p_paired": p_paired, "odds_ratio": odds, "p_fisher": p_fisher,
  }


def compare_runs(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray], metric: str = "hold_success",
                 configs: Sequence[str] | None = None, alpha: float = 0.05) -> dict[str, Any]:
  """Whether two runs of one protocol give the same success rates (e.g. before and after a change of physics).

  The unit of replication is the model (one configuration and seed), as in the paper's error bars: the runs' seeds
  are independent models, not pairs, since any change of the physics or the pipeline sends the same seed along
  another trajectory. For every configuration present in both runs, for every object type over all of them, and
  for all models together:

  * ``p_welch``: two-sided Welch's t-test on the per-model rates (``scipy.stats.ttest_ind(equal_var=False)``).
  * ``p_paired``: two-sided paired t-test on the per-model rates of the models (config, seed) both runs have
    (``scipy.stats.ttest_rel``). A seed starts from the same key in both runs, so where its policy's quality is
    mostly the seed's (short runs), pairing removes that spread; NaN with fewer than 2 common models.
  * ``p_fisher``: two-sided Fisher's exact test on the pooled valid grasps (``scipy.stats.fisher_exact``); it takes
    grasps as independent, which overstates the evidence when models differ, and is reported beside.
  * ``p_holm``: the configurations' Welch p-values, Holm-Bonferroni adjusted over the configurations.

  Non-finite and invalid grasps are never scored (counted per run). The verdict ``indistinguishable`` holds when no
  configuration's Holm-adjusted Welch p-value and none of the overall Welch, paired and Fisher p-values is below
  ``alpha``; it is a failure to find a difference at that size of run, not a proof of equality.

  Args:
    a: test-results table of the first run ("before").
    b: test-results table of the second run ("after").
    metric: outcome column, ``"hold_success"`` or ``"lift_success"``.
    configs: configurations to compare, in this order; default those present in both runs, sorted.
    alpha: significance level of the verdict.

  Returns:
    Dict with metric, alpha, configs (rows: config and the statistics of both runs: rate, se, models, grasps,
    nonfinite, invalid; diff = rate_b - rate_a; t, p_welch, models_paired, p_paired, odds_ratio, p_fisher,
    p_holm), object_types (the same per object type over the compared configurations), overall (all compared
    models), only_a / only_b (configurations in one run only) and indistinguishable.

  Raises:
    ValueError: a missing column, or ``configs`` naming a configuration absent from either run.
  """
  for name, table in (("a", a), ("b", b)):
    _check_columns(table, ("config", "seed", "object_type", metric), f"compare_runs (run {name})")
  ca, cb = set(configs_of(a)), set(configs_of(b))
  if configs is None:
    configs = sorted(ca & cb)
  else:
    missing = [c for c in configs if c not in ca or c not in cb]
    if missing:
      raise ValueError(f"compare_runs: configs {missing} are not in both runs (run a has {sorted(ca)}, "
                       f"run b has {sorted(cb)})")

  def model_keys(table):
    config = np.char.add(np.asarray(table["config"]).astype(str), "/")
    return np.char.add(config, np.asarray(table["seed"]).astype(str))

  # One id per model (config, seed), the same in both runs, so a group over several configurations counts each
  # model once and the paired test matches a model of one run with the same model of the other.
  model_index = {k: i for i, k in enumerate(sorted(set(model_keys(a)) | set(model_keys(b))))}

  def rows(table, mask):
    model_id = np.array([model_index[k] for k in model_keys(table)], dtype=np.int64)
    return _rate_row(model_id[mask], np.asarray(table[metric])[mask], _nonfinite(table)[mask],
                     _flag(table, "invalid")[mask])

  def mask(table, config=None, object_type=None):
    m = np.isin(np.asarray(table["config"]).astype(str), list(configs) if config is None else [config])
    if object_type is not None:
      m &= np.asarray(table["object_type"]).astype(str) == object_type
    return m

  out_configs = [{"config": c, **_compare_groups(rows(a, mask(a, c)), rows(b, mask(b, c)))} for c in configs]
  for row, p in zip(out_configs, _holm([r["p_welch"] for r in out_configs])):
    row["p_holm"] = p
  objects = sorted({str(o) for t in (a, b) for o in np.asarray(t["object_type"])[mask(t)]})
  out_objects = []
  for o in objects:
    ma, mb = mask(a, object_type=o), mask(b, object_type=o)
    if ma.any() and mb.any():
      out_objects.append({"object_type": o, **_compare_groups(rows(a, ma), rows(b, mb))})
  overall = _compare_groups(rows(a, mask(a)), rows(b, mask(b))) if configs else None
  ps = [r["p_holm"] for r in out_configs]
  if overall:
    ps += [overall["p_welch"], overall["p_paired"], overall["p_fisher"]]
  return {
      "metric": metric, "alpha": alpha, "configs": out_configs, "object_types": out_objects, "overall": overall,
      "only_a": sorted(ca - cb), "only_b": sorted(cb - ca),
      "indistinguishable": bool(configs) and all(not (math.isfinite(p) and p < alpha) for p in ps),
  }


# ----------------------------------------------------------------------------------------------------------------
# Training curves
# ----------------------------------------------------------------------------------------------------------------


def moving_average(y: np.ndarray, window: int = 30) -> np.ndarray:
  """"Valid" moving average: mean of each run of ``window`` consecutive values.

  Args:
    y: (n,) values.
    window: kernel size (the paper uses 30).

  Returns:
    (max(n - window + 1, 0),) array; element j is ``mean(y[j : j + window])``.
  """
  y = np.asarray(y, dtype=np.float64)
  if window < 1:
    raise ValueError(f"window must be >= 1, got {window}")
  if len(y) < window:
    return np.zeros(0)
  # A cumulative sum is O(n) and, for 0/1 data, exact in float64.
  c = np.concatenate([[0.0], np.cumsum(y)])
  return (c[window:] - c[:-window]) / window


def mean_and_se(samples: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
  """Mean and standard error (ddof=1 standard deviation / sqrt(n)) along ``axis``; SE is NaN for n < 2."""
  samples = np.asarray(samples, dtype=np.float64)
  n = samples.shape[axis]
  mean = samples.mean(axis=axis)
  if n < 2:
    return mean, np.full_like(mean, np.nan)
  return mean, samples.std(axis=axis, ddof=1) / math.sqrt(n)


def training_curve(episodes: Mapping[str, np.ndarray], config: str, metric: str = "hold_success",
                   object_type: str = ALL, window: int = 30, max_episode: int | None = None) -> dict[str, Any]:
  """Smoothed training curve of one configuration: mean +- 2 SE across seeds.

  Per seed, the finished episodes (nonfinite and invalid ones left out) are ordered by ``episode``; with
  ``object_type`` set, only that type's episodes are kept and re-indexed 0, 1, ... in order, as the original's
  per-object TensorBoard scalars were. The outcome sequence is smoothed with :func:`moving_average`; seeds with fewer than ``window``
  episodes are excluded, and the curves are cut to the length the shortest included seed reaches, so every point
  averages the same seeds.

  Args:
    episodes: training-episodes table (:data:`TRAIN_REQUIRED_COLUMNS`).
    config: configuration name.
    metric: outcome column (``hold_success``, ``lift_success`` or ``return``).
    object_type: ``"all"`` or one object type.
    window: moving-average kernel size.
    max_episode: keep only the first ``max_episode`` episodes per seed (after object selection).

  Returns:
    Dict with config, object_type, metric, window, x ((m,) 1-based episode number at each window's centre, so the
    first point is (window + 1) / 2 as in the original plots), mean, se, lower, upper (mean -+ 2 SE; NaN with one
    seed), n_seeds, seeds, excluded_seeds, n_nonfinite.
  """
  _check_columns(episodes, ("config", "seed", "episode", metric), "training_curve")
  m = np.asarray(episodes["config"]).astype(str) == config
  if object_type != ALL:
    m &= np.asarray(episodes["object_type"]).astype(str) == object_type
  nonfinite = _nonfinite(episodes)
  n_nonfinite = int((m & nonfinite).sum())
  m &= ~nonfinite
  seed = np.asarray(episodes["seed"])[m]
  ep = np.asarray(episodes["episode"])[m]
  y = np.asarray(episodes[metric])[m].astype(np.float64)
  smoothed, included, excluded = [], [], []
  for k in np.unique(seed):
    sel = seed == k
    seq = y[sel][np.argsort(ep[sel], kind="stable")]
    if max_episode is not None:
      seq = seq[:max_episode]
    s = moving_average(seq, window)
    if len(s) == 0:
      excluded.append(int(k))
      continue
    smoothed.append(s)
    included.append(int(k))
  if smoothed:
    length = min(len(s) for s in smoothed)
    mean, se = mean_and_se(np.stack([s[:length] for s in smoothed]), axis=0)
  else:
    length = 0
    mean = se = np.zeros(0)
  x = np.arange(length, dtype=np.float64) + (window + 1) / 2.0
  return {"config": config, "object_type": object_type, "metric": metric, "window": window,
          "x": x, "mean": mean, "se": se, "lower": mean - 2.0 * se, "upper": mean + 2.0 * se,
          "n_seeds": len(included), "seeds": included, "excluded_seeds": excluded, "n_nonfinite": n_nonfinite}


def training_curves(episodes: Mapping[str, np.ndarray], configs: Sequence[str] | None = None,
                    metrics: Sequence[str] = ("hold_success", "lift_success"), window: int = 30,
                    object_types: Sequence[str] | None = None, max_episode: int | None = None
                    ) -> dict[str, dict[str, dict[str, dict]]]:
  """Training curves for several configurations, metrics and object types.

  Args:
    episodes: training-episodes table.
    configs: configurations (default all present, sorted).
    metrics: outcome columns present in the table (absent ones are skipped).
    window: moving-average kernel size.
    object_types: default ``["all"] + object types present``.
    max_episode: see :func:`training_curve`.

  Returns:
    ``{metric: {object_type: {config: curve}}}`` with curves as from :func:`training_curve`.
  """
  configs = _ordered(np.asarray(episodes["config"]).astype(str), configs)
  if object_types is None:
    object_types = [ALL] + (_ordered(np.asarray(episodes["object_type"]).astype(str))
                            if "object_type" in episodes else [])
  out: dict[str, dict[str, dict[str, dict]]] = {}
  for metric in metrics:
    if metric not in episodes:
      continue
    out[metric] = {o: {c: training_curve(episodes, c, metric, o, window, max_episode) for c in configs}
                   for o in object_types}
  return out


# ----------------------------------------------------------------------------------------------------------------
# stats.json
# ----------------------------------------------------------------------------------------------------------------


def summarize(results: Mapping[str, np.ndarray], episodes: Mapping[str, np.ndarray] | None = None,
              experiments: Mapping[str, Mapping[str, str]] | None = None,
              tests: Mapping[str, Iterable[tuple[str, str]]] | None = None,
              differences: Mapping[str, Iterable[tuple[str, str]]] | None = None,
              window: int = 30) -> dict[str, Any]:
  """Everything the plots and the report need, as a JSON-ready dict (see :func:`to_jsonable`).

  Args:
    results: test-results table.
    episodes: training-episodes table, or None to skip training curves.
    experiments: ``{experiment name: {label: config}}``; default :data:`EXPERIMENTS` (the paper's two).
    tests: ``{experiment name: (a, b) pairs}``; default :data:`PAPER_TESTS`.
    differences: ``{experiment name: (a, b) pairs}``; default :data:`PAPER_DIFFERENCES`.
    window: moving-average kernel size for training curves.

  Returns:
    Dict with keys configs, n_seeds ({config: seeds with test rows}), n_cases ({config: distinct case ids}),
    success ({"hold_success": rows, "lift_success": rows} of :func:`success_table`), counts
    (:func:`failure_counts`), experiments ({name: :func:`experiment_stats`}), training (:func:`training_curves`
    output or None), window.
  """
  experiments = EXPERIMENTS if experiments is None else experiments
  tests = PAPER_TESTS if tests is None else tests
  differences = PAPER_DIFFERENCES if differences is None else differences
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
