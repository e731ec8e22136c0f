"""The offscreen OpenGL backend: ``MUJOCO_GL`` if set, else EGL on a machine with an NVIDIA device and OSMesa
otherwise, each probed in a subprocess (the first that works is used), and MuJoCo renderers on it."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from pathlib import Path

_PROBE = ("import mujoco; r = mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 16, 16); "
          "r.render(); r.close()")

def _has_nvidia_device() -> bool:
  return any(Path("/dev").glob("nvidia[0-9]*"))


def gl_candidates() -> list[str]:
  """GL backends to try, in order: ``MUJOCO_GL`` alone if set, else EGL first on a GPU machine, OSMesa first else."""
  chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
  if chosen:
    return [chosen]
  return ["egl", "osmesa"] if _has_nvidia_device() else ["osmesa", "egl"]


@functools.lru_cache(maxsize=None)
def _probe(backend: str) -> tuple[bool, str]:
  env = dict(os.environ, MUJOCO_GL=backend)
  if os.environ.get("PYOPENGL_PLATFORM", "").lower() not in ("", backend):
    env.pop("PYOPENGL_PLATFORM")
  try:
    r = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120)
  except (OSError, subprocess.SubprocessError) as e:
    return False, f"{type(e).__name__}: {e}"
  tail = (r.stderr.strip().splitlines() or [""])[-1]
  return r.returncode == 0, tail


def find_gl_backend() -> str | None:
  """The first backend of :func:`gl_candidates` that can create an offscreen context here, or None."""
  for b in gl_candidates():
    if _probe(b)[0]:
      return b
  return None


def gl_problem() -> str:
  """Why no backend works (one line per backend tried)."""
  return "; ".join(f"{b}: {_probe(b)[1] or 'failed'}" for b in gl_candidates())


def setup_gl() -> str:
  """Choose the GL backend for this process (sets ``MUJOCO_GL`` when unset) and return it.

  Raises:
    RenderUnavailable: no backend works (the message says what each one reported).
  """
  backend = find_gl_backend()
  if backend is None:
    raise RenderUnavailable(f"no offscreen OpenGL backend works on this machine ({gl_problem()}); install OSMesa "
                            "(e.g. apt-get install libosmesa6) or run on a machine with an NVIDIA GPU (EGL)")
  os.environ.setdefault("MUJOCO_GL", backend)
  return backend


class RenderUnavailable(RuntimeError):
  """No offscreen OpenGL backend can be used here."""


def make_renderer(model, width: int, height: int):
  """A ``mujoco.Renderer`` on the backend of :func:`setup_gl`.

  MuJoCo fixes its GL context class when it is first imported; when that happened before ``MUJOCO_GL`` was chosen
  (e.g. in a process that imported MuJoCo for simulation), the chosen backend's context class is used for this
  renderer instead.
  """
  backend = setup_gl()
  import mujoco  # it reads MUJOCO_GL when first imported: imported after setup_gl chose the backend

  try:
    from mujoco.rendering.classic import gl_context as glc
  except ImportError:  # other layouts of the bindings
    from mujoco import gl_context as glc
  model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
  model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
  if getattr(glc, "_MUJOCO_GL", backend) == backend or backend not in ("egl", "osmesa"):
    return mujoco.Renderer(model, height, width)
  if backend == "osmesa":
    from mujoco.osmesa import GLContext
  else:
    from mujoco.egl import GLContext
  saved = glc.GLContext
  glc.GLContext = GLContext
  try:
    return mujoco.Renderer(model, height, width)
  finally:
    glc.GLContext = saved
