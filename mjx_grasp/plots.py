"""Figures like the paper's, drawn from the dict of :func:`mjx_grasp.stats.summarize` (matplotlib only).

Figures are built on ``matplotlib.figure.Figure`` and saved through the Agg renderer, without pyplot, so plotting
never touches a global backend or needs a display. Rates are shown in percent; error bars and bands are +-2
standard errors across seeds (the paper's convention), clipped to [0, 100] % for rates. Every function returns the
path(s) it wrote.

A training curve needs a seed with at least as many episodes as the moving-average window (30, the paper's). For a
short run (the smoke preset's few episodes per seed) :func:`make_figures` given the episodes table redraws an empty
curve with the window shrunk to the episodes the run has (:func:`fit_window`); a panel left without a curve says why.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

ALL = "all"

_METRIC_NAMES = {"hold_success": "Hold success", "lift_success": "Lift success", "return": "Episode return"}
_PRETTY_LABELS = {"eps_delta": "ε and δ", "eps": "ε", "delta": "δ", "beta": "β"}


def metric_name(metric: str) -> str:
  """Human-readable name of an outcome column."""
  return _METRIC_NAMES.get(metric, metric.replace("_", " ").capitalize())


def pretty_label(label: str) -> str:
  """Legend text for a framework label (the paper's symbols for the reward frameworks)."""
  return _PRETTY_LABELS.get(label, label)


def _object_title(o: str) -> str:
  return "All objects" if o == ALL else {"box": "Cuboids", "cylinder": "Cylinders", "sphere": "Spheres"}.get(
      o, o.capitalize())


def _panel_order(keys: Sequence[str]) -> list[str]:
  """'all' first, then the other keys sorted."""
  return ([ALL] if ALL in keys else []) + sorted(k for k in keys if k != ALL)


def _colors(n: int) -> list[Any]:
  # tab10 keeps each framework's colour the same in every figure of an experiment.
  from matplotlib import colormaps
  cmap = colormaps["tab10"]
  return [cmap(i % 10) for i in range(n)]


def _arr(values: Any) -> np.ndarray:
  """List (possibly with None for NaN, as in stats.json) -> float array."""
  if values is None:
    return np.zeros(0)
  return np.array([math.nan if v is None else v for v in np.asarray(values, dtype=object).ravel()],
                  dtype=np.float64)


def _num(v: Any) -> float:
  return math.nan if v is None else float(v)


def _new_figure(n_panels: int, width_per_panel: float = 4.2, height: float = 3.6, max_cols: int = 4
                ) -> tuple[Figure, list[Any]]:
  cols = min(n_panels, max_cols)
  rows = int(math.ceil(n_panels / cols))
  fig = Figure(figsize=(width_per_panel * cols, height * rows + 0.6), layout="constrained")
  FigureCanvasAgg(fig)
  axes = fig.subplots(rows, cols, squeeze=False).ravel().tolist()
  for ax in axes[n_panels:]:
    ax.set_visible(False)
  return fig, axes[:n_panels]


def _save(fig: Figure, path: str | os.PathLike) -> Path:
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  # "tight": whatever sticks out of the layout (a long label, an outside legend) is saved, not cut off.
  fig.savefig(path, dpi=120, bbox_inches="tight", pad_inches=0.1)
  return path


#: Range of a rate in percent: error bars and bands are clipped to it.
RATE_LIMITS = (0.0, 100.0)


def clipped_error(values: Any, err: Any, limits: tuple[float, float] = RATE_LIMITS) -> np.ndarray:
  """(2, n) asymmetric error-bar lengths (below, above) of ``values`` +- ``err`` clipped to ``limits``.

  NaN or negative errors give no whisker (0); a value outside the limits gets none on the side beyond them.
  """
  v = np.asarray(values, dtype=np.float64).reshape(-1)
  e = np.asarray(err, dtype=np.float64).reshape(-1)
  e = np.where(np.isfinite(e) & (e > 0), e, 0.0)
  lo, hi = limits
  below = np.clip(np.minimum(e, v - lo), 0.0, None)
  above = np.clip(np.minimum(e, hi - v), 0.0, None)
  return np.nan_to_num(np.stack([below, above]))


def fit_window(episodes_per_seed: Sequence[int], window: int) -> int:
  """The moving-average window for a curve of seeds with these episode counts.

  ``window`` when some seed has that many episodes; otherwise the fewest episodes of a seed that has any, so every
  such seed is in the curve (at least 1). With no episode at all, ``window`` (there is no curve to draw).
  """
  if window < 1:
    raise ValueError(f"window must be >= 1, got {window}")
  counts = [int(n) for n in episodes_per_seed if int(n) > 0]
  if not counts or max(counts) >= window:
    return window
  return max(1, min(counts))


def _episodes_per_seed(episodes: Mapping[str, Any], config: str, object_type: str, metric: str) -> list[int]:
  """Episodes per seed that :func:`mjx_grasp.stats.training_curve` would smooth (finite ones of that config and
  object type)."""
  from mjx_grasp import stats  # numpy and scipy only

  if metric not in episodes:
    return []
  m = np.asarray(episodes["config"]).astype(str) == config
  if object_type != ALL and "object_type" in episodes:
    m &= np.asarray(episodes["object_type"]).astype(str) == object_type
  m &= ~stats.unscored(episodes)
  seeds, counts = np.unique(np.asarray(episodes["seed"])[m], return_counts=True)
  return [int(c) for c in counts]


def fit_training_curves(training: Mapping[str, Any], episodes: Mapping[str, Any], window: int | None = None
                        ) -> dict[str, Any]:
  """``training`` (``{metric: {object_type: {config: curve}}}`` of :func:`mjx_grasp.stats.training_curves`) with
  each curve that has no point recomputed from ``episodes`` with the window of :func:`fit_window`.

  Args:
    training: the curves (as in stats.json).
    episodes: the training-episodes table they came from.
    window: the window they were computed with (default: each curve's own ``window``, else 30).

  Returns:
    A new dict of the same layout; curves that had points are kept as they were.
  """
  from mjx_grasp import stats

  out: dict[str, Any] = {}
  for metric, per_object in training.items():
    out[metric] = {}
    for o, per_config in per_object.items():
      out[metric][o] = {}
      for cfg, curve in per_config.items():
        if curve and len(_arr(curve.get("x"))) == 0:
          w = int(window or curve.get("window") or 30)
          fitted = fit_window(_episodes_per_seed(episodes, cfg, o, metric), w)
          if fitted != w:
            curve = stats.to_jsonable(stats.training_curve(episodes, cfg, metric, o, fitted))
            curve["nominal_window"] = w
        out[metric][o][cfg] = curve
  return out


def _no_curve_note(curves: Mapping[str, Any]) -> str:
  """Why a panel has no curve, from its (empty) curves."""
  cs = [c for c in curves.values() if c]
  excluded = sorted({int(k) for c in cs for k in (c.get("excluded_seeds") or [])})
  window = next((c.get("window") for c in cs if c.get("window")), None)
  if excluded and window:
    return (f"no curve: no seed has {window} episodes\n(the moving-average window);\n"
            f"{len(excluded)} seed(s) with fewer")
  if window:
    return f"no curve: no finished episodes\n(moving-average window {window})"
  return "no curve: no finished episodes"


def plot_training_curves(curves: Mapping[str, Mapping[str, Mapping[str, Any]]], labels: Mapping[str, str],
                         out_path: str | os.PathLike, metric: str = "hold_success", title: str | None = None
                         ) -> Path:
  """Training curves, one panel per object type (all objects first), one line per framework with a +-2 SE band.

  Args:
    curves: ``{object_type: {config: curve}}`` with curves as from :func:`mjx_grasp.stats.training_curve`
      (lists or arrays; None entries are NaN).
    labels: ``{label: config}``, the experiment; its order is the legend order.
    out_path: PNG file to write.
    metric: the curves' outcome column, for the axis label.
    title: figure title.

  Returns:
    The written path.
  """
  objects = _panel_order(list(curves))
  fig, axes = _new_figure(max(len(objects), 1))
  colors = _colors(len(labels))
  is_rate = metric != "return"
  scale = 100.0 if is_rate else 1.0
  nominal = next((c.get("nominal_window", c.get("window")) for o in curves.values() for c in o.values() if c), None)
  for ax, o in zip(axes, objects):
    drawn = False
    for color, (lab, cfg) in zip(colors, labels.items()):
      c = curves[o].get(cfg)
      if not c:
        continue
      x, mean = _arr(c["x"]), _arr(c["mean"]) * scale
      if len(x) == 0:
        continue
      lo, hi = _arr(c["lower"]) * scale, _arr(c["upper"]) * scale
      if is_rate:
        lo, hi = np.clip(lo, *RATE_LIMITS), np.clip(hi, *RATE_LIMITS)
      w = c.get("window")
      extra = f", window {w}" if w is not None and w != nominal else ""
      ax.plot(x, mean, color=color, lw=1.5, label=f"{pretty_label(lab)} (n={c.get('n_seeds', '?')}{extra})")
      if len(x) == 1:  # one point draws no line
        ax.plot(x, mean, "o", color=color, ms=4)
      if np.isfinite(lo).any():
        ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0)
      drawn = True
    if not drawn:
      ax.text(0.5, 0.5, _no_curve_note(curves[o]), ha="center", va="center", transform=ax.transAxes, fontsize=9,
              color="0.4")
    ax.set_title(_object_title(o))
    ax.set_xlabel("Episode" if o == ALL else f"Episode ({o} only)")
    ax.set_ylabel(f"{metric_name(metric)}{' [%]' if is_rate else ''}")
    if is_rate:
      ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    if drawn:
      ax.legend(fontsize=8, loc="lower right")
  fig.suptitle(title or f"Training: {metric_name(metric).lower()} (moving average {nominal}, ±2 SE across seeds)")
  return _save(fig, out_path)


