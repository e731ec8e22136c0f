"""MuJoCo Warp's kernels for a scene, compiled in parallel before the first physics step needs them.

MuJoCo Warp compiles each kernel module the first time a kernel of it is launched, one after another: on a cold
machine the grasp scene's first step spends minutes in the CUDA compiler (two collision modules alone take over a
minute each), while the machine's other cores sit idle. This module finds the modules one step of a scene launches
without launching anything, then compiles them side by side in threads (``warp.Module.load``, the call Warp's own
``force_load`` makes in parallel). The binaries land in Warp's kernel cache, so the process that steps the scene
afterwards loads them in milliseconds.

Three entry points:

- :func:`build` compiles in this process;
- :class:`Background` runs :func:`build` in a child process while this one does something else (the sweep compiles
  its XLA programs meanwhile) and :meth:`Background.wait` waits for it;
- ``python -m mjx_grasp.warp_kernels`` builds the kernels of the default scene, for a machine that will run many
  sweeps, or ``--scene-dir`` for scenes written by :class:`Background`.

Finding the modules runs MuJoCo Warp's step with ``warp.launch`` and its relatives replaced by recorders: the step is
written to be captured in a CUDA graph, so it never reads device memory back on the host, and its Python control flow
(which kernels, which specializations, which block sizes) does not depend on what a launch would have computed. The
loops that run on the device (``wp.capture_while``) run their body once; a branch (``wp.capture_if``) runs each side
once. Occupancy queries (``wp.get_suggested_block_size``) are answered from the compiled module in a second pass, so
a launch whose block size follows from the query is found with the block size the real step will use.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

#: Default number of compiler threads: the machine's cores, at most this many.
MAX_WORKERS = 16


@dataclasses.dataclass(frozen=True)
class SceneSpec:
  """What MuJoCo Warp specializes its kernels on, for one scene: the model and the buffer sizes of its data.

  Attributes:
    mj_model: the compiled scene.
    naconmax: contacts of the whole call (``mjx.make_data(..., naconmax=)``).
    njmax: constraint rows per world.
    warn_overflow: the model's ``opt.warn_overflow`` bits as the physics runs them (None: MuJoCo Warp's default).
  """

  mj_model: Any
  naconmax: int
  njmax: int
  warn_overflow: int | None = None


@dataclasses.dataclass
class BuildReport:
  """What :func:`build` did.

  Attributes:
    modules: kernel modules (with their block sizes) that one step of the scenes launches.
    compiled: of those, the ones that were not loaded from Warp's kernel cache.
    seconds: wall time of the whole build, finding included.
    workers: compiler threads.
    device: the Warp device built for.
  """

  modules: int
  compiled: int
  seconds: float
  workers: int
  device: str

  def line(self) -> str:
    return (f"MuJoCo Warp kernels: {self.modules} module(s) ready on {self.device}, {self.compiled} compiled, in "
            f"{self.seconds:.0f} s with {self.workers} thread(s)")


def default_workers(workers: int | None = None) -> int:
  """``workers`` checked, or for None the machine's cores, at most ``MAX_WORKERS``."""
  if workers is None:
    return max(1, min(MAX_WORKERS, os.cpu_count() or 1))
  if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
    raise ValueError(f"workers must be a positive number of threads, got {workers!r}")
  return int(workers)


def scene_spec(scene) -> SceneSpec:
  """The :class:`SceneSpec` of a MuJoCo Warp scene of :func:`mjx_grasp.model.build`."""
  from mjx_grasp import _mjx_compat

  if scene.impl != "warp" or scene.warp_data is None:
    raise ValueError(f"scene.impl must be 'warp' for its Warp kernels, got {scene.impl!r}")
  sizes = _mjx_compat.warp_buffers(scene.warp_data)
  return SceneSpec(mj_model=scene.mj_model, naconmax=int(sizes["naconmax"]), njmax=int(sizes["njmax"]),
                   warn_overflow=_mjx_compat.warp_warn_overflow(scene.mjx_model))


@contextlib.contextmanager
def _recording(record: Callable[..., None], occupancy: str) -> Iterator[None]:
  """``warp.launch`` and its relatives record ``(kernel, block_dim)`` instead of launching, in this block.

  ``occupancy`` is how ``wp.get_suggested_block_size`` answers: "record" (record the kernel at its module's default
  block size, the one the query compiles, and answer 256 threads) or "query" (the real query, for modules already
  loaded).
  """
  import warp as wp

  saved = {name: getattr(wp, name) for name in ("launch", "launch_tiled", "capture_while", "capture_if",
                                                "get_suggested_block_size")}

  def launch(kernel, dim=None, *args, block_dim=None, **kwargs):
    del args, kwargs
    # Warp loads nothing for an empty launch; a generic kernel gains its overload (and its module a new hash) from
    # the arguments of a real launch, so the step compiles those itself.
    size = int(np.prod(dim)) if dim is not None else 1
    if size > 0 and not kernel.is_generic:
      record(kernel, block_dim)

  def capture_while(condition, while_body, stream=None, **kwargs):
    del condition, stream
    while_body(**kwargs)

  def capture_if(condition, on_true=None, on_false=None, stream=None, **kwargs):
    del condition, stream
    for branch in (on_true, on_false):
      if callable(branch):
        branch(**kwargs)

  def suggested(kernel, device=None):
    if occupancy == "query":
      return saved["get_suggested_block_size"](kernel, device)
    record(kernel, None, launched=False)
    return 256, 1

  wp.launch, wp.launch_tiled = launch, launch
  wp.capture_while, wp.capture_if, wp.get_suggested_block_size = capture_while, capture_if, suggested
  try:
    yield
  finally:
    for name, fn in saved.items():
      setattr(wp, name, fn)


