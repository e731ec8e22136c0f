"""MuJoCo C as the env's physics (``sim.impl = "c"``): each physics step of a batch of envs is one ``mj_step`` per
env, on the host, through ``jax.pure_callback``, with threads across the batch.

Everything above the physics is the code the other implementations run: the env keeps an MJX-JAX ``mjx.Data`` as
its carry, and a step hands MuJoCo C the integration state (time, qpos, qvel, act, ctrl, the solver's warm start),
steps the C model of the env's case (its object's type, size and mass: ``model.load_mj_model``, primitive cylinder),
and writes back that state and what the env reads (sensordata, body positions and orientations). A state MuJoCo C
finds unstable (its bad-qacc warning, after which it would reset the data) comes back as NaN, so the env reports it
as non-finite instead of scoring it. Every contact option of ``SimConfig`` is MuJoCo C's own (noslip included).

CPU only: the callback runs where the jitted program runs, and on a GPU every step would cross the bus.
"""

from __future__ import annotations

import concurrent.futures
import functools
import os
import threading

from collections.abc import Callable

import jax
import mujoco
import numpy as np
from mujoco import mjx

from mjx_grasp.types import OBJECT_TYPES, GraspCase

#: C models kept per physics (one per distinct case; training draws new cases, so the oldest go first).
MODEL_CACHE_SIZE = 4096


class CPhysics:
  """MuJoCo C stepping of the envs of one scene (``sim``: its timestep, solver and contact options).

  Args:
    load_model: ``load_model(object_type name, size, mass)``, the C model of one case under the scene's settings
      (``model.load_mj_model`` with the scene's ``sim`` and ``impl="c"``).
    threads: host threads across a batch (default: the machine's cores).
  """

  def __init__(self, load_model: Callable[..., mujoco.MjModel], threads: int | None = None):
    self._load_model = load_model
    self._threads = max(1, int(threads or os.cpu_count() or 1))
    self._pool: concurrent.futures.ThreadPoolExecutor | None = None
    self._local = threading.local()
    self._models = functools.lru_cache(maxsize=MODEL_CACHE_SIZE)(self._load)
    self._lock = threading.Lock()

  def _load(self, object_type: int, size: tuple[float, ...], mass: float) -> mujoco.MjModel:
    return self._load_model(OBJECT_TYPES[object_type], size, mass)

  def model(self, object_type: int, size, mass: float) -> mujoco.MjModel:
    """The C model of one case (cached)."""
    key = (int(object_type), tuple(float(x) for x in np.asarray(size, np.float64).ravel()), float(mass))
    with self._lock:
      return self._models(*key)

  def _data(self, m: mujoco.MjModel) -> mujoco.MjData:
    d = getattr(self._local, "data", None)
    if d is None:
      d = self._local.data = mujoco.MjData(m)  # every case's model has the same sizes
    return d

  def _step_one(self, i, out, object_type, size, mass, qpos, qvel, act, ctrl, time, warm):
    m = self.model(object_type[i], size[i], mass[i])
    d = self._data(m)
    d.time = float(time[i])
    d.qpos[:] = qpos[i]
    d.qvel[:] = qvel[i]
    if m.na:
      d.act[:] = act[i]
    d.ctrl[:] = ctrl[i]
    d.qacc_warmstart[:] = warm[i]
    bad = mujoco.mjtWarning.mjWARN_BADQACC
    d.warning[bad].number = 0
    mujoco.mj_step(m, d)
    unstable = d.warning[bad].number > 0
    o_qpos, o_qvel, o_act, o_time, o_warm, o_sens, o_xpos, o_xmat = out
    o_qpos[i] = np.nan if unstable else d.qpos
    o_qvel[i] = np.nan if unstable else d.qvel
    if m.na:
      o_act[i] = d.act
    o_time[i] = d.time
    o_warm[i] = d.qacc_warmstart
    o_sens[i] = d.sensordata
    o_xpos[i] = d.xpos
    o_xmat[i] = d.xmat.reshape(-1, 3, 3)

  def _host_step(self, object_type, size, mass, qpos, qvel, act, ctrl, time, warm):
    lead = np.shape(time)
    n = int(np.prod(lead, dtype=np.int64))
    flat = lambda x, tail: np.asarray(x).reshape((n,) + tail)
    args = (flat(object_type, ()), flat(size, (3,)), flat(mass, ()), flat(qpos, qpos.shape[len(lead):]),
            flat(qvel, qvel.shape[len(lead):]), flat(act, act.shape[len(lead):]), flat(ctrl, ctrl.shape[len(lead):]),
            flat(time, ()), flat(warm, warm.shape[len(lead):]))
    m = self.model(args[0][0], args[1][0], args[2][0])
    out = (np.empty((n, m.nq)), np.empty((n, m.nv)), np.zeros((n, m.na)), np.empty(n), np.empty((n, m.nv)),
           np.empty((n, m.nsensordata)), np.empty((n, m.nbody, 3)), np.empty((n, m.nbody, 3, 3)))
    # Always on the pool's threads, never XLA's calling thread: stepping there crashed the process (SIGSEGV) once the
    # callback had returned, suspected to be the thread-local MjData freed with that foreign thread's Python state.
    if self._pool is None:
      self._pool = concurrent.futures.ThreadPoolExecutor(self._threads, thread_name_prefix="mujoco_c")
    list(self._pool.map(lambda i: self._step_one(i, out, *args), range(n)))
    return tuple(o.reshape(lead + o.shape[1:]) for o in out)

  def step(self, case: GraspCase, d: mjx.Data) -> mjx.Data:
    """One MuJoCo C physics step of the env whose case is ``case`` and physics ``d`` (traced; vmap outside)."""
    f32 = lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype)
    nbody = d.xpos.shape[-2]
    shapes = (f32(d.qpos), f32(d.qvel), f32(d.act), f32(d.time), f32(d.qacc_warmstart), f32(d.sensordata),
              jax.ShapeDtypeStruct((nbody, 3), d.xpos.dtype), jax.ShapeDtypeStruct((nbody, 3, 3), d.xmat.dtype))

    def host(*args):
      return tuple(np.asarray(o, s.dtype) for o, s in zip(self._host_step(*args), shapes))

    qpos, qvel, act, time, warm, sens, xpos, xmat = jax.pure_callback(
        host, shapes, case.object_type, case.size, case.mass, d.qpos, d.qvel, d.act, d.ctrl, d.time,
        d.qacc_warmstart, vmap_method="broadcast_all")
    return d.replace(qpos=qpos, qvel=qvel, act=act, time=time, qacc_warmstart=warm, sensordata=sens, xpos=xpos,
                     xmat=xmat)


def check_backend() -> None:
  """Raise ValueError unless jax runs on the CPU (``sim.impl = "c"`` steps MuJoCo C on the host)."""
  if jax.default_backend() != "cpu":
    raise ValueError(f"sim.impl='c' runs MuJoCo C on the CPU only; jax runs on {jax.default_backend()!r} here: "
                     "use sim.impl=warp or sim.impl=jax, or JAX_PLATFORMS=cpu")
