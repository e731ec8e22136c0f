"""Success rates per configuration, object type and wrist case with their standard errors, and counts of the cases
that are no policy outcome and of why test episodes ended."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from mjx_grasp.stats.tables import ALL, Table, check_columns, flag, ordered, unscored


def rate_row(seed: np.ndarray, success: np.ndarray, nonfinite: np.ndarray, invalid: np.ndarray | None = None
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
  check_columns(results, ("config", "seed", "object_type", "wrist_case", metric), "success_table")
  cfg = np.asarray(results["config"]).astype(str)
  obj = np.asarray(results["object_type"]).astype(str)
  case = np.asarray(results["wrist_case"]).astype(str)
  seed = np.asarray(results["seed"])
  success = np.asarray(results[metric])
  nonfinite = unscored(results)
  invalid = flag(results, "invalid")
  objects = [ALL] + ordered(obj)
  cases = [ALL] + ordered(case)
  rows = []
  for c in ordered(cfg, configs):
    in_c = cfg == c
    for o in objects:
      in_o = in_c if o == ALL else in_c & (obj == o)
      for w in cases:
        m = in_o if w == ALL else in_o & (case == w)
        if not m.any():
          continue
        rows.append({"config": c, "object_type": o, "wrist_case": w, "metric": metric,
                     **rate_row(seed[m], success[m], nonfinite[m], invalid[m])})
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
  nonfinite = flag(results, "nonfinite")
  invalid = flag(results, "invalid")
  retries = (np.asarray(results["knocked_retries"]).astype(np.int64) if "knocked_retries" in results
             else np.zeros(len(cfg), dtype=np.int64))
  out: dict[str, dict] = {}
  chosen = ordered(cfg, configs)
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
