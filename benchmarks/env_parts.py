"""Where the env step's time goes beyond physics: the env step with one part removed at a time, in one run.

    python -m benchmarks.env_parts --out DIR [--batch 8960] [--periods 5] [--set sim.impl=warp ...]

Each variant is the grasp env (``GraspEnv``) with one part replaced by a stand-in of the same shapes, stepped on the
same batch from the same reset states, every env past its reset phases (acting, so every reward sample is taken):

- ``full``: the env as the sweep runs it;
- ``no_metrics``: the grasp metrics of the reward samples (epsilon_f, epsilon_tau, delta_cur, delta_task at every
  1/60 s tick) return zeros;
- ``no_reset_forward``: the knock-over retry's fresh physics state, computed for every env in every period and kept
  only where an env retries, skips its ``mjx.forward`` (``mjx.step`` recomputes every derived quantity from qpos,
  qvel and ctrl, so the trajectories are those of ``full``);
- ``physics``: ``mjx.step`` alone for the period's physics steps on the same states (the floor).

The part's cost is ``full`` minus the variant, per period; what no variant removes (the contact sensors' per-substep
reduction and time window, controls, observation, stage logic, the selects of the state) is the rest. The stand-ins
change what the env computes, not what it costs to simulate, so their outcomes are not results: only the times are
reported.
"""

from __future__ import annotations

import argparse
import contextlib

import jax
import jax.numpy as jnp
from mujoco import mjx

from benchmarks.common import device_info, write_json
from benchmarks.env import batched_env_fns, time_env, time_physics
from benchmarks.physics import physics_fn
from mjx_grasp import config as config_lib
from mjx_grasp import metrics
from mjx_grasp.env import GraspEnv


class NoMetricsEnv(GraspEnv):
  """The grasp metrics of every reward sample are zeros."""

  def quality(self, c, center, case):
    z, n, f = jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32), jnp.zeros((), bool)
    return metrics.GraspQuality(epsilon_f=z, epsilon_tau=z, delta_cur=z, delta_task=z, num_contacts=n,
                                enough_contacts=f, force_origin_inside=f, torque_origin_inside=f, finite_input=f)


@contextlib.contextmanager
def _forward_skipped():
  """While tracing inside it, ``mjx.forward`` returns its data unchanged."""
  real = mjx.forward
  mjx.forward = lambda m, d: d
  try:
    yield
  finally:
    mjx.forward = real


class NoResetForwardEnv(GraspEnv):
  """Fresh physics states without ``mjx.forward`` (``mjx.step`` recomputes what it would set)."""

  def _initial_data(self, mx, case, pose):
    with _forward_skipped():
      return super()._initial_data(mx, case, pose)


VARIANTS = {"full": GraspEnv, "no_metrics": NoMetricsEnv, "no_reset_forward": NoResetForwardEnv}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--batch", type=int, default=8960, help="envs in one batch (the sweep's 280 models x 32 envs)")
  p.add_argument("--periods", type=int, default=5, help="timed env steps per variant")
  p.add_argument("--set", action="append", default=[], help="KEY=VALUE config overrides, e.g. sim.impl=warp")
  args = p.parse_args(argv)
  cfg = config_lib.apply_overrides(config_lib.default_config(), args.set)
  info = device_info()
  print(info, flush=True)
  scene = GraspEnv.create(cfg, worlds=args.batch).scene  # one scene for every variant and the floor
  rows, state = {}, None
  for name, cls in VARIANTS.items():
    env = cls(cfg=cfg, scene=scene)
    params = env.default_params()
    reset, step = batched_env_fns(env)
    st, warm, wall = time_env(reset, step, args.batch, params, args.periods, jax.random.PRNGKey(0))
    state = st if state is None else state
    rows[name] = {"s_per_period": wall, "periods_per_s": args.batch / wall, "warmup_s": warm,
                  "acting_fraction": float(jnp.mean(st.acting))}
    print(f"{name:17s} {wall * 1e3:9.2f} ms per period ({args.batch / wall:,.0f} env periods/s; warm-up and compile "
          f"{warm:.1f} s; acting {rows[name]['acting_fraction']:.2f})", flush=True)
    write_json(args.out, "env_parts.json", {"info": info, "batch": args.batch, "overrides": args.set, "rows": rows})
    del env, reset, step, st
  env = GraspEnv(cfg=cfg, scene=scene)
  phys_s = time_physics(physics_fn(env, env.substeps * 20), state, args.periods)
  rows["physics"] = {"s_per_period": phys_s, "periods_per_s": args.batch / phys_s}
  full = rows["full"]["s_per_period"]
  parts = {"physics": phys_s, "metrics": full - rows["no_metrics"]["s_per_period"],
           "reset_forward": full - rows["no_reset_forward"]["s_per_period"]}
  parts["rest"] = full - sum(parts.values())
  print(f"\nbatch {args.batch}, {info['device']}: one env period {full * 1e3:.2f} ms", flush=True)
  print("| part | ms per period | share |\n|---|---|---|")
  for k, v in parts.items():
    print(f"| {k} | {v * 1e3:.2f} | {v / full:.1%} |")
  write_json(args.out, "env_parts.json", {"info": info, "batch": args.batch, "overrides": args.set, "rows": rows,
                                          "parts_s_per_period": parts})
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
