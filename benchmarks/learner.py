"""The SAC learner alone: seconds per training iteration of M model-batched models, with and without gradient steps.

    python -m benchmarks.learner --out DIR [--models 40,160,280] [--iters 20] [--set sac.KEY=VALUE ...]

Each model runs the sweep's training iteration (``train.make_train`` vmapped over models by ``train.make_batched``:
acting, storing into its replay buffer, ``sac.grad_steps_per_iter`` gradient steps of batch ``sac.batch_size``) on a
free env of the grasp env's sizes (70 observation values, 9 actions, 32 envs per model, episodes of 28 steps), so
the time is the learner's and the buffer's, not the physics'. Every size runs twice, with the preset's gradient steps
and with none; the difference is the gradient steps' cost, reported per iteration and per gradient step. The first
call (which may compile) apart; best of 3 later calls of ``--iters`` iterations, once the replay buffers hold their
``learning_starts``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
from flax import struct

from benchmarks.common import device_info, write_json
from mjx_grasp import config as config_lib
from mjx_grasp import train

OBS_SIZE, ACTION_SIZE, EPISODE_STEPS = 70, 9, 28


@struct.dataclass
class FreeState:
  obs: jax.Array
  reward: jax.Array
  done: jax.Array
  nonfinite: jax.Array
  episode_return: jax.Array
  lift_success: jax.Array
  hold_success: jax.Array
  object_type: jax.Array
  step_count: jax.Array
  reward_terms: jax.Array


class FreeEnv:
  """An env of the grasp env's sizes whose step costs almost nothing: the observation is a fixed function of the
  action, the reward the action's mean, and an episode ends after EPISODE_STEPS steps."""

  observation_size = OBS_SIZE
  action_size = ACTION_SIZE

  def reset(self, key):
    obs = jax.random.uniform(key, (OBS_SIZE,), jnp.float32)
    z = jnp.zeros((), jnp.float32)
    f = jnp.zeros((), bool)
    return FreeState(obs=obs, reward=z, done=f, nonfinite=f, episode_return=z, lift_success=f, hold_success=f,
                     object_type=jnp.zeros((), jnp.int32), step_count=jnp.zeros((), jnp.int32),
                     reward_terms=jnp.zeros((2,), jnp.float32))

  def step(self, state, action):
    obs = jnp.roll(state.obs, 1).at[:ACTION_SIZE].set(0.5 + 0.5 * action)
    reward = jnp.mean(action)
    steps = state.step_count + 1
    return state.replace(obs=obs, reward=reward, done=steps >= EPISODE_STEPS, episode_return=state.episode_return
                         + reward, step_count=steps, reward_terms=jnp.stack([reward, 0.0]))


def measure(sac_cfg, models: int, iters: int) -> dict:
  fns = train.make_batched(train.make_train(FreeEnv(), sac_cfg))
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(models))
  ts = fns.init(keys)
  warm = -(-sac_cfg.learning_starts // sac_cfg.num_envs) + 1
  ts, _ = fns.run_chunk(ts, warm)  # the buffers pass learning_starts: every later iteration learns
  # run_chunk donates its state, so each timed call continues from the last one's.
  walls = []
  for _ in range(4):
    before = int(jnp.sum(ts.grad_steps))
    t0 = time.perf_counter()
    ts = jax.block_until_ready(fns.run_chunk(ts, iters)[0])
    walls.append(time.perf_counter() - t0)
  best = min(walls[1:])
  return {"models": models, "grad_steps_per_iter": sac_cfg.grad_steps_per_iter, "iters": iters,
          "first_call_s": walls[0], "wall_s": best, "s_per_iter": best / iters,
          "grad_steps_last_call": int(jnp.sum(ts.grad_steps)) - before}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--models", default="40,160,280")
  p.add_argument("--iters", type=int, default=20)
  p.add_argument("--set", action="append", default=[], help="sac.KEY=VALUE overrides")
  args = p.parse_args(argv)
  sac = config_lib.apply_overrides(config_lib.default_config(), args.set).sac
  info = device_info()
  print(info, flush=True)
  rows = []
  for m in [int(x) for x in args.models.split(",")]:
    pair = {}
    for g in (sac.grad_steps_per_iter, 0):
      r = measure(dataclasses.replace(sac, grad_steps_per_iter=g), m, args.iters)
      rows.append(r)
      pair[g] = r
      print(f"models {m:4d} grad steps/iter {g:3d}: {r['s_per_iter'] * 1e3:8.2f} ms per iteration "
            f"(first call {r['first_call_s']:.1f} s)", flush=True)
    g = sac.grad_steps_per_iter
    if g:
      learn = pair[g]["s_per_iter"] - pair[0]["s_per_iter"]
      print(f"models {m:4d}: gradient steps {learn * 1e3:.2f} ms per iteration, {learn / g * 1e3:.3f} ms per "
            f"model-batched gradient step, {m * g / learn:,.0f} model gradient steps/s", flush=True)
    sac_info = {"batch_size": sac.batch_size, "num_envs": sac.num_envs, "grad_steps_per_iter": sac.grad_steps_per_iter,
                "hidden_layers": list(sac.hidden_layers), "replay_size": sac.replay_size}
    write_json(args.out, "learner.json", {"info": info, "sac": sac_info, "rows": rows})  # after every size
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
