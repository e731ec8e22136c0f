"""The signals strip of an episode: epsilon_f, epsilon_tau, delta, the reward, the per-pad normal forces and the
wrist's position error over time, stages shaded (a PNG)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mjx_grasp.render.record import EpisodeTrace
from mjx_grasp.schedule import TICK
from mjx_grasp.types import PADS

#: Shading of the signals strip per stage group.
_STAGE_COLORS = {"reset": "#dddddd", "refine": "#cfe3ff", "lift": "#ffe2c4", "hold": "#d4f2d0"}
_PAD_COLORS = ("#444444", "#1f77b4", "#6baed6", "#d62728", "#ff9896", "#2ca02c", "#98df8a")


def _stage_group(stage: int) -> str:
  return {0: "refine", 1: "lift", 2: "hold"}.get(int(stage), "reset")


def _shade_stages(ax, t: np.ndarray, stage: np.ndarray) -> None:
  groups = [_stage_group(s) for s in stage]
  start = 0
  for k in range(1, len(groups) + 1):
    if k == len(groups) or groups[k] != groups[start]:
      t0 = t[start] - TICK
      ax.axvspan(t0, t[k - 1], color=_STAGE_COLORS[groups[start]], alpha=0.6, lw=0, zorder=0)
      start = k


def plot_signals(path: Path, trace: EpisodeTrace, errors: Mapping[str, np.ndarray], title: str) -> Path:
  """PNG strip of the episode's signals over time, stages shaded (grey: reset, blue: refine, orange: lift,
  green: hold)."""
  import matplotlib  # chosen as Agg before pyplot is imported; --help and option errors answer without it

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  from matplotlib.patches import Patch

  t = trace.time
  fig, axes = plt.subplots(6, 1, figsize=(9, 12), sharex=True)
  for ax in axes:
    _shade_stages(ax, t, trace.stage)
    ax.grid(alpha=0.3)
  axes[0].plot(t, trace.epsilon_f, color="#1f77b4")
  axes[0].set_ylabel("epsilon_f")
  axes[1].plot(t, trace.epsilon_tau, color="#9467bd")
  axes[1].set_ylabel("epsilon_tau")
  axes[2].plot(t, trace.delta_task, color="#d62728", label="delta_task (reward while refining)")
  axes[2].plot(t, trace.delta_cur, color="#ff7f0e", label="delta_cur (reward in lift, hold)")
  axes[2].set_ylabel("delta")
  axes[2].legend(fontsize=7, loc="best", framealpha=0.7)
  axes[3].plot(t, np.where(trace.stage <= 2, trace.reward_sample, np.nan), color="#7f7f7f", lw=0.8,
               label="sample (every tick)")
  # Step rewards at the end of each step the policy acted in.
  step_end = np.array([t[np.nonzero(trace.step == s)[0][-1]] for s in range(len(trace.step_reward))
                       if np.any(trace.step == s)])
  acted = trace.step_acting[:len(step_end)]
  axes[3].plot(step_end[acted], trace.step_reward[:len(step_end)][acted], "o", color="#2ca02c", ms=4,
               label="reward of the step")
  axes[3].set_ylabel("reward")
  axes[3].legend(fontsize=7, loc="best", framealpha=0.7)
  for p, name in enumerate(PADS):
    axes[4].plot(t, np.where(trace.active[:, p], trace.normal_force[:, p], 0.0), color=_PAD_COLORS[p], lw=1,
                 label=name)
  axes[4].set_ylabel("pad normal force [N]")
  axes[4].legend(fontsize=7, ncol=4, loc="best", framealpha=0.7)
  axes[5].plot(t, 100 * errors["grasp"], color="#8c564b", label="TCP vs error-free grasp point, relative to the object")
  axes[5].plot(t, 100 * errors["servo"], "--", color="#17becf", label="shell vs commanded (servo)")
  axes[5].set_ylabel("wrist position\nerror [cm]")
  axes[5].set_xlabel("time [s]")
  axes[5].legend(fontsize=7, loc="best", framealpha=0.7)
  handles = [Patch(color=c, alpha=0.6, label=n) for n, c in _STAGE_COLORS.items()]
  fig.legend(handles=handles, loc="upper center", ncol=4, fontsize=8, bbox_to_anchor=(0.5, 0.965))
  fig.suptitle(title, fontsize=10)
  fig.tight_layout(rect=(0, 0, 1, 0.95))
  path.parent.mkdir(parents=True, exist_ok=True)
  fig.savefig(path, dpi=90)
  plt.close(fig)
  return path