def _grouped_bars(ax: Any, groups: Sequence[str], series: Sequence[tuple[str, list[float], list[float]]],
                  colors: Sequence[Any]) -> None:
  """Bars of several series per group with +-2 SE error bars clipped to [0, 100] % (SE NaN -> no whisker)."""
  n = max(len(series), 1)
  width = 0.8 / n
  x = np.arange(len(groups))
  for i, ((lab, vals, ses), color) in enumerate(zip(series, colors)):
    vals_a = np.asarray(vals, dtype=np.float64)
    err = clipped_error(vals_a, 2.0 * np.asarray(ses, dtype=np.float64))
    ax.bar(x - 0.4 + width * (i + 0.5), np.nan_to_num(vals_a), width, yerr=err, color=color,
           label=pretty_label(lab), capsize=2, error_kw={"lw": 0.8})
  ax.set_xticks(x, list(groups))
  ax.set_ylim(0, 110)
  ax.grid(axis="y", alpha=0.3)


def plot_success_by_case(experiment: Mapping[str, Any], out_path: str | os.PathLike, title: str | None = None
                         ) -> Path:
  """Test success by wrist-error case, one panel per object type (all objects first), bars per framework.

  Args:
    experiment: one entry of ``summarize(...)["experiments"]`` (keys labels, rates, metric).
    out_path: PNG file to write.
    title: figure title.

  Returns:
    The written path.
  """
  labels = list(experiment["labels"])
  rates = experiment["rates"]
  objects = _panel_order(sorted({o for lab in labels for o in rates[lab]}))
  fig, axes = _new_figure(max(len(objects), 1), width_per_panel=5.0)
  colors = _colors(len(labels))
  metric = experiment.get("metric", "hold_success")
  for ax, o in zip(axes, objects):
    cases = sorted({w for lab in labels for w in rates[lab].get(o, {}) if w != ALL})
    series = []
    for lab in labels:
      rows = rates[lab].get(o, {})
      series.append((lab, [100.0 * _num(rows[w]["rate"]) if w in rows else math.nan for w in cases],
                     [100.0 * _num(rows[w]["se"]) if w in rows else math.nan for w in cases]))
    _grouped_bars(ax, cases, series, colors)
    ax.set_title(_object_title(o))
    ax.set_xlabel("Wrist-error case (A: none ... H: 7 cm, 14°)")
    ax.set_ylabel(f"{metric_name(metric)} [%]")
  if axes:
    # One legend outside the panels: inside, it would hide bars of some case.
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncols=max(len(labels), 1), fontsize=9)
  fig.suptitle(title or f"Test {metric_name(metric).lower()} by wrist-error case (±2 SE across seeds)")
  return _save(fig, out_path)


