"""The recorded states drawn: their kinematics in MuJoCo C (``model.load_mj_model`` with the case's object size and
mass), captioned frames from MuJoCo's offscreen renderer with each touching pad's contact point and normal added to
the scene (the arrow grows with the normal force), and the frames written as a GIF or an MP4."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

# MuJoCo and the modules built on it are imported inside functions: the GL backend must be chosen before MuJoCo is
# first imported, and --help and option errors answer without loading it. Pillow is imported where frames are drawn.
from mjx_grasp import hand
from mjx_grasp.render.gl import make_renderer
from mjx_grasp.render.record import STAGE_NAMES, EpisodeTrace
from mjx_grasp.render.runs import EpisodeSpec
from mjx_grasp.schedule import TICK
from mjx_grasp.study.plan import UserError
from mjx_grasp.types import OBJECT_TYPES

#: Default render size and playback (frames per simulated second, shown in real time).
DEFAULT_WIDTH, DEFAULT_HEIGHT, DEFAULT_FPS = 480, 360, 20
#: How long the last frame stays up (ms), so the outcome can be read.
FINAL_FRAME_MS = 1200


# ----------------------------------------------------------------------------------------------------------------
# Kinematics of the recorded states (MuJoCo C).


def _c_model(cfg, trace: EpisodeTrace):
  from mjx_grasp import model as model_lib

  obj = OBJECT_TYPES[int(trace.case["object_type"])]
  return model_lib.load_mj_model(obj, size=np.asarray(trace.case["size"], np.float64),
                                 mass=float(trace.case["mass"]), sim=cfg.sim)


def wrist_errors(cfg, trace: EpisodeTrace) -> dict[str, np.ndarray]:
  """Per-tick wrist position errors (m).

  Returns:
    ``grasp``: distance of the TCP from the error-free grasp point, both relative to the object's centre (the
    case's wrist error at the start, what refinement works on; lifting together keeps it); ``servo``: distance of
    the shell from its commanded position (the wrist servo's tracking error); ``object``: (T, 3) object position.
  """
  import mujoco

  from mjx_grasp import model as model_lib

  m = _c_model(cfg, trace)
  d = mujoco.MjData(m)
  idx = model_lib.hand_index(m)
  # Error-free grasp: the TCP sits GRASP_OFFSET in front of the object centre (env.grasp_shell_pose, zero error).
  truth_offset = np.array([0.0, -hand.GRASP_OFFSET, 0.0])
  grasp, servo, obj = [], [], []
  for k in range(trace.num_ticks):
    d.qpos[:] = trace.qpos[k]
    mujoco.mj_kinematics(m, d)
    tcp = d.xpos[idx.shell_body] + d.xmat[idx.shell_body].reshape(3, 3) @ hand.TCP_IN_SHELL
    o = d.xpos[idx.object_body].copy()
    grasp.append(np.linalg.norm((tcp - o) - truth_offset))
    servo.append(np.linalg.norm(trace.wrist_ctrl[k, :3] - trace.qpos[k, idx.wrist_qpos[:3]]))
    obj.append(o)
  return {"grasp": np.asarray(grasp), "servo": np.asarray(servo), "object": np.asarray(obj)}


# ----------------------------------------------------------------------------------------------------------------
# Frames.


def frame_ticks(num_ticks: int, fps: float) -> np.ndarray:
  """Ticks drawn as frames at ``fps`` frames per simulated second (the last tick always included)."""
  stride = max(1, int(round(1.0 / (fps * TICK))))
  ticks = list(range(stride - 1, num_ticks, stride))
  if not ticks or ticks[-1] != num_ticks - 1:
    ticks.append(num_ticks - 1)
  return np.asarray(ticks)


def stage_labels(cfg, trace: EpisodeTrace) -> list[str]:
  """Caption text of each tick's stage: 'approach', 'close', 'settle', 'refine 3/15', 'lift 2/6', 'hold 1/6'."""
  limits = {0: cfg.env.refine_steps, 1: cfg.env.lift_steps, 2: cfg.env.hold_steps}
  out, count, prev = [], 0, None
  for k in range(trace.num_ticks):
    st, step = int(trace.stage[k]), int(trace.step[k])
    if st in limits:
      if prev is None or prev[0] != st:
        count = 0
      if prev is None or prev != (st, step):
        count += 1
      out.append(f"{STAGE_NAMES[st]} {count}/{limits[st]}")
    else:
      out.append(STAGE_NAMES.get(st, "?"))
    prev = (st, step)
  return out


#: Normal arrows: length (m) = base + per newton of normal force, capped.
ARROW_BASE, ARROW_PER_NEWTON, ARROW_MAX = 0.03, 0.005, 0.1
#: Alpha of the object in the frames, so that contacts and normals on its far side show.
OBJECT_ALPHA = 0.55


def _add_contacts(scene, pos, normal, force, active) -> None:
  """Contact points (red spheres) and normals (yellow arrows ending at the point, pointing into the object along
  the normal, longer with more normal force)."""
  import mujoco

  for p in np.nonzero(active)[0]:
    if scene.ngeom + 2 > scene.maxgeom:
      return
    point = np.asarray(pos[p], np.float64)
    n = np.asarray(normal[p], np.float64)
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, 0.006), point, np.eye(3).ravel(),
                        np.array([1.0, 0.1, 0.1, 1.0], np.float32))
    g.emission = 0.6
    scene.ngeom += 1
    length = min(ARROW_BASE + ARROW_PER_NEWTON * max(float(force[p]), 0.0), ARROW_MAX)
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                        np.array([1.0, 0.9, 0.1, 1.0], np.float32))
    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, 0.005, point - length * n, point)
    g.emission = 0.6
    scene.ngeom += 1


