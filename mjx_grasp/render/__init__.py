"""See a grasp: replay test episodes of a trained model, render them and plot the signals the reward saw.

``python -m mjx_grasp.render`` is the command line (``--help``, the docstring of :mod:`mjx_grasp.render.cli`, says
what it writes). An episode is re-simulated with the project's own MJX env and the model's deterministic policy,
every 1/60 s tick recorded, and the recorded states drawn by MuJoCo's offscreen renderer with the pads' contacts;
where the re-simulated outcome differs from the one the sweep's test recorded (one env against a batch, so
floating-point rounding can differ and a chaotic contact can end differently), the caption names both and a WARNING
line says so.

The package in pieces, each importing only those before it: ``gl`` (the offscreen OpenGL backend, probed in a
subprocess, and MuJoCo renderers on it), ``runs`` (a run directory opened for rendering, the episodes chosen from
it), ``record`` (a model loaded from its checkpoint, one episode re-simulated into an ``EpisodeTrace``, outcome
text), ``frames`` (kinematics of the recorded states, captioned frames, GIF and MP4), ``signals`` (the PNG strip of
the signals), ``episodes`` (episodes end to end and their ``manifest.json``), ``examples`` (the report's success and
failure per object type) and ``cli`` (``main``).
The names below are re-exported here.
"""

from __future__ import annotations

from mjx_grasp.render.gl import (RenderUnavailable, find_gl_backend, gl_candidates, gl_problem, make_renderer,
                                 setup_gl)
from mjx_grasp.render.runs import EpisodeSpec, RunInfo, open_run, resolve_model, select_episodes
from mjx_grasp.render.record import (STAGE_NAMES, EpisodeTrace, LoadedModel, check_checkpoints, load_model,
                                     outcome_text, recorded_outcome, simulate)
from mjx_grasp.render.frames import (ARROW_BASE, ARROW_MAX, ARROW_PER_NEWTON, DEFAULT_FPS, DEFAULT_HEIGHT,
                                     DEFAULT_WIDTH, FINAL_FRAME_MS, OBJECT_ALPHA, ffmpeg_path, frame_ticks,
                                     render_frames, stage_labels, wrist_errors, write_gif, write_mp4)
from mjx_grasp.render.signals import plot_signals
from mjx_grasp.render.episodes import (MANIFEST_JSON, RenderedEpisode, render_episode, render_episodes,
                                       write_manifest)
from mjx_grasp.render.examples import RENDERS_DIR, pick_examples, render_report_examples
from mjx_grasp.render.cli import build_parser, main, output_dir_problem
# The case vocabulary the command line's --objects and --cases take.
from mjx_grasp.types import OBJECT_TYPES, WRIST_CASES

__all__ = [
    "ARROW_BASE",
    "ARROW_MAX",
    "ARROW_PER_NEWTON",
    "DEFAULT_FPS",
    "DEFAULT_HEIGHT",
    "DEFAULT_WIDTH",
    "EpisodeSpec",
    "EpisodeTrace",
    "FINAL_FRAME_MS",
    "LoadedModel",
    "MANIFEST_JSON",
    "OBJECT_ALPHA",
    "OBJECT_TYPES",
    "RENDERS_DIR",
    "RenderUnavailable",
    "RenderedEpisode",
    "RunInfo",
    "STAGE_NAMES",
    "WRIST_CASES",
    "build_parser",
    "check_checkpoints",
    "ffmpeg_path",
    "find_gl_backend",
    "frame_ticks",
    "gl_candidates",
    "gl_problem",
    "load_model",
    "main",
    "make_renderer",
    "open_run",
    "outcome_text",
    "output_dir_problem",
    "pick_examples",
    "plot_signals",
    "recorded_outcome",
    "render_episode",
    "render_episodes",
    "render_frames",
    "render_report_examples",
    "resolve_model",
    "select_episodes",
    "setup_gl",
    "simulate",
    "stage_labels",
    "wrist_errors",
    "write_gif",
    "write_manifest",
    "write_mp4",
]
