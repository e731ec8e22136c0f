"""MuJoCo Warp's CUDA-graph capture modes against each other: physics alone and the env step, same run.

    python -m benchmarks.warp_graph --out DIR [--batch 8960] [--modes warp,jax] [--periods 3] [--env]
                                    [--set sim.timestep=1/240 ...]

``sim.warp_graph_mode`` decides who captures MuJoCo Warp's kernels: "warp" (MJX's default on a GPU) captures one
graph per Warp call and replays it from a Python callback every time the call runs, so every physics step of a
``lax.scan`` goes back to Python; "jax" marks the calls as command-buffer compatible, so XLA can capture them into
its own command buffers with the loop around them. For each mode this times, on the same states (training resets of
every object type, ``--batch`` envs):

1. physics alone: one policy period of ``mjx.step`` in a ``lax.scan`` (``benchmarks.physics.physics_fn``), the
   sweep's floor;
2. with ``--env``, the env step (``GraspEnv.step`` vmapped, zero actions), the training iteration's env work.

Writes DIR/warp_graph.json after every measurement (a call cut short keeps what it measured) and prints a table; a
mode that fails when it runs is recorded with its error (``rows[].error``) and the others are still measured.
Compile (the first call) is reported apart from the timed calls.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from benchmarks.common import choice_list, device_info, timed, write_json
from mjx_grasp import config as config_lib


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--out", required=True)
  p.add_argument("--batch", type=int, default=8960)
  p.add_argument("--modes", default="warp,jax", help=f"comma-separated, from {config_lib.WARP_GRAPH_MODES}")
  p.add_argument("--periods", type=int, default=3, help="timed calls per measurement (best is kept)")
  p.add_argument("--env", action="store_true", help="also time the env step")
  p.add_argument("--set", action="append", default=[], help="config override, e.g. sim.timestep=1/240")
  args = p.parse_args(argv)
  modes = choice_list("--modes", args.modes, config_lib.WARP_GRAPH_MODES)

  from benchmarks.physics import physics_fn
  from mjx_grasp.env import GraspEnv

  info = device_info()
  print(info, flush=True)
  base = config_lib.apply_overrides(config_lib.default_config(), ["sim.impl=warp"] + args.set)
  result = {"info": info, "batch": args.batch, "overrides": args.set, "periods": args.periods, "rows": []}
  keys = jax.random.split(jax.random.PRNGKey(3), args.batch)
  for mode in modes:
    cfg = config_lib.apply_overrides(base, [f"sim.warp_graph_mode={mode}"])
    env = GraspEnv.create(cfg, worlds=args.batch)
    params = env.default_params()
    nsteps = env.substeps * 20
    t0 = time.perf_counter()
    state = jax.jit(jax.vmap(env.reset_training, in_axes=(0, None)))(keys, params)
    jax.block_until_ready(state.obs)
    reset_s = time.perf_counter() - t0
    phys = physics_fn(env, nsteps)
    try:
      first, per, _ = timed(phys, state.data, state.case, repeats=args.periods)
    except jax.errors.JaxRuntimeError as e:
      # A mode the stack cannot run (on an H100 with jax 0.11.2 and Warp 1.18, "jax": CUDA_ERROR_NOT_SUPPORTED
      # creating a child graph node) is recorded and the other modes are still compared.
      error = str(e).splitlines()[0][:500]
      result["rows"].append({"mode": mode, "part": "physics", "error": error})
      write_json(args.out, "warp_graph.json", result)
      print(f"{mode:5s} physics: failed: {error}", flush=True)
      continue
    row = {"mode": mode, "part": "physics", "physics_steps_per_call": nsteps, "first_call_s": first,
           "s_per_call": per, "physics_steps_per_s": args.batch * nsteps / per, "reset_s": reset_s}
    result["rows"].append(row)
    write_json(args.out, "warp_graph.json", result)
    print(f"{mode:5s} physics: {per * 1e3:8.1f} ms per period of {nsteps} steps, "
          f"{row['physics_steps_per_s']:,.0f} physics steps/s (first call {first:.1f} s)", flush=True)
    if args.env:
      step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, None)))
      act = jnp.zeros((args.batch, env.action_size))
      first, per, _ = timed(step, state, act, params, repeats=args.periods)
      row = {"mode": mode, "part": "env_step", "first_call_s": first, "s_per_call": per,
             "env_periods_per_s": args.batch / per}
      result["rows"].append(row)
      write_json(args.out, "warp_graph.json", result)
      print(f"{mode:5s} env step: {per * 1e3:8.1f} ms per period (first call {first:.1f} s)", flush=True)
  by = {(r["mode"], r["part"]): r["s_per_call"] for r in result["rows"] if "s_per_call" in r}
  if len(modes) > 1:
    ref = modes[0]
    for (mode, part), s in by.items():
      if mode != ref and (ref, part) in by:
        result.setdefault("speedup_vs_" + ref, {})[f"{mode}/{part}"] = by[(ref, part)] / s
    write_json(args.out, "warp_graph.json", result)
  print("| mode | part | ms per period | vs " + modes[0] + " |\n|---|---|---|---|")
  for (mode, part), s in by.items():
    r0 = by.get((modes[0], part))
    print(f"| {mode} | {part} | {s * 1e3:.1f} | {r0 / s:.3f} |" if r0 else f"| {mode} | {part} | {s * 1e3:.1f} | |")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
