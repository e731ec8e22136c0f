"""See a grasp: replay test episodes of a trained model, render them and plot the signals the reward saw.

    python -m mjx_grasp.render --run runs/smoke --config eps_delta --seed 0 --cases A,D,H --objects box,sphere \\
        --out renders/
    python -m mjx_grasp.render --run runs/smoke --report-examples   # one success and one failure per object type

An episode is re-simulated with the project's own MJX env (one env, jitted) and the model's deterministic policy
from the run's newest checkpoint, with the same reset key as the sweep's test (seed k's test keys derive from its
own model key). Every 1/60 s tick of the env records the MJX state through a host callback: qpos, wrist controls,
the reduced pad contacts (positions, normals, normal forces), epsilon_f, epsilon_tau, delta_cur, delta_task, the
reward sample and the stage; nothing is interpolated. The recorded qpos is then copied into a MuJoCo C ``MjData``
of the same MJCF (``model.load_mj_model`` with the case's object size and mass) and drawn by MuJoCo's offscreen
renderer, with each touching pad's contact point and normal added to the scene (the arrow grows with the normal
force) and a caption with the time, the stage and the outcome.

Per episode it writes ``<name>.gif`` (or ``.mp4`` with ``--format mp4`` where ffmpeg is on PATH),
``<name>_signals.png`` (epsilon_f, epsilon_tau, delta, the reward, the per-pad normal forces and the wrist's
position error over time, stages shaded) and ``<name>_trace.npz`` (the per-tick record, see ``EpisodeTrace``);
``manifest.json`` lists the episodes of the directory with their frame counts and outcomes.

Rendering backend: ``MUJOCO_GL`` if set, else EGL on a machine with an NVIDIA device and OSMesa otherwise (each
probed in a subprocess; the first that works is used).

The re-simulation runs one env where the sweep's test ran a batch of models and cases, so floating-point rounding
can differ and a chaotic contact can end differently; the caption then names the recorded outcome too and a
WARNING line says so.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from mjx_grasp import results as results_lib
from mjx_grasp.render.episodes import render_episodes
from mjx_grasp.render.examples import RENDERS_DIR, pick_examples, render_report_examples
from mjx_grasp.render.frames import DEFAULT_FPS, DEFAULT_HEIGHT, DEFAULT_WIDTH, ffmpeg_path
from mjx_grasp.render.gl import RenderUnavailable, find_gl_backend, setup_gl
from mjx_grasp.render.record import check_checkpoints
from mjx_grasp.render.runs import open_run, select_episodes
from mjx_grasp.study import programs as study_programs
from mjx_grasp.study.plan import UserError
from mjx_grasp.types import OBJECT_TYPES, WRIST_CASES


def _parse_choices(option: str, text: str, allowed: Sequence[str], what: str, *, upper: bool) -> list[str]:
  """Comma-separated choices of ``option`` in the order given, duplicates dropped; each must be in ``allowed``."""
  out = []
  for part in text.split(","):
    p = part.strip().upper() if upper else part.strip().lower()
    if not p:
      continue
    if p not in allowed:
      raise UserError(f"{option}: {part.strip()!r} is not {what}; choose from {','.join(allowed)}")
    if p not in out:
      out.append(p)
  if not out:
    raise UserError(f"{option} needs at least one of {','.join(allowed)}")
  return out


def _parse_letters(text: str) -> list[str]:
  return _parse_choices("--cases", text, WRIST_CASES, "a wrist-error case letter (A-H)", upper=True)


def _parse_objects(text: str | None) -> list[str]:
  if text is None:
    return list(OBJECT_TYPES)
  return _parse_choices("--objects", text, OBJECT_TYPES, "an object type", upper=False)


def output_dir_problem(path: str | os.PathLike) -> str | None:
  """Why ``path`` cannot take the rendered files (a directory, created if absent), or None; checked before any
  work."""
  p = Path(path)
  if not p.exists():
    return results_lib.creation_problem(p)
  if not p.is_dir():
    return "is a file, not a directory"
  return None if os.access(p, os.W_OK | os.X_OK) else "is not writable"


class _Parser(argparse.ArgumentParser):
  def error(self, message: str):  # one line and exit code 2, like every other user error
    self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
  """The CLI's argument parser."""
  p = _Parser(prog="python -m mjx_grasp.render", description=__doc__,
              formatter_class=argparse.RawDescriptionHelpFormatter,
              epilog="exit codes: 0 done, 2 bad options or run directory, 3 no offscreen OpenGL backend")
  p.add_argument("--run", required=True, metavar="DIR", help="run directory of python -m mjx_grasp.sweep")
  p.add_argument("--config", default=None, metavar="NAME", help="configuration of the model (e.g. eps_delta)")
  p.add_argument("--seed", type=int, default=None, metavar="K", help="seed id of the model")
  p.add_argument("--cases", default=None, metavar="A,D,H", help="wrist-error case letters (A-H) to render")
  p.add_argument("--objects", default=None, metavar="box,sphere",
                 help=f"object types to render (default: all of {','.join(OBJECT_TYPES)})")
  p.add_argument("--per-case", type=int, default=1, metavar="N",
                 help="episodes per (object type, case letter): the first N objects of the test set (default 1)")
  p.add_argument("--out", default=None, metavar="PATH", help="output directory (default DIR/renders)")
  p.add_argument("--width", type=int, default=DEFAULT_WIDTH, help=f"frame width in pixels (default {DEFAULT_WIDTH})")
  p.add_argument("--height", type=int, default=DEFAULT_HEIGHT,
                 help=f"frame height in pixels, caption band not included (default {DEFAULT_HEIGHT})")
  p.add_argument("--fps", type=float, default=DEFAULT_FPS,
                 help=f"frames per simulated second, played in real time (default {DEFAULT_FPS}; at most 60)")
  p.add_argument("--format", choices=("gif", "mp4", "auto"), default="gif",
                 help="animation format; mp4 needs ffmpeg, auto picks mp4 when ffmpeg is present (default gif)")
  p.add_argument("--report-examples", action="store_true",
                 help="render one success and one failure per object type into DIR/renders and embed them in "
                      "DIR/report.md (--config picks the configuration searched first)")
  p.add_argument("--compile-cache", default=None, metavar="DIR",
                 help="JAX persistent compilation cache ('off' to disable; default $MJX_GRASP_JAX_CACHE or "
                      "~/.cache/mjx_grasp/jax)")
  p.add_argument("--quiet", action="store_true", help="print only warnings and the written files")
  return p


