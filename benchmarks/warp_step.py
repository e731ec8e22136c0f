"""MuJoCo Warp's step of the grasp scene through JAX (``mjx.step``, one Warp FFI callback per step) against the same
step in Warp alone (``mujoco_warp.step`` captured in one CUDA graph and replayed), from the same states, with the
device time of every kernel of one step.

    python -m benchmarks.warp_step --out DIR [--worlds 8960] [--steps 80] [--rounds 3] [--object box]
                                   [--graphs 1,8,80] [--no-kernels] [--set KEY=VALUE ...]

The training iteration's trace shows the device idle for about 2 ms in each physics step while the host has long
since queued every step (``benchmarks.profile_sweep --callback-times``). This separates the two ways the step can
run: if Warp alone steps as slowly as the JAX route, the wait is inside MuJoCo Warp's step on this scene; if it is
faster, it comes from how the step runs under JAX.

Both routes step the scene's base model (the case's geometry is not applied) from the joint state and controls of
closed grasps of one object type (reset, approach, close and settle under the sweep's GPU physics), so their contact
loads are the same. On a GPU a third route captures the step with the arrays it allocates (65 in the protocol's scene,
most of them the solver's workspace) served from those of a recorded step (``Arena``), so its graph holds no
allocation or free nodes. ``--graphs K,...`` launches K distinct graphs of the same step in turn (each its own
capture), with the allocation nodes and without. The JAX route writes the steps out (no loop condition read back by
the host). ``--kernels`` (default on) times each kernel, memset and copy of one uncaptured Warp step with CUDA events
(``wp.timing_begin``), and the same of one step through JAX with Warp's kernels launched one by one
(``sim.warp_graph_mode=none``), side by side per kernel. Writes DIR/warp_step.json. On a CPU it runs the routes
uncaptured, for a check only.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from benchmarks.common import device_info, write_json
from benchmarks.physics import closed_grasps
from mjx_grasp import config as config_lib
from mjx_grasp import model as model_lib
from mjx_grasp import warp_kernels
from mjx_grasp.env import GraspEnv
from mjx_grasp.types import OBJECT_TYPES

_COPIED = ("qpos", "qvel", "ctrl", "act", "mocap_pos", "mocap_quat")


def jax_route(mx, nsteps: int):
  """Jitted, vmapped ``nsteps`` MJX steps of model ``mx``, written out."""

  def one(d):
    for _ in range(nsteps):
      d = mjx.step(mx, d)
    return d

  return jax.jit(jax.vmap(one))


def warp_data_like(mjm, state_data, worlds: int, naconmax: int, njmax: int):
  """MuJoCo Warp data of ``worlds`` worlds holding the joint state and controls of batched MJX data."""
  from mujoco.mjx.third_party import mujoco_warp as mjw

  d = mjw.make_data(mjm, nworld=worlds, naconmax=naconmax, njmax=njmax)
  for name in _COPIED:
    src, dst = np.asarray(getattr(state_data, name)), getattr(d, name)
    if src.size and dst.size:
      dst.assign(src)  # converts dtype; vector dtypes take the trailing axis
  return d


class Arena:
  """Serves the arrays MuJoCo Warp allocates in a step (``wp.empty``, ``wp.zeros``, ``wp.full``) from those of an
  earlier step: ``record`` keeps every allocation of one step alive, ``replay`` hands them out again in the same
  order (zeroed or filled as asked), so a step captured in replay holds no allocation or free nodes. A request that
  differs from the recorded one (shape, dtype, device) is allocated normally and counted in ``misses``."""

  NAMES = ("empty", "zeros", "full")

  def __init__(self):
    self.recorded: list = []
    self.mode = None
    self.at = 0
    self.misses = 0
    self._orig: dict = {}

  def __enter__(self):
    import warp as wp

    for name in self.NAMES:
      self._orig[name] = getattr(wp, name)
      setattr(wp, name, self._wrap(name, self._orig[name]))
    return self

  def __exit__(self, *exc):
    import warp as wp

    for name, f in self._orig.items():
      setattr(wp, name, f)
    self.mode = None

  def start(self, mode: str) -> None:
    self.mode, self.at = mode, 0

  def _wrap(self, name, orig):
    def alloc(*args, **kwargs):
      if self.mode is None:
        return orig(*args, **kwargs)
      key = (name, _alloc_key(name, args, kwargs))
      if self.mode == "replay" and self.at < len(self.recorded):
        rec_key, rec = self.recorded[self.at]
        self.at += 1
        if rec_key == key:
          if name == "zeros":
            rec.zero_()
          elif name == "full":
            rec.fill_(kwargs.get("value", args[1] if len(args) > 1 else 0))
          return rec
        self.misses += 1
      arr = orig(*args, **kwargs)
      if self.mode == "record":
        self.recorded.append((key, arr))
      return arr

    return alloc


def _alloc_key(name: str, args, kwargs):
  shape = kwargs.get("shape", args[0] if args else None)
  shape = (shape,) if isinstance(shape, int) else tuple(shape or ())
  dtype_at = 2 if name == "full" else 1
  dtype = kwargs.get("dtype", args[dtype_at] if len(args) > dtype_at else None)
  return shape, str(dtype), str(kwargs.get("device"))


def kernel_times(run, top: int = 25) -> list[dict]:
  """Device time of each launch of one uncaptured step (``run()``; CUDA events), summed per name, largest first."""
  import warp as wp

  wp.timing_begin(cuda_filter=wp.TIMING_ALL)
  run()
  wp.synchronize()
  results = wp.timing_end()
  by: dict[str, list] = {}
  for r in results:
    e = by.setdefault(r.name, [0.0, 0])
    e[0] += r.elapsed
    e[1] += 1
  rows = [{"name": k, "ms": v[0], "count": v[1]} for k, v in by.items()]
  rows.sort(key=lambda r: -r["ms"])
  total = sum(r["ms"] for r in rows)
  return [{**r, "share": r["ms"] / total if total else 0.0} for r in rows[:top]] + [
      {"name": "(all)", "ms": total, "count": sum(r["count"] for r in rows), "share": 1.0}]


def kernels_side_by_side(warp_rows: list[dict], jax_rows: list[dict]) -> list[dict]:
  """Per kernel name: its device ms in the Warp-alone step and in the JAX route's step, largest difference first."""
  w = {r["name"]: r for r in warp_rows}
  j = {r["name"]: r for r in jax_rows}
  rows = [{"name": n, "warp_ms": w.get(n, {}).get("ms", 0.0), "jax_ms": j.get(n, {}).get("ms", 0.0),
           "warp_count": w.get(n, {}).get("count", 0), "jax_count": j.get(n, {}).get("count", 0)}
          for n in sorted(set(w) | set(j))]
  rows.sort(key=lambda r: -abs(r["jax_ms"] - r["warp_ms"]))
  return rows


