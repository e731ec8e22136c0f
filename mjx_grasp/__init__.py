"""mjx_grasp: massively parallel learning of tactile grasp refinement on MuJoCo MJX.

Public entry points:
  * ``mjx_grasp.metrics``: exact, jit-able, differentiable grasp metrics (imports jax and numpy only).
  * ``python -m mjx_grasp.sweep``: the paper's experiments as one vectorized batch.
  * ``python -m mjx_grasp.scripted``: the scripted close-lift-hold baseline on the test cases.
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import io
import sys

__version__ = "0.1.0"
__all__ = ["__version__"]

#: The module of mujoco-mjx that prints "Failed to import warp: ..." on stdout when MuJoCo Warp is not installed.
_WARP_SHIM = "mujoco.mjx.warp"
#: Lines that module prints when the ``warp`` package is simply absent (the JAX implementation needs none of it):
#: noise at every start of every CLI. Any other line (warp present but failing, or another cause) is kept.
_WARP_NOISE = ("Failed to import warp: No module named 'warp'",
               "Failed to import mujoco_warp: No module named 'warp'")


def filter_warp_noise(text: str) -> str:
  """``text`` without the lines of :data:`_WARP_NOISE` (everything else, line ends included, as it was)."""
  return "".join(line for line in text.splitlines(keepends=True) if line.rstrip("\r\n") not in _WARP_NOISE)


class _QuietLoader(importlib.abc.Loader):
  """Runs a module's loader with stdout captured, then prints what it printed less :data:`_WARP_NOISE`."""

  def __init__(self, loader):
    self._loader = loader

  def create_module(self, spec):
    return self._loader.create_module(spec)

  def exec_module(self, module):
    buf = io.StringIO()
    try:
      with contextlib.redirect_stdout(buf):
        self._loader.exec_module(module)
    finally:
      kept = filter_warp_noise(buf.getvalue())
      if kept:
        sys.stdout.write(kept)

  def __getattr__(self, name):  # get_source, get_resource_reader, ... of the real loader
    return getattr(self._loader, name)


class _WarpNoiseFinder(importlib.abc.MetaPathFinder):
  """Finds nothing itself; on the first import of :data:`_WARP_SHIM` it removes itself and wraps that module's
  loader in :class:`_QuietLoader`. Installed at package import, so importing ``mujoco.mjx`` (wherever the project
  first does) stays as costly as before and the mjx-free modules (stats, plots, report) still import no MuJoCo."""

  def find_spec(self, fullname, path, target=None):
    if fullname != _WARP_SHIM:
      return None
    with contextlib.suppress(ValueError):
      sys.meta_path.remove(self)
    spec = importlib.machinery.PathFinder.find_spec(fullname, path, target)
    if spec is not None and spec.loader is not None and hasattr(spec.loader, "exec_module"):
      spec.loader = _QuietLoader(spec.loader)
    return spec


def _install_warp_noise_filter() -> None:
  if _WARP_SHIM in sys.modules or any(isinstance(f, _WarpNoiseFinder) for f in sys.meta_path):
    return  # already imported (nothing more to print) or already installed
  sys.meta_path.insert(0, _WarpNoiseFinder())


_install_warp_noise_filter()
