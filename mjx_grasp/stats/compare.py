"""Two runs of one protocol compared: Welch's, paired and Fisher's exact tests on the success rates of their models."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import scipy.stats

from mjx_grasp.stats.rates import rate_row
from mjx_grasp.stats.tables import check_columns, configs_of, flag, unscored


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
  pooled grasps, for two :func:`rate_row` dicts whose ``seeds`` are model ids shared by both runs."""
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
    check_columns(table, ("config", "seed", "object_type", metric), f"compare_runs (run {name})")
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
    return rate_row(model_id[mask], np.asarray(table[metric])[mask], unscored(table)[mask],
                     flag(table, "invalid")[mask])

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