def time_steps(step, device, steps: int, rounds: int) -> tuple[float, list[float]]:
  """ms per step of ``step(i)`` called for i in range(steps), then a device sync: the best of ``rounds``, and every
  round's seconds."""
  import warp as wp

  walls = []
  for _ in range(rounds):
    t0 = time.perf_counter()
    for i in range(steps):
      step(i)
    wp.synchronize_device(device)
    walls.append(time.perf_counter() - t0)
  return min(walls) / steps * 1e3, walls


def graphs_in_turn(m, d, device, steps: int, rounds: int, counts: list[int], hoist: bool) -> list[dict]:
  """ms per step when ``k`` distinct CUDA graphs of the same step (each its own capture) are launched in turn; with
  the allocations in the graphs, or (``hoist``) served from a recorded step so no graph holds allocation nodes."""
  import warp as wp
  from mujoco.mjx.third_party import mujoco_warp as mjw

  rows = []
  for k in counts:
    with Arena() as arena:
      if hoist:
        arena.start("record")
        mjw.step(m, d)
        wp.synchronize_device(device)
      graphs = []
      for _ in range(k):
        if hoist:
          arena.start("replay")
        with wp.ScopedCapture(device=device) as cap:
          mjw.step(m, d)
        graphs.append(cap.graph)
      arena.mode = None
    for g in graphs:
      wp.capture_launch(g)
    wp.synchronize_device(device)
    ms, walls = time_steps(lambda i: wp.capture_launch(graphs[i % k]), device, steps, rounds)
    row = {"graphs": k, "hoisted": hoist, "ms_per_step": ms, "rounds_s": walls}
    if hoist:
      row.update(allocations=len(arena.recorded), misses=arena.misses)
    rows.append(row)
    where = "served from a recorded step" if hoist else "in the graphs"
    print(f"Warp alone, {k} distinct graph(s) in turn, allocations {where}: {ms:.3f} ms per step", flush=True)
  return rows


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--out", required=True)
  p.add_argument("--worlds", type=int, default=8960)
  p.add_argument("--steps", type=int, default=80, help="physics steps per timed round (the iteration's 80)")
  p.add_argument("--rounds", type=int, default=3)
  p.add_argument("--object", default="box", choices=OBJECT_TYPES)
  p.add_argument("--no-kernels", dest="kernels", action="store_false")
  p.add_argument("--graphs", default="", help="comma-separated counts of distinct graphs launched in turn (GPU)")
  p.add_argument("--set", action="append", default=[], help="config overrides after the GPU physics profile")
  a = p.parse_args(argv)
  if min(a.worlds, a.steps, a.rounds) < 1:
    p.error("--worlds, --steps and --rounds must be >= 1")

  import warp as wp
  from mujoco.mjx.third_party import mujoco_warp as mjw

  info = device_info()
  print(info, flush=True)
  cfg = config_lib.apply_overrides(config_lib.default_config(), [*config_lib.PHYSICS_PROFILES["gpu"], *a.set])
  env = GraspEnv.create(cfg, worlds=a.worlds)
  t0 = time.perf_counter()
  report = warp_kernels.build([warp_kernels.scene_spec(env.scene)])  # in parallel, as the sweep builds them
  print(f"MuJoCo Warp kernels: {report} in {time.perf_counter() - t0:.1f} s", flush=True)
  t0 = time.perf_counter()
  state = closed_grasps(env, OBJECT_TYPES.index(a.object), a.worlds, jax.random.PRNGKey(0))
  jax.block_until_ready(state.data.qpos)
  print(f"closed {a.object} grasps for {a.worlds} worlds in {time.perf_counter() - t0:.1f} s", flush=True)
  scene = env.scene
  mx = scene.mjx_model
  put = jax.jit(jax.vmap(lambda q, v, c: scene.warp_data.replace(qpos=q, qvel=v, ctrl=c)))
  d0 = put(state.data.qpos, state.data.qvel, state.data.ctrl)

  fn = jax_route(mx, a.steps)
  t0 = time.perf_counter()
  out = jax.block_until_ready(fn(d0))
  compile_s = time.perf_counter() - t0
  walls = []
  for _ in range(a.rounds):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(d0))
    walls.append(time.perf_counter() - t0)
  jax_ms = min(walls) / a.steps * 1e3
  print(f"JAX route: {jax_ms:.3f} ms per step ({a.worlds * a.steps / min(walls):,.0f} physics steps/s), "
        f"first call {compile_s:.1f} s", flush=True)
  finite_jax = bool(jnp.all(jnp.isfinite(out.qpos)))

  sizes = {"naconmax": int(scene.warp_data._impl.naconmax), "njmax": int(scene.warp_data._impl.njmax)}
  m = mjw.put_model(scene.mj_model)
  d = warp_data_like(scene.mj_model, d0, a.worlds, **sizes)
  device = d.qpos.device
  mjw.step(m, d)  # loads the modules outside any capture
  wp.synchronize_device(device)
  if device.is_cuda:  # one graph replayed
    with wp.ScopedCapture(device=device) as cap:
      mjw.step(m, d)
    warp_ms, walls = time_steps(lambda i: wp.capture_launch(cap.graph), device, a.steps, a.rounds)
  else:
    warp_ms, walls = time_steps(lambda i: mjw.step(m, d), device, a.steps, a.rounds)
  finite_warp = bool(np.all(np.isfinite(d.qpos.numpy())))
  print(f"Warp alone{' (one CUDA graph)' if device.is_cuda else ''}: {warp_ms:.3f} ms per step "
        f"({a.worlds * a.steps / min(walls):,.0f} physics steps/s); JAX route / Warp alone {jax_ms / warp_ms:.2f}",
        flush=True)
  hoisted = None
  if device.is_cuda:  # the same one graph, captured with the step's allocations served by an Arena
    try:
      hoisted, = graphs_in_turn(m, d, device, a.steps, a.rounds, [1], hoist=True)
      hoisted["finite"] = bool(np.all(np.isfinite(d.qpos.numpy())))
      print(f"  the step's {hoisted['allocations']} allocations served from a recorded step ({hoisted['misses']} "
            f"misses): against the plain graph {hoisted['ms_per_step'] / warp_ms:.2f}", flush=True)
    except Exception as e:  # a measurement that fails is reported, the others still run
      hoisted = {"error": f"{type(e).__name__}: {e}"}
      print(f"Warp alone with the allocations served from a recorded step failed: {hoisted['error']}", flush=True)
  in_turn = []
  if device.is_cuda and a.graphs:
    counts = [int(x) for x in a.graphs.split(",")]
    for hoist in (False, True):
      try:
        in_turn += graphs_in_turn(m, d, device, a.steps, a.rounds, counts, hoist)
      except Exception as e:  # reported; the others still run
        in_turn.append({"hoisted": hoist, "error": f"{type(e).__name__}: {e}"})
        print(f"graphs in turn (hoisted {hoist}) failed: {in_turn[-1]['error']}", flush=True)
  res = {"info": info, "args": vars(a), "sizes": sizes, "graphs_in_turn": in_turn, "jax_ms_per_step": jax_ms,
         "warp_ms_per_step": warp_ms, "hoisted": hoisted, "jax_over_warp": jax_ms / warp_ms,
         "jax_first_call_s": compile_s, "finite": finite_jax and finite_warp,
         "warp_rounds_s": walls, "warp": wp.config.version}
  if a.kernels and device.is_cuda:
    res["kernels"] = kernel_times(lambda: mjw.step(m, d), top=200)
    # The same step through JAX, with Warp's kernels launched one by one on XLA's stream (no graph), timed alike.
    mx_none = model_lib.build(dataclasses.replace(cfg.sim, warp_graph_mode="none"), worlds=a.worlds).mjx_model
    one = jax.jit(jax.vmap(lambda x: mjx.step(mx_none, x)))
    jax.block_until_ready(one(d0))
    res["kernels_jax"] = kernel_times(lambda: jax.block_until_ready(one(d0)), top=200)
    res["kernels_side_by_side"] = kernels_side_by_side(res["kernels"], res["kernels_jax"])
    print("per kernel, one step, Warp alone against the JAX route (ungraphed), largest difference first:", flush=True)
    for r in res["kernels_side_by_side"][:15]:
      print(f"  warp {r['warp_ms']:8.3f} ms {r['warp_count']:4d}x  jax {r['jax_ms']:8.3f} ms {r['jax_count']:4d}x  "
            f"{r['name']}", flush=True)
    for r in res["kernels"][:15] + res["kernels"][-1:]:
      print(f"  {r['ms']:8.3f} ms {r['count']:4d}x {r['share']:6.1%}  {r['name']}", flush=True)
  write_json(a.out, "warp_step.json", res)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