def kernel_modules(spec: SceneSpec, device: str, occupancy: str = "record") -> dict[tuple[int, Any], tuple[Any, Any]]:
  """The kernel modules one MuJoCo Warp step of ``spec``'s scene launches on ``device``, found without launching:
  ``{(id(module), block_dim): (module, block_dim)}`` (``block_dim`` as ``warp.Module.load`` takes it: a launch's
  resolved block size, or None for the module's default, which an occupancy query loads)."""
  import warp as wp
  from mujoco.mjx.third_party import mujoco_warp as mjw

  with wp.ScopedDevice(device):
    m = mjw.put_model(spec.mj_model)
    if spec.warn_overflow is not None:
      m.opt.warn_overflow = int(spec.warn_overflow)
    d = mjw.make_data(spec.mj_model, nworld=1, naconmax=spec.naconmax, njmax=spec.njmax)
    found: dict[tuple[int, Any], tuple[Any, Any]] = {}
    dev = wp.get_device(device)

    def record(kernel, block_dim, launched=True):
      # A launch loads its module at the block size it resolves (one thread per block on the CPU, 256 by default on
      # a GPU); an occupancy query at the module's own default (None). The binary, and its hash, depend on it.
      module = kernel.module
      dim = _launch_block_dim(dev, block_dim) if launched else None
      found[(id(module), dim)] = (module, dim)

    with _recording(record, occupancy):
      mjw.step(m, d)
  return found


def _launch_block_dim(device, block_dim: int | None) -> int:
  """``block_dim`` as ``warp.launch`` resolves it on ``device``."""
  try:
    from warp._src.context import _resolve_launch_block_dim  # pylint: disable=import-outside-toplevel
  except ImportError:  # another Warp layout: its rule as of Warp 1.18
    return 1 if device.is_cpu else (block_dim if block_dim and block_dim > 0 else 256)
  return int(_resolve_launch_block_dim(device, block_dim))


def _load_all(found: dict, device: str, workers: int) -> int:
  """Load (compiling what the cache lacks) every module of ``found`` on ``device`` in ``workers`` threads; the count
  that were compiled."""
  import warp as wp

  dev = wp.get_device(device)
  cache_dir = Path(wp.config.kernel_cache_dir)
  before = set(os.listdir(cache_dir)) if cache_dir.is_dir() else set()
  with ThreadPoolExecutor(max_workers=workers) as pool:
    for future in [pool.submit(module.load, dev, block_dim=block_dim) for module, block_dim in found.values()]:
      future.result()
  after = set(os.listdir(cache_dir)) if cache_dir.is_dir() else set()
  return len(after - before)


def build(specs: Sequence[SceneSpec], device: str | None = None, workers: int | None = None,
          say: Callable[[str], None] | None = None) -> BuildReport:
  """Compile, in ``workers`` threads, every MuJoCo Warp kernel module that one step of each scene of ``specs``
  launches on ``device`` (None: Warp's default device), so a later step loads them from Warp's kernel cache.

  Args:
    specs: the scenes (:func:`scene_spec`).
    device: a Warp device name ("cuda:0", "cpu").
    workers: compiler threads; None: the machine's cores, at most ``MAX_WORKERS``.
    say: where a line on the result goes (None: nowhere).
  """
  import warp as wp

  if not specs:
    raise ValueError("specs must name at least one scene")
  t0 = time.time()
  wp.init()
  device = str(wp.get_device(device))
  workers = default_workers(workers)
  found: dict = {}
  for spec in specs:
    found.update(kernel_modules(spec, device))
  compiled = _load_all(found, device, workers)
  # Block sizes chosen from an occupancy query: the modules are loaded now, so the real query is quick.
  more: dict = {}
  for spec in specs:
    more.update(kernel_modules(spec, device, occupancy="query"))
  more = {k: v for k, v in more.items() if k not in found}
  compiled += _load_all(more, device, workers)
  report = BuildReport(modules=len(found) + len(more), compiled=compiled, seconds=time.time() - t0, workers=workers,
                       device=device)
  if say is not None:
    say(report.line())
  return report