def plot_overall(experiment: Mapping[str, Any], out_path: str | os.PathLike, title: str | None = None) -> Path:
  """Overall test success per framework, grouped by object type (all objects first), with +-2 SE error bars.

  Args:
    experiment: one entry of ``summarize(...)["experiments"]``.
    out_path: PNG file to write.
    title: figure title.

  Returns:
    The written path.
  """
  labels = list(experiment["labels"])
  rates = experiment["rates"]
  objects = _panel_order(sorted({o for lab in labels for o in rates[lab]}))
  fig, axes = _new_figure(1, width_per_panel=max(6.0, 1.2 * len(objects) * max(len(labels), 1) / 2), height=4.0)
  ax = axes[0]
  series = []
  for lab in labels:
    rows = [rates[lab].get(o, {}).get(ALL) for o in objects]
    series.append((lab, [100.0 * _num(r["rate"]) if r else math.nan for r in rows],
                   [100.0 * _num(r["se"]) if r else math.nan for r in rows]))
  colors = _colors(len(labels))
  _grouped_bars(ax, [_object_title(o) for o in objects], series, colors)
  # Value labels: the figure is read next to the report's table, so print the numbers on the bars.
  n = max(len(series), 1)
  for i, (_, vals, ses) in enumerate(series):
    for j, (v, se) in enumerate(zip(vals, ses)):
      if math.isfinite(v):
        # Above the (clipped) error bar, so neither hides the other; at most 100 + 1, inside the axes (top 125).
        top = v + float(clipped_error([v], [2.0 * se])[1, 0])
        ax.text(j - 0.4 + 0.8 / n * (i + 0.5), min(top, RATE_LIMITS[1]) + 1.0, f"{v:.1f}", ha="center",
                va="bottom", fontsize=7, rotation=90, clip_on=True)
  metric = experiment.get("metric", "hold_success")
  ax.set_ylabel(f"{metric_name(metric)} [%]")
  ax.set_ylim(0, 125)
  # The legend goes below the panel: inside, it would hide the value labels of high bars.
  handles, names = ax.get_legend_handles_labels()
  fig.legend(handles, names, loc="outside lower center", ncols=max(min(len(labels), 4), 1), fontsize=8)
  fig.suptitle(title or f"Test {metric_name(metric).lower()} over all wrist-error cases (±2 SE across seeds)")
  return _save(fig, out_path)


