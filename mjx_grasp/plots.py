"""Figures like the paper's, drawn from the dict of :func:`mjx_grasp.stats.summarize` (matplotlib only).

Figures are built on ``matplotlib.figure.Figure`` and saved through the Agg renderer, without pyplot, so plotting
never touches a global backend or needs a display. Rates are shown in percent; error bars and bands are +-2
standard errors across seeds (the paper's convention). Every function returns the path(s) it wrote.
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
  fig.savefig(path, dpi=120)
  return path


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
      ax.plot(x, mean, color=color, lw=1.5, label=f"{pretty_label(lab)} (n={c.get('n_seeds', '?')})")
      if np.isfinite(lo).any():
        ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0)
      drawn = True
    if not drawn:
      ax.text(0.5, 0.5, "no curve\n(fewer episodes than the\nmoving-average window)", ha="center", va="center",
              transform=ax.transAxes, fontsize=9, color="0.4")
    ax.set_title(_object_title(o))
    ax.set_xlabel("Episode" if o == ALL else f"Episode ({o} only)")
    ax.set_ylabel(f"{metric_name(metric)}{' [%]' if is_rate else ''}")
    if is_rate:
      ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    if drawn:
      ax.legend(fontsize=8, loc="lower right")
  window = next((c.get("window") for o in curves.values() for c in o.values() if c), None)
  fig.suptitle(title or f"Training: {metric_name(metric).lower()} (moving average {window}, ±2 SE across seeds)")
  return _save(fig, out_path)


def _grouped_bars(ax: Any, groups: Sequence[str], series: Sequence[tuple[str, list[float], list[float]]],
                  colors: Sequence[Any]) -> None:
  """Bars of several series per group with +-2 SE error bars (SE NaN -> no bar whisker)."""
  n = max(len(series), 1)
  width = 0.8 / n
  x = np.arange(len(groups))
  for i, ((lab, vals, ses), color) in enumerate(zip(series, colors)):
    vals_a = np.asarray(vals, dtype=np.float64)
    err = 2.0 * np.asarray(ses, dtype=np.float64)
    err = np.where(np.isfinite(err), err, 0.0)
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
        top = v + (2.0 * se if math.isfinite(se) else 0.0)  # above the error bar, so neither hides the other
        ax.text(j - 0.4 + 0.8 / n * (i + 0.5), top + 1.0, f"{v:.1f}", ha="center", va="bottom", fontsize=7,
                rotation=90)
  metric = experiment.get("metric", "hold_success")
  ax.set_ylabel(f"{metric_name(metric)} [%]")
  ax.set_ylim(0, 125)
  ax.legend(fontsize=8, loc="upper right", ncols=min(len(labels), 4))
  fig.suptitle(title or f"Test {metric_name(metric).lower()} over all wrist-error cases (±2 SE across seeds)")
  return _save(fig, out_path)


def make_figures(stats: Mapping[str, Any], fig_dir: str | os.PathLike,
                 train_metrics: Sequence[str] = ("hold_success", "lift_success")) -> dict[str, Path]:
  """All figures of a run: per experiment, training curves, success by wrist case, and overall success.

  Args:
    stats: dict of :func:`mjx_grasp.stats.summarize`.
    fig_dir: directory for the PNG files (created).
    train_metrics: training-curve metrics to plot (those absent from ``stats["training"]`` are skipped).

  Returns:
    ``{figure key: path}`` with keys ``train_<experiment>_<metric>``, ``test_by_case_<experiment>``,
    ``test_overall_<experiment>``. Experiments without any configuration in the data get no figures.
  """
  fig_dir = Path(fig_dir)
  fig_dir.mkdir(parents=True, exist_ok=True)
  paths: dict[str, Path] = {}
  for name, exp in stats.get("experiments", {}).items():
    if not exp["labels"]:
      continue
    labels = {lab: exp["configs"][lab] for lab in exp["labels"]}
    training = stats.get("training") or {}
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