class Background:
  """:func:`build` in a child process: MuJoCo Warp's kernels compile there while this process goes on (the sweep
  compiles its XLA programs meanwhile); :meth:`wait` before this process's first Warp step.

  The child shares this process's Warp kernel cache; what it compiled, this process loads from there. A failure in
  the child costs nothing but time: this process then compiles what it needs itself, as it would have without one.

  Args:
    specs: the scenes.
    device: the Warp device ("cuda:0").
    workers: compiler threads (None: see :func:`build`).
  """

  def __init__(self, specs: Sequence[SceneSpec], device: str = "cuda:0", workers: int | None = None):
    import mujoco

    if not specs:
      raise ValueError("specs must name at least one scene")
    self.workers = default_workers(workers)

    self._dir = tempfile.TemporaryDirectory(prefix="mjx_grasp_warp_kernels_")
    scenes = []
    for i, spec in enumerate(specs):
      path = os.path.join(self._dir.name, f"scene_{i}.mjb")
      mujoco.mj_saveModel(spec.mj_model, path, None)
      scenes.append({"mjb": path, "naconmax": spec.naconmax, "njmax": spec.njmax,
                     "warn_overflow": spec.warn_overflow})
    with open(os.path.join(self._dir.name, "scenes.json"), "w") as f:
      json.dump({"scenes": scenes, "device": device, "workers": self.workers}, f)
    self._log = open(os.path.join(self._dir.name, "build.log"), "w+")
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_PYTHON_CLIENT_PREALLOCATE="false")
    self._proc = subprocess.Popen([sys.executable, "-m", "mjx_grasp.warp_kernels", "--scene-dir", self._dir.name],
                                  stdout=self._log, stderr=subprocess.STDOUT, env=env)
    self.report: BuildReport | None = None
    self.error: str | None = None

  def wait(self, timeout: float | None = None) -> BuildReport | None:
    """Wait for the child (at most ``timeout`` s; then it is stopped); its report, or None with ``error`` set."""
    if self._proc is None:
      return self.report
    try:
      rc = self._proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
      self._proc.kill()
      rc = self._proc.wait()
      self.error = f"stopped after {timeout:.0f} s"
    self._proc = None
    report_path = os.path.join(self._dir.name, "report.json")
    if rc == 0 and os.path.exists(report_path):
      with open(report_path) as f:
        self.report = BuildReport(**json.load(f))
    elif self.error is None:
      self._log.seek(0)
      tail = self._log.read()[-2000:].strip()
      self.error = f"exit status {rc}" + (f": {tail.splitlines()[-1]}" if tail else "")
    self._log.close()
    self._dir.cleanup()
    return self.report


def _build_from_dir(scene_dir: str) -> BuildReport:
  import mujoco

  with open(os.path.join(scene_dir, "scenes.json")) as f:
    meta = json.load(f)
  specs = [SceneSpec(mj_model=mujoco.MjModel.from_binary_path(s["mjb"]), naconmax=int(s["naconmax"]),
                     njmax=int(s["njmax"]), warn_overflow=s["warn_overflow"]) for s in meta["scenes"]]
  report = build(specs, device=meta["device"], workers=meta["workers"], say=print)
  with open(os.path.join(scene_dir, "report.json"), "w") as f:
    json.dump(dataclasses.asdict(report), f)
  return report


def main(argv: Sequence[str] | None = None) -> int:
  parser = argparse.ArgumentParser(
      prog="python -m mjx_grasp.warp_kernels",
      description="Compile MuJoCo Warp's kernels for the grasp scene in parallel, into Warp's kernel cache.")
  parser.add_argument("--device", default=None, help="Warp device, e.g. cuda:0 or cpu (default: Warp's default)")
  parser.add_argument("--workers", type=int, default=None,
                      help=f"compiler threads (default: the machine's cores, at most {MAX_WORKERS})")
  parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                      help="a config override, as for the sweep (e.g. sim.cone=elliptic)")
  parser.add_argument("--worlds", type=int, default=None, help="worlds of one physics call (default: the scene's)")
  parser.add_argument("--scene-dir", default=None, help=argparse.SUPPRESS)
  args = parser.parse_args(argv)
  if args.workers is not None and args.workers < 1:
    parser.error(f"--workers must be a positive number of threads, got {args.workers}")
  if args.scene_dir is not None:
    _build_from_dir(args.scene_dir)
    return 0
  from mjx_grasp import config as config_lib
  from mjx_grasp import model

  if args.worlds is not None and args.worlds < 1:
    parser.error(f"--worlds must be a positive number of worlds, got {args.worlds}")
  try:
    cfg = config_lib.validate(config_lib.apply_overrides(config_lib.Config(), args.set))
    scene = model.build(dataclasses.replace(cfg.sim, impl="warp"), worlds=args.worlds)
  except ValueError as e:
    parser.error(str(e))
  build([scene_spec(scene)], device=args.device, workers=args.workers, say=print)
  return 0


if __name__ == "__main__":
  sys.exit(main())
