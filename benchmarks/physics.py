"""Raw MJX physics throughput of the grasp scene versus batch size, per object type, and the MuJoCo C peer.

    python -m benchmarks.physics --out DIR [--batches 256,1024,4096,16384] [--steps 200] [--peer-threads 16]

Each env holds a closed grasp (reset, approach, close until contact and settle run first), so the contact load is
the one training sees (at most 4,096 distinct grasps, repeated for larger batches). Physics steps/s = batch x
substeps / wall time, compile time apart. The peer is MuJoCo C through ``mujoco.rollout`` on all CPU cores, from the
same grasp states.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from benchmarks.common import device_info, timed, write_json
from mjx_grasp import cases as cases_lib
from mjx_grasp import config as config_lib
from mjx_grasp import model as model_lib
from mjx_grasp.env import GraspEnv
from mjx_grasp.types import OBJECT_TYPES


def closed_grasps(env: GraspEnv, object_type: int, batch: int, key, periods: int = 6, pool: int = 4096):
  """A batch of env states of one object type after reset, closing and settling (zero actions).

  At most ``pool`` distinct grasps are simulated (one compiled reset and step for every batch size and object type);
  a larger batch repeats them. Setting up 16,384 distinct grasps took 181 s of a GPU call (H200), more than timing
  the physics itself; repeated grasps carry the same contact load.
  """
  n = min(pool, batch)
  cand = jax.vmap(cases_lib.sample_training_case)(jax.random.split(key, 4 * n + 64))
  pick = np.flatnonzero(np.asarray(cand.object_type) == object_type)[:n]
  cases = jax.tree_util.tree_map(lambda x: x[pick], cand)
  reset, step = _jitted(env)
  state = reset(jax.random.split(jax.random.fold_in(key, 1), n), cases)
  for _ in range(periods):
    state = step(state)
  rows = np.arange(batch) % n
  return jax.tree_util.tree_map(lambda x: x[rows], state)


_JITTED = {}


def _jitted(env: GraspEnv):
  """One jitted batched reset/step per env, so every object type reuses the same compiled functions."""
  if id(env) not in _JITTED:
    _JITTED[id(env)] = (jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(lambda s: env.step(s, jnp.zeros(9)))))
  return _JITTED[id(env)]


def physics_fn(env: GraspEnv, nsteps: int):
  scene = env.scene

  def one(d, case):
    mx = model_lib.apply_case(scene, case)
    d, _ = jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), d, None, length=nsteps)
    return d

  return jax.jit(jax.vmap(one))


def mujoco_c_peer(env: GraspEnv, state, object_type: str, batch: int, nsteps: int, nthread: int) -> dict:
  import mujoco
  from mujoco import rollout

  case = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), state.case)
  m = model_lib.load_mj_model(object_type, case.size, float(case.mass), sim=env.cfg.sim)
  d = mujoco.MjData(m)
  spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
  nstate = mujoco.mj_stateSize(m, spec)
  qpos = np.asarray(state.data.qpos[:batch])
  qvel = np.asarray(state.data.qvel[:batch])
  init = np.zeros((batch, nstate))
  for i in range(batch):
    d.qpos[:] = qpos[i]
    d.qvel[:] = qvel[i]
    mujoco.mj_getState(m, d, init[i], spec)
  ctrl = np.tile(np.asarray(state.data.ctrl[:batch])[:, None, :], (1, nsteps, 1))
  datas = [mujoco.MjData(m) for _ in range(nthread)]
  with rollout.Rollout(nthread=nthread) as r:
    r.rollout(m, datas, init[: min(batch, nthread)], ctrl[: min(batch, nthread)])  # warm up
    t0 = time.perf_counter()
    r.rollout(m, datas, init, ctrl)
    wall = time.perf_counter() - t0
  return {"batch": batch, "nsteps": nsteps, "threads": nthread, "wall_s": wall,
          "physics_steps_per_s": batch * nsteps / wall}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--batches", default="256,1024,4096,16384")
  p.add_argument("--steps", type=int, default=200, help="physics steps per timed call")
  p.add_argument("--objects", default=",".join(OBJECT_TYPES))
  p.add_argument("--peer-threads", type=int, default=os.cpu_count())
  p.add_argument("--peer-batch", type=int, default=1024)
  p.add_argument("--set", action="append", default=[])
  args = p.parse_args(argv)
  cfg = config_lib.apply_overrides(config_lib.default_config(), args.set)
  env = GraspEnv.create(cfg)
  batches = [int(b) for b in args.batches.split(",")]
  info = device_info()
  print(info, flush=True)
  rows, peers = [], []
  fn = physics_fn(env, args.steps)  # one compile per batch size, shared by the object types
  for name in args.objects.split(","):
    t = OBJECT_TYPES.index(name)
    t0 = time.time()
    big = closed_grasps(env, t, max(batches), jax.random.PRNGKey(t))
    jax.block_until_ready(big.obs)
    print(f"{name}: closed grasps for batch {max(batches)} in {time.time() - t0:.1f} s (env compile included)",
          flush=True)
    for b in batches:
      sub = jax.tree_util.tree_map(lambda x: x[:b], big)
      first, best, out = timed(fn, sub.data, sub.case)
      ok = bool(jnp.all(jnp.isfinite(out.qpos)))
      row = {"object": name, "batch": b, "steps": args.steps, "compile_s": first - best, "wall_s": best,
             "physics_steps_per_s": b * args.steps / best,
             "policy_periods_per_s": b * args.steps / best / (env.substeps * 20), "finite": ok,
             "contacts_active_mean": float(jnp.mean(jnp.sum(env_contacts_active(env, out), axis=-1)))}
      rows.append(row)
      print(f"{name:8s} batch {b:6d}: {row['physics_steps_per_s']:,.0f} physics steps/s "
            f"({row['policy_periods_per_s']:,.0f} periods/s), compile {row['compile_s']:.1f}s", flush=True)
    if args.peer_threads:
      pr = mujoco_c_peer(env, big, name, min(args.peer_batch, max(batches)), args.steps, args.peer_threads)
      pr["object"] = name
      peers.append(pr)
      print(f"{name:8s} MuJoCo C rollout, {pr['threads']} threads: {pr['physics_steps_per_s']:,.0f} steps/s",
            flush=True)
    # Written after every object type, so a run cut short keeps what it measured.
    payload = {"info": info, "timestep": cfg.sim.timestep, "iterations": cfg.sim.iterations, "mjx": rows,
               "mujoco_c": peers}
    write_json(args.out, "physics.json", payload)
  return 0


def env_contacts_active(env: GraspEnv, d):
  return jax.vmap(lambda dd: env.contacts(dd).active)(d)


if __name__ == "__main__":
  raise SystemExit(main())
