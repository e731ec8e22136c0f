"""Cost of the colliders of the two inactive object shapes: MJX physics with every pad-object pair versus a scene
that keeps only the active object's ``<pair>`` elements, measured in one run.

    python -m benchmarks.pairs --out DIR [--batch 16] [--steps 20] [--objects box,cylinder,sphere]

The scene carries all three object shapes on one body (the inactive two shrunk inside the active one), so every env
collides the 7 pads with the box, the cylinder mesh and the sphere, and the palm with the sphere mount: 39 geom
pairs. A scene built for one object type alone needs 15 (box, cylinder) or 23 (sphere, with its mount). Both start
from the same closed MuJoCo C grasp at case A (fingers servoed to 2.6 rad, 600 steps) replicated over the batch;
physics steps/s = batch x steps / wall time (best of 5, compile apart). It also reports how far the two runs' joint
positions drift apart, to show that the pruned pairs never carried contact.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from benchmarks.common import device_info, write_json
from mjx_grasp import config as config_lib
from mjx_grasp import env as env_lib
from mjx_grasp import model as model_lib

SIZES = {"box": (0.05, 0.05, 0.1), "cylinder": (0.03, 0.12, 0.0), "sphere": (0.045, 0.0, 0.0)}
MASS = 0.3


def rate(m: mujoco.MjModel, d: mujoco.MjData, batch: int, steps: int) -> tuple[float, float, np.ndarray]:
  mx = mjx.put_model(m)
  d0 = mjx.make_data(m).replace(qpos=jnp.asarray(d.qpos), qvel=jnp.asarray(d.qvel), ctrl=jnp.asarray(d.ctrl))
  states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), d0)

  def run(dd):
    dd, _ = jax.lax.scan(lambda s, _: (mjx.step(mx, s), None), dd, None, length=steps)
    return dd.qpos

  fn = jax.jit(jax.vmap(run))
  t0 = time.perf_counter()
  q = jax.block_until_ready(fn(states))
  first = time.perf_counter() - t0
  best = float("inf")
  for _ in range(5):
    t0 = time.perf_counter()
    q = jax.block_until_ready(fn(states))
    best = min(best, time.perf_counter() - t0)
  return batch * steps / best, first - best, np.asarray(q)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--batch", type=int, default=16)
  p.add_argument("--steps", type=int, default=20)
  p.add_argument("--objects", default="box,cylinder,sphere")
  args = p.parse_args(argv)
  sim = config_lib.default_config().sim
  info = device_info()
  print(info, flush=True)
  rows = []
  for name in args.objects.split(","):
    if name not in SIZES:
      raise SystemExit(f"--objects: unknown object type {name!r}; choose from {','.join(SIZES)}")
    full = model_lib.load_mj_model(name, np.array(SIZES[name]), MASS, sim=sim)
    case = model_lib.case_from_object(name, np.array(SIZES[name]), MASS)
    d = env_lib.mujoco_c_grasp(full, case, (2.6, 2.6, 2.6), steps=600)
    r_all, c_all, q_all = rate(full, d, args.batch, args.steps)
    pruned = model_lib.load_mj_model(name, np.array(SIZES[name]), MASS, sim=sim, pairs="object")
    r_act, c_act, q_act = rate(pruned, d, args.batch, args.steps)
    row = {"object": name, "batch": args.batch, "steps": args.steps, "pairs_all": int(full.npair),
           "pairs_active": int(pruned.npair), "steps_per_s_all": r_all, "steps_per_s_active": r_act,
           "ratio": r_act / r_all, "compile_s_all": c_all, "compile_s_active": c_act,
           "finite": bool(np.isfinite(q_all).all() and np.isfinite(q_act).all()),
           "max_abs_qpos_difference": float(np.max(np.abs(q_all - q_act)))}
    rows.append(row)
    print(f"{name:8s} {row['pairs_all']} pairs {r_all:10,.0f} steps/s | {row['pairs_active']} pairs {r_act:10,.0f} "
          f"steps/s | ratio {row['ratio']:.2f} | max |dqpos| {row['max_abs_qpos_difference']:.1e}", flush=True)
    write_json(args.out, "pairs.json", {"info": info, "timestep": sim.timestep, "iterations": sim.iterations,
                                        "rows": rows})
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