def make_figures(stats: Mapping[str, Any], fig_dir: str | os.PathLike,
                 train_metrics: Sequence[str] = ("hold_success", "lift_success"),
                 episodes: Mapping[str, Any] | None = None) -> dict[str, Path]:
  """All figures of a run: per experiment, training curves, success by wrist case, and overall success.

  Args:
    stats: dict of :func:`mjx_grasp.stats.summarize`.
    fig_dir: directory for the PNG files (created).
    train_metrics: training-curve metrics to plot (those absent from ``stats["training"]`` are skipped).
    episodes: the training-episodes table the stats came from: a curve without points (a run with fewer episodes
      per seed than the moving-average window) is then drawn with a smaller window (:func:`fit_training_curves`).
      Without it such a panel says why it is empty.

  Returns:
    ``{figure key: path}`` with keys ``train_<experiment>_<metric>``, ``test_by_case_<experiment>``,
    ``test_overall_<experiment>``. Experiments without any configuration in the data get no figures.
  """
  fig_dir = Path(fig_dir)
  fig_dir.mkdir(parents=True, exist_ok=True)
  paths: dict[str, Path] = {}
  training = stats.get("training") or {}
  if episodes is not None and training:
    training = fit_training_curves(training, episodes, stats.get("window"))
  for name, exp in stats.get("experiments", {}).items():
    if not exp["labels"]:
      continue
    labels = {lab: exp["configs"][lab] for lab in exp["labels"]}
    for metric in train_metrics:
      if metric in training:
        key = f"train_{name}_{metric}"
        paths[key] = plot_training_curves(
            training[metric], labels, fig_dir / f"{key}.png", metric,
            title=f"Training, {name} experiment: {metric_name(metric).lower()} (±2 SE across seeds)")
    key = f"test_by_case_{name}"
    paths[key] = plot_success_by_case(exp, fig_dir / f"{key}.png",
                                      title=f"Test results, {name} experiment: "
                                            f"{metric_name(exp.get('metric', 'hold_success')).lower()} "
                                            "by wrist-error case (±2 SE across seeds)")
    key = f"test_overall_{name}"
    paths[key] = plot_overall(exp, fig_dir / f"{key}.png",
                              title=f"Test results, {name} experiment: overall "
                                    f"{metric_name(exp.get('metric', 'hold_success')).lower()} (±2 SE)")
  return paths