def _font(size: int):
  from PIL import ImageFont

  try:
    return ImageFont.load_default(size=size)
  except TypeError:  # Pillow without scalable default font
    return ImageFont.load_default()


def _caption(image: np.ndarray, lines: Sequence[tuple[str, tuple[int, int, int]]]) -> np.ndarray:
  """The frame with a caption band of text lines below it."""
  from PIL import Image, ImageDraw

  h, w = image.shape[:2]
  size = max(8, int(round(h / 22)))
  band = int(len(lines) * size * 1.3 + size * 0.5)
  canvas = Image.new("RGB", (w, h + band), (20, 20, 24))
  canvas.paste(Image.fromarray(image), (0, 0))
  draw = ImageDraw.Draw(canvas)
  font = _font(size)
  y = h + size * 0.25
  for text, color in lines:
    draw.text((max(2, size // 3), y), text, fill=color, font=font)
    y += size * 1.3
  return np.asarray(canvas)


def render_frames(cfg, trace: EpisodeTrace, ep: EpisodeSpec, ticks: np.ndarray, *, width: int, height: int,
                  outcome_line: str, outcome_ok: bool, object_path: np.ndarray,
                  say: Callable[[str], None] = print) -> list[np.ndarray]:
  """Render the given ticks of an episode as captioned RGB frames."""
  import mujoco

  from mjx_grasp import model as model_lib

  m = _c_model(cfg, trace)
  m.geom_rgba[model_lib.hand_index(m).object_geoms, 3] = OBJECT_ALPHA
  d = mujoco.MjData(m)
  renderer = make_renderer(m, width, height)
  cam = mujoco.MjvCamera()
  cam.type = mujoco.mjtCamera.mjCAMERA_FREE
  start = object_path[0]
  cam.lookat[:] = start + np.array([0.0, 0.0, 0.5 * cfg.env.lift_height])
  cam.distance = 0.6
  cam.azimuth = 165.0
  cam.elevation = -25.0
  labels = stage_labels(cfg, trace)
  frames = []
  t0 = last = time.time()
  try:
    for j, k in enumerate(ticks):
      d.qpos[:] = trace.qpos[k]
      mujoco.mj_forward(m, d)
      renderer.update_scene(d, camera=cam)
      _add_contacts(renderer.scene, trace.contact_pos[k], trace.contact_normal[k], trace.normal_force[k],
                    trace.active[k])
      img = renderer.render()
      lines = [(f"t {(k + 1) * TICK:5.2f} s  {labels[k]}", (235, 235, 235)),
               (f"{ep.object_type} {ep.wrist_case} #{ep.case_id}  {ep.config} s{ep.seed}", (180, 180, 190)),
               (outcome_line, (120, 220, 120) if outcome_ok else (240, 110, 100))]
      frames.append(_caption(img, lines))
      if time.time() - last > 10.0:
        last = time.time()
        rate = (j + 1) / (last - t0)
        say(f"    {ep.name}: frame {j + 1}/{len(ticks)}, ETA {(len(ticks) - j - 1) / rate:.0f} s")
  finally:
    renderer.close()
  return frames


def write_gif(path: Path, frames: Sequence[np.ndarray], frame_ms: float) -> None:
  """Animated GIF (looping; the last frame stays up :data:`FINAL_FRAME_MS`)."""
  from PIL import Image

  images = [Image.fromarray(f) for f in frames]
  ms = max(20, int(round(frame_ms / 10.0)) * 10)
  durations = [ms] * (len(images) - 1) + [max(ms, FINAL_FRAME_MS)]
  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
  images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=durations, loop=0,
                 disposal=1)
  os.replace(tmp, path)


def ffmpeg_path() -> str | None:
  """The ffmpeg executable, or None."""
  return shutil.which("ffmpeg")


def write_mp4(path: Path, frames: Sequence[np.ndarray], fps: float) -> None:
  """H.264 MP4 through ffmpeg (frames padded to even sizes).

  Raises:
    UserError: ffmpeg is not on PATH.
    RuntimeError: ffmpeg failed.
  """
  exe = ffmpeg_path()
  if exe is None:
    raise UserError("--format mp4 needs ffmpeg on PATH; none was found (use --format gif)")
  h, w = frames[0].shape[:2]
  h2, w2 = h + h % 2, w + w % 2
  path.parent.mkdir(parents=True, exist_ok=True)
  cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w2}x{h2}", "-r",
         f"{fps:g}", "-i", "-", "-pix_fmt", "yuv420p", "-vcodec", "libx264", str(path)]
  proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
  for f in frames:
    if (h2, w2) != (h, w):
      f = np.pad(f, ((0, h2 - h), (0, w2 - w), (0, 0)))
    proc.stdin.write(np.ascontiguousarray(f, np.uint8).tobytes())
  proc.stdin.close()
  err = proc.stderr.read().decode(errors="replace")
  if proc.wait() != 0:
    raise RuntimeError(f"ffmpeg failed writing {path}: {err.strip()[-500:]}")

