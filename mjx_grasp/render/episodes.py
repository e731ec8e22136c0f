"""Episodes end to end: re-simulated, drawn, plotted and listed in the output directory's ``manifest.json``."""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mjx_grasp import results as results_lib
from mjx_grasp.render.frames import (DEFAULT_FPS, DEFAULT_HEIGHT, DEFAULT_WIDTH, ffmpeg_path, frame_ticks,
                                     render_frames, wrist_errors, write_gif, write_mp4)
from mjx_grasp.render.gl import setup_gl
from mjx_grasp.render.record import LoadedModel, load_model, outcome_text, recorded_outcome, simulate
from mjx_grasp.render.runs import EpisodeSpec, RunInfo
from mjx_grasp.render.signals import plot_signals
from mjx_grasp.schedule import TICK
from mjx_grasp.study.plan import UserError
from mjx_grasp.study.progress import hms


@dataclasses.dataclass
class RenderedEpisode:
  """Files and facts of one rendered episode.

  Attributes:
    episode: what was rendered.
    animation: the GIF or MP4.
    signals: the signals PNG.
    num_frames: frames in the animation.
    num_ticks: ticks of the episode.
    outcome: the re-simulated outcome (see :class:`EpisodeTrace`).
    recorded_outcome: the run's recorded outcome, or None.
  """

  episode: EpisodeSpec
  animation: Path
  signals: Path
  num_frames: int
  num_ticks: int
  outcome: dict[str, Any]
  recorded_outcome: dict[str, bool] | None

  @property
  def matches_record(self) -> bool | None:
    if self.recorded_outcome is None:
      return None
    return all(bool(self.outcome[k]) == v for k, v in self.recorded_outcome.items())


def render_episode(info: RunInfo, model: LoadedModel, ep: EpisodeSpec, out_dir: str | os.PathLike, *,
                   width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT, fps: float = DEFAULT_FPS,
                   fmt: str = "gif", say: Callable[[str], None] = print) -> RenderedEpisode:
  """Re-simulate, render and plot one episode into ``out_dir``."""
  out_dir = Path(out_dir)
  t0 = time.time()
  trace = simulate(info, model, ep, say)
  text = outcome_text(trace.outcome)
  recorded = recorded_outcome(ep.recorded) if ep.recorded else None
  line = f"outcome: {text}"
  if recorded is not None and any(bool(trace.outcome[k]) != v for k, v in recorded.items()):
    say(f"  WARNING: {ep.name}: the re-simulated outcome ({text}) differs from the recorded one "
        f"({outcome_text(recorded)}); see the module docstring")
    line += f" (test run: {outcome_text(recorded)})"
  errors = wrist_errors(model.cfg, trace)
  ticks = frame_ticks(trace.num_ticks, fps)
  t1 = time.time()
  frames = render_frames(model.cfg, trace, ep, ticks, width=width, height=height, outcome_line=line,
                         outcome_ok=bool(trace.outcome["hold_success"]), object_path=errors["object"], say=say)
  frame_ms = 1000.0 * (ticks[1] - ticks[0]) * TICK if len(ticks) > 1 else 1000.0 * TICK
  if fmt == "mp4":
    anim = out_dir / f"{ep.name}.mp4"
    write_mp4(anim, frames, 1000.0 / frame_ms)
  else:
    anim = out_dir / f"{ep.name}.gif"
    write_gif(anim, frames, frame_ms)
  title = (f"{ep.config} seed {ep.seed}, {ep.object_type} case {ep.wrist_case} (test case {ep.case_id}): {text}, "
           f"{trace.outcome['episode_length']} policy steps, return {trace.outcome['return']:.2f}")
  signals = plot_signals(out_dir / f"{ep.name}_signals.png", trace, errors, title)
  trace.save(out_dir / f"{ep.name}_trace.npz")
  say(f"  {ep.name}: {text}; {trace.num_ticks} ticks simulated in {t1 - t0:.0f} s, {len(frames)} frames "
      f"rendered in {time.time() - t1:.0f} s -> {anim}, {signals.name}")
  return RenderedEpisode(episode=ep, animation=anim, signals=signals, num_frames=len(frames),
                         num_ticks=trace.num_ticks, outcome=trace.outcome, recorded_outcome=recorded)


def render_episodes(info: RunInfo, episodes: Sequence[EpisodeSpec], out_dir: str | os.PathLike, *,
                    width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT, fps: float = DEFAULT_FPS,
                    fmt: str = "gif", say: Callable[[str], None] = print) -> list[RenderedEpisode]:
  """Render several episodes (the models are loaded once each); prints a line with count and ETA per episode."""
  if fmt not in ("gif", "mp4"):
    raise UserError(f"--format must be gif or mp4, got {fmt!r}")
  if fmt == "mp4" and ffmpeg_path() is None:
    raise UserError("--format mp4 needs ffmpeg on PATH; none was found (use --format gif)")
  setup_gl()
  models: dict[tuple[str, int], LoadedModel] = {}
  out = []
  t0 = time.time()
  for n, ep in enumerate(episodes, start=1):
    elapsed = time.time() - t0
    eta = f", ETA {hms(elapsed / (n - 1) * (len(episodes) - n + 1))}" if n > 1 else ""
    say(f"[{n}/{len(episodes)}] {ep.name}{eta}")
    key = (ep.config, ep.seed)
    if key not in models:
      models[key] = load_model(info, ep.config, ep.seed, say)
    out.append(render_episode(info, models[key], ep, out_dir, width=width, height=height, fps=fps, fmt=fmt,
                              say=say))
    write_manifest(Path(out_dir), out[-1:])
  return out


MANIFEST_JSON = "manifest.json"


def write_manifest(out_dir: Path, rendered: Sequence[RenderedEpisode]) -> Path:
  """Add (or replace, by name) the rendered episodes in ``out_dir/manifest.json``: files, frames, outcomes."""
  path = out_dir / MANIFEST_JSON
  entries = {}
  if path.is_file():
    try:
      entries = {e["name"]: e for e in json.loads(path.read_text()).get("episodes", [])}
    except (ValueError, KeyError, TypeError):
      entries = {}
  for r in rendered:
    ep = r.episode
    entries[ep.name] = {
        "name": ep.name, "config": ep.config, "seed": ep.seed, "case_id": ep.case_id, "object_type": ep.object_type,
        "wrist_case": ep.wrist_case, "animation": r.animation.name, "signals": r.signals.name,
        "num_frames": r.num_frames, "num_ticks": r.num_ticks, "outcome": r.outcome,
        "recorded_outcome": r.recorded_outcome, "matches_record": r.matches_record}
  results_lib.write_json(path, {"episodes": sorted(entries.values(), key=lambda e: e["name"])})
  return path
