"""Env throughput versus batch size, against the raw physics floor measured in the same run.

    python -m benchmarks.env --out DIR [--batches 1024,4096,8192] [--periods 3]

One env step = one policy period = 1/3 s of simulation (20 ticks x substeps physics steps) with sensing, grasp
metrics (14 reward samples), rewards and stage logic. The floor is ``mjx.step`` alone on the same states for the
same number of physics steps. Overhead = 1 - env rate / physics rate (target < 15%).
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


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--batches", default="1024,4096,8192")
  p.add_argument("--periods", type=int, default=3, help="timed env steps per batch size")
  p.add_argument("--set", action="append", default=[])
  args = p.parse_args(argv)
  cfg = config_lib.apply_overrides(config_lib.default_config(), args.set)
  env = GraspEnv.create(cfg)
  info = device_info()
  print(info, flush=True)
  params = env.default_params()
  reset = jax.jit(jax.vmap(env.reset_training, in_axes=(0, None)))
  step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, None)))
  per_period = env.substeps * 20
  phys = physics_fn(env, per_period)
  rows = []
  for b in [int(x) for x in args.batches.split(",")]:
    state = reset(jax.random.split(jax.random.PRNGKey(b), b), params)
    act = jnp.zeros((b, 9))
    t0 = time.perf_counter()
    for _ in range(8):  # warm up through the reset phases into refinement; compile included
      state = step(state, act, params)
    jax.block_until_ready(state.obs)
    warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(args.periods):
      state = step(state, act, params)
    jax.block_until_ready(state.obs)
    env_wall = (time.perf_counter() - t0) / args.periods
    jax.block_until_ready(phys(state.data, state.case))
    t0 = time.perf_counter()
    for _ in range(args.periods):
      d = phys(state.data, state.case)
    jax.block_until_ready(d.qpos)
    phys_wall = (time.perf_counter() - t0) / args.periods
    row = {"batch": b, "env_periods_per_s": b / env_wall, "physics_periods_per_s": b / phys_wall,
           "env_fraction_of_physics": phys_wall / env_wall, "overhead": 1 - phys_wall / env_wall,
           "acting_fraction": float(jnp.mean(state.acting)), "warmup_s": warm}
    rows.append(row)
    print(f"batch {b:6d}: env {row['env_periods_per_s']:,.2f} periods/s, physics floor "
          f"{row['physics_periods_per_s']:,.2f} periods/s, overhead {100 * row['overhead']:.1f}%", flush=True)
    # Written after every batch size, so a run cut short keeps what it measured.
    write_json(args.out, "env.json", {"info": info, "timestep": cfg.sim.timestep, "rows": rows})
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
