"""Env throughput versus batch size, against the raw physics floor measured in the same run.

    python -m benchmarks.env --out DIR [--batches 1024,4096,8192] [--periods 3] [--per-type]

One env step = one policy period = 1/3 s of simulation (20 ticks x substeps physics steps) with sensing, grasp
metrics (14 reward samples), rewards and stage logic. The floor is ``mjx.step`` alone on the same states for the
same number of physics steps. Overhead = 1 - env rate / physics rate (target < 15%).

``--per-type`` also steps, at each batch size B, three envs of one object type each (``GraspEnv.create(cfg,
object_type)``: no colliders for the other shapes) on B/3 envs apiece, one after the other, and reports the
rate of the three together against the env of every type at B in the same run.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from benchmarks.common import device_info, write_json
from benchmarks.physics import physics_fn
from mjx_grasp import config as config_lib
from mjx_grasp.env import GraspEnv
from mjx_grasp.types import OBJECT_TYPES


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--batches", default="1024,4096,8192")
  p.add_argument("--periods", type=int, default=3, help="timed env steps per batch size")
  p.add_argument("--set", action="append", default=[])
  p.add_argument("--per-type", action="store_true", help="also time one env per object type on a third each")
  args = p.parse_args(argv)
  cfg = config_lib.apply_overrides(config_lib.default_config(), args.set)
  env = GraspEnv.create(cfg)
  info = device_info()
  print(info, flush=True)
  params = env.default_params()
  reset, step = batched_env_fns(env)
  per_period = env.substeps * 20
  phys = physics_fn(env, per_period)
  typed = {t: GraspEnv.create(cfg, object_type=t) for t in OBJECT_TYPES} if args.per_type else {}
  typed_fns = {t: batched_env_fns(e) for t, e in typed.items()}
  rows = []
  for b in [int(x) for x in args.batches.split(",")]:
    state, warm, env_wall = time_env(reset, step, b, params, args.periods, jax.random.PRNGKey(b))
    phys_wall = time_physics(phys, state, args.periods)
    row = {"batch": b, "env_periods_per_s": b / env_wall, "physics_periods_per_s": b / phys_wall,
           "env_fraction_of_physics": phys_wall / env_wall, "overhead": 1 - phys_wall / env_wall,
           "acting_fraction": float(jnp.mean(state.acting)), "warmup_s": warm}
    print(f"batch {b:6d}: env {row['env_periods_per_s']:,.2f} periods/s, physics floor "
          f"{row['physics_periods_per_s']:,.2f} periods/s, overhead {100 * row['overhead']:.1f}% "
          f"(acting fraction {row['acting_fraction']:.2f})", flush=True)
    rows.append(row)
    # Written after every measurement, so a run cut short keeps what it measured.
    write_json(args.out, "env.json", {"info": info, "timestep": cfg.sim.timestep, "rows": rows})
    if typed:
      part = -(-b // len(typed))
      walls = {}
      for t, (r_t, s_t) in typed_fns.items():
        _, w_t, walls[t] = time_env(r_t, s_t, part, params, args.periods, jax.random.PRNGKey(b + 1))
        row[f"warmup_s_{t}"] = w_t
      total = sum(walls.values())
      row.update({"per_type_batch": part, "per_type_wall_s": walls,
                  "per_type_periods_per_s": part * len(typed) / total,
                  "per_type_speedup": (part * len(typed) / total) / row["env_periods_per_s"]})
      print(f"batch {b:6d}: one env per object type ({part} each): {row['per_type_periods_per_s']:,.2f} periods/s, "
            f"{row['per_type_speedup']:.2f}x the env of every type", flush=True)
      write_json(args.out, "env.json", {"info": info, "timestep": cfg.sim.timestep, "rows": rows})
  return 0


def batched_env_fns(env: GraspEnv):
  """Jitted training reset ``(keys, params)`` and step ``(states, actions, params)`` of ``env`` over a batch."""
  return (jax.jit(jax.vmap(env.reset_training, in_axes=(0, None))),
          jax.jit(jax.vmap(env.step, in_axes=(0, 0, None))))


def time_physics(phys, state, periods: int) -> float:
  """Seconds per call of ``phys(state.data, state.case)`` (``physics_fn``), after one call that compiles."""
  jax.block_until_ready(phys(state.data, state.case))
  t0 = time.perf_counter()
  for _ in range(periods):
    d = phys(state.data, state.case)
  jax.block_until_ready(d.qpos)
  return (time.perf_counter() - t0) / periods


def time_env(reset, step, batch: int, params, periods: int, key):
  """(state after the timed steps, warm-up seconds incl. compile, seconds per env step), from ``batched_env_fns``."""
  state = reset(jax.random.split(key, batch), params)
  act = jnp.zeros((batch, 9))
  t0 = time.perf_counter()
  for _ in range(8):  # warm up through the reset phases into refinement; compile included
    state = step(state, act, params)
  jax.block_until_ready(state.obs)
  warm = time.perf_counter() - t0
  t0 = time.perf_counter()
  for _ in range(periods):
    state = step(state, act, params)
  jax.block_until_ready(state.obs)
  return state, warm, (time.perf_counter() - t0) / periods


if __name__ == "__main__":
  raise SystemExit(main())
