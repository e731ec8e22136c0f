"""The report's examples: one test success and one failure per object type, rendered into the run's ``renders/``
and embedded in its report.md."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mjx_grasp import results as results_lib
from mjx_grasp.render.episodes import render_episodes
from mjx_grasp.render.frames import DEFAULT_FPS, DEFAULT_HEIGHT, DEFAULT_WIDTH
from mjx_grasp.render.record import outcome_text
from mjx_grasp.render.runs import EpisodeSpec, RunInfo, open_run, resolve_model
from mjx_grasp.study import programs as study_programs
from mjx_grasp.study.plan import UserError
from mjx_grasp.types import OBJECT_TYPES

#: Subdirectory of a run that :func:`render_report_examples` writes into.
RENDERS_DIR = "renders"


def pick_examples(info: RunInfo, config: str | None = None) -> dict[str, list[tuple[str, EpisodeSpec]]]:
  """One success and one failure per object type from the run's test results.

  The configuration ``config`` (default: the run's first) is searched first, then the others; within one, lower
  seeds and earlier cases first. Failures are scored episodes (not non-finite, not invalid) that did not hold.

  Returns:
    ``{object type: [("success" | "failure", EpisodeSpec), ...]}`` (a kind is left out where the run has none).
  """
  if not info.results:
    raise UserError(f"{info.run.path} has no {results_lib.TEST_RESULTS_CSV} yet; examples come from test results")
  order = list(info.configs)
  if config is not None:
    config, _ = resolve_model(info, config, info.seeds[0])
    order.remove(config)
    order.insert(0, config)
  index_of = {int(c): i for i, c in enumerate(np.asarray(info.cases.case_id))}
  rank = lambda r: (order.index(r["config"]) if r["config"] in order else len(order), int(r["seed"]),
                    index_of.get(int(r["case_id"]), 1 << 30))
  rows = sorted((r for r in info.results if r.get("config") in order and int(r["case_id"]) in index_of), key=rank)
  out: dict[str, list[tuple[str, EpisodeSpec]]] = {}
  for obj in OBJECT_TYPES:
    mine = [r for r in rows if r["object_type"] == obj and r.get("nonfinite") != "1" and r.get("invalid") != "1"]
    picks = []
    for kind, want in (("success", "1"), ("failure", "0")):
      r = next((r for r in mine if r["hold_success"] == want), None)
      if r is not None:
        picks.append((kind, EpisodeSpec(config=r["config"], seed=int(r["seed"]), index=index_of[int(r["case_id"])],
                                        case_id=int(r["case_id"]), object_type=obj, wrist_case=r["wrist_case"],
                                        recorded=r)))
    if picks:
      out[obj] = picks
  return out


def render_report_examples(run_dir: str | os.PathLike, *, config: str | None = None, width: int = DEFAULT_WIDTH,
                           height: int = DEFAULT_HEIGHT, fps: float = DEFAULT_FPS, update_report: bool = True,
                           say: Callable[[str], None] = print,
                           cache: study_programs.ProgramCache | None = None) -> dict[str, list[tuple[str, Path, Path]]]:
  """Render one success and one failure per object type into ``run_dir/renders/`` and embed them in report.md
  (compiled programs kept in ``cache``: see :func:`open_run`).

  Returns:
    ``{object type: [(label, animation, signals), ...]}`` as :func:`mjx_grasp.report.write_report` takes for
    ``renders``.
  """
  from mjx_grasp import report  # statistics and SciPy: --help and option errors answer without loading them

  info = open_run(run_dir, cache)
  picks = pick_examples(info, config)
  episodes = [ep for items in picks.values() for _, ep in items]
  if not episodes:
    raise UserError(f"{info.run.path}: no scored test episode to render")
  rendered = render_episodes(info, episodes, info.run.path / RENDERS_DIR, width=width, height=height, fps=fps,
                             say=say)
  by_ep = {id(ep): r for ep, r in zip(episodes, rendered)}
  renders: dict[str, list[tuple[str, Path, Path]]] = {}
  for obj, items in picks.items():
    entries = []
    for kind, ep in items:
      r = by_ep[id(ep)]
      seen = outcome_text(r.outcome)
      note = "" if r.matches_record in (True, None) else f"; re-simulated: {seen}"
      label = f"{kind}: {ep.config} seed {ep.seed}, {obj} case {ep.wrist_case} (test case {ep.case_id}){note}"
      entries.append((label, r.animation, r.signals))
    renders[obj] = entries
  if update_report:
    path = report.add_renders(info.run.path, renders)
    say(f"embedded {sum(len(v) for v in picks.values())} rendered episodes in {path}")
  return renders
