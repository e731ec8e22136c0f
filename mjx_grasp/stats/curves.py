"""Training curves: moving averages of the training episodes' outcomes, mean +- 2 standard errors across seeds."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mjx_grasp.stats.tables import ALL, check_columns, ordered, unscored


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
  check_columns(episodes, ("config", "seed", "episode", metric), "training_curve")
  m = np.asarray(episodes["config"]).astype(str) == config
  if object_type != ALL:
    m &= np.asarray(episodes["object_type"]).astype(str) == object_type
  nonfinite = unscored(episodes)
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
  configs = ordered(np.asarray(episodes["config"]).astype(str), configs)
  if object_types is None:
    object_types = [ALL] + (ordered(np.asarray(episodes["object_type"]).astype(str))
                            if "object_type" in episodes else [])
  out: dict[str, dict[str, dict[str, dict]]] = {}
  for metric in metrics:
    if metric not in episodes:
      continue
    out[metric] = {o: {c: training_curve(episodes, c, metric, o, window, max_episode) for c in configs}
                   for o in object_types}
  return out
