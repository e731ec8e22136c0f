"""The env step with MuJoCo's sensors at every substep against only where the env reads them, same states, same run.

    python -m benchmarks.sensor_substeps --out DIR [--batch 8960] [--impl warp] [--warm-periods 8] [--rounds 3]
                                         [--set sim.timestep=1/240 ...]

``sim.sensor_substeps`` = "all" evaluates the scene's sensors at every physics step of a period, "read" only at those
whose readings the env uses (each tick's last substep and the observation window). From ``--batch`` training resets
(every object type), the envs are first stepped ``--warm-periods`` periods with zero actions (through the approach
and the closing, so the hands touch their objects as in training); then both env steps are timed on those same
states, alternating (all, read, all, read, ...) for ``--rounds`` rounds, and the best call of each is kept. Each
mode's first call (on the reset states: compile included) is reported apart. Writes DIR/sensor_substeps.json and
prints a table with the ratio.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from benchmarks.common import device_info, write_json
from mjx_grasp import config as config_lib
from mjx_grasp.env import GraspEnv

MODES = ("all", "read")


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--out", required=True)
  p.add_argument("--batch", type=int, default=8960)
  p.add_argument("--impl", default="warp", choices=("jax", "warp"))
  p.add_argument("--warm-periods", type=int, default=8, help="periods stepped before timing")
  p.add_argument("--rounds", type=int, default=3, help="timed calls of each mode, alternating")
  p.add_argument("--set", action="append", default=[], help="config override, e.g. sim.timestep=1/240")
  args = p.parse_args(argv)
  if args.batch < 1 or args.rounds < 1 or args.warm_periods < 0:
    raise SystemExit("--batch and --rounds must be >= 1 and --warm-periods >= 0")
  info = device_info()
  print(info, flush=True)
  base = config_lib.apply_overrides(config_lib.default_config(), [f"sim.impl={args.impl}"] + args.set)
  result = {"info": info, "batch": args.batch, "impl": args.impl, "overrides": args.set,
            "warm_periods": args.warm_periods, "rounds": args.rounds}
  steps, params = {}, None
  for mode in MODES:
    env = GraspEnv.create(config_lib.apply_overrides(base, [f"sim.sensor_substeps={mode}"]), worlds=args.batch)
    params = env.default_params()
    steps[mode] = jax.jit(jax.vmap(env.step, in_axes=(0, 0, None)))
    if mode == MODES[0]:
      keys = jax.random.split(jax.random.PRNGKey(3), args.batch)
      state = jax.jit(jax.vmap(env.reset_training, in_axes=(0, None)))(keys, params)
      act = jnp.zeros((args.batch, env.action_size))
  first = {}
  for mode in MODES:  # each first call, on the reset states: compile (and MuJoCo Warp's kernel builds) included
    t0 = time.perf_counter()
    jax.block_until_ready(steps[mode](state, act, params).obs)
    first[mode] = time.perf_counter() - t0
    print(f"{mode}: first call {first[mode]:.1f} s", flush=True)
  t0 = time.perf_counter()
  for _ in range(args.warm_periods):
    state = steps["all"](state, act, params)
  jax.block_until_ready(state.obs)
  result["warm_s"] = time.perf_counter() - t0
  result["acting_share"] = float(jnp.mean(state.acting))
  print(f"warmed {args.warm_periods} periods in {result['warm_s']:.1f} s, acting share {result['acting_share']:.2f}",
        flush=True)
  times = {m: [] for m in MODES}
  for i in range(args.rounds):
    for mode in MODES:
      t0 = time.perf_counter()
      jax.block_until_ready(steps[mode](state, act, params).obs)
      times[mode].append(time.perf_counter() - t0)
      print(f"round {i + 1}: {mode} {times[mode][-1] * 1e3:.1f} ms", flush=True)
  result["rows"] = [{"sensor_substeps": m, "first_call_s": first[m], "s_per_period": min(times[m]),
                     "calls_s": times[m], "env_periods_per_s": args.batch / min(times[m])} for m in MODES]
  result["read_time_vs_all"] = min(times["read"]) / min(times["all"])
  write_json(args.out, "sensor_substeps.json", result)
  print(f"batch {args.batch}, {args.impl}, acting share {result['acting_share']:.2f}\n"
        "| sensor_substeps | ms per period | first call s |\n|---|---|---|")
  for r in result["rows"]:
    print(f"| {r['sensor_substeps']} | {r['s_per_period'] * 1e3:.1f} | {r['first_call_s']:.1f} |")
  print(f"read / all: {result['read_time_vs_all']:.3f}")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