def main(argv: Sequence[str] | None = None) -> int:
  """Command-line entry point; returns the exit code."""
  argv = list(sys.argv[1:] if argv is None else argv)
  parser = build_parser()
  args = parser.parse_args(argv)

  def say(line: str) -> None:
    if not args.quiet or "WARNING" in line or "->" in line:
      print(line, flush=True)

  # MuJoCo reads MUJOCO_GL when it is first imported, which reading the run's test cases does.
  early = find_gl_backend()
  if early is not None:
    os.environ.setdefault("MUJOCO_GL", early)
  try:
    if args.width < 8 or args.height < 8:
      raise UserError(f"--width and --height must be at least 8 pixels, got {args.width}x{args.height}")
    if not 0 < args.fps <= 60:
      raise UserError(f"--fps must be in (0, 60] (the env records 60 ticks per second), got {args.fps:g}")
    if args.per_case < 1:
      raise UserError(f"--per-case must be at least 1, got {args.per_case}")
    if args.out:
      problem = output_dir_problem(args.out)
      if problem:
        raise UserError(f"--out {args.out}: {problem}; choose another --out")
    fmt = args.format if args.format != "auto" else ("mp4" if ffmpeg_path() else "gif")
    if not args.report_examples:
      missing = [o for o, v in (("--config", args.config), ("--seed", args.seed), ("--cases", args.cases)) if v is None]
      if missing:
        raise UserError(f"{', '.join(missing)} required (or --report-examples)")
      letters, objects = _parse_letters(args.cases), _parse_objects(args.objects)
    else:
      letters = objects = None
    study_programs.setup_compile_cache(args.compile_cache)
    if args.report_examples:
      info = open_run(args.run)
      check_checkpoints(info, {ep.config for items in pick_examples(info, args.config).values() for _, ep in items})
      say(f"offscreen rendering with MUJOCO_GL={setup_gl()}")
      render_report_examples(args.run, config=args.config, width=args.width, height=args.height, fps=args.fps,
                             say=say)
      return 0
    info = open_run(args.run)
    episodes = select_episodes(info, args.config, args.seed, letters, objects, args.per_case)
    check_checkpoints(info, {ep.config for ep in episodes})
    say(f"offscreen rendering with MUJOCO_GL={setup_gl()}")
    out = Path(args.out) if args.out else info.run.path / RENDERS_DIR
    done = render_episodes(info, episodes, out, width=args.width, height=args.height, fps=args.fps, fmt=fmt,
                           say=say)
    say(f"wrote {len(done)} episode(s) to {out}")
  except UserError as e:
    print(f"{parser.prog}: error: {e}", file=sys.stderr)
    return 2
  except RenderUnavailable as e:
    print(f"{parser.prog}: error: {e}", file=sys.stderr)
    return 3
  return 0
