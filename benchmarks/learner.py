"""The SAC learner alone: seconds per training iteration of M model-batched models, with and without gradient steps.

    python -m benchmarks.learner --out DIR [--models 40,160,280] [--iters 20] [--max-wait W]
                                 [--capacities 1.0,0.8] [--set sac.KEY=VALUE ...]

Each model runs the sweep's training iteration (``train.make_train`` vmapped over models by ``train.make_batched``:
acting, storing into its replay buffer, ``sac.grad_steps_per_iter`` gradient steps of batch ``sac.batch_size``) on a
free env of the grasp env's sizes (70 observation values, 9 actions, 32 envs per model, episodes of 28 policy
steps), so the time is the learner's and the buffer's, not the physics'. Every size runs without gradient steps and
with the preset's, once per ``--capacities`` value (``sac.learn_capacity``: the share of models whose learning
blocks an iteration computes when no more are due); the difference is the gradient steps' cost, reported per
iteration and per model gradient step, with the share of models due per iteration and the share of iterations in
which more were due than the capacity. With ``--max-wait W`` each episode starts with a reset phase of a uniform
0..W steps (W = 22 gives about the sweep's acting fraction, 0.72), so models are due in about that share of
iterations, each in its own. The first call (which may compile) apart; best of 3 later calls of ``--iters``
iterations, once the replay buffers hold their ``learning_starts``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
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
  wait: jax.Array
  acting: jax.Array


class FreeEnv:
  """An env of the grasp env's sizes whose step costs almost nothing: the observation is a fixed function of the
  action, the reward the action's mean, and an episode ends after EPISODE_STEPS policy steps. With ``max_wait`` W > 0
  an episode first spends a uniform 0..W steps in a reset phase (not acting), as the grasp env's episodes spend
  periods approaching, closing and lifting: each model's envs then act in a share of its iterations that varies
  from model to model, as in the sweep."""

  observation_size = OBS_SIZE
  action_size = ACTION_SIZE

  def __init__(self, max_wait: int = 0):
    self.max_wait = int(max_wait)

  def reset(self, key):
    k_obs, k_wait = jax.random.split(key)
    obs = jax.random.uniform(k_obs, (OBS_SIZE,), jnp.float32)
    z = jnp.zeros((), jnp.float32)
    f = jnp.zeros((), bool)
    wait = jax.random.randint(k_wait, (), 0, self.max_wait + 1)
    return FreeState(obs=obs, reward=z, done=f, nonfinite=f, episode_return=z, lift_success=f, hold_success=f,
                     object_type=jnp.zeros((), jnp.int32), step_count=jnp.zeros((), jnp.int32),
                     reward_terms=jnp.zeros((2,), jnp.float32), wait=wait, acting=wait == 0)

  def step(self, state, action):
    waiting = state.wait > 0
    obs = jnp.roll(state.obs, 1).at[:ACTION_SIZE].set(0.5 + 0.5 * action)
    reward = jnp.where(waiting, 0.0, jnp.mean(action))
    steps = state.step_count + jnp.where(waiting, 0, 1)
    wait = jnp.maximum(state.wait - 1, 0)
    return state.replace(obs=jnp.where(waiting, state.obs, obs), reward=reward, done=steps >= EPISODE_STEPS,
                         episode_return=state.episode_return + reward, step_count=steps,
                         reward_terms=jnp.stack([reward, 0.0]), wait=wait, acting=wait == 0)


def measure(sac_cfg, models: int, iters: int, max_wait: int = 0) -> dict:
  fns = train.make_batched(train.make_train(FreeEnv(max_wait), sac_cfg))
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(models))
  ts = fns.init(keys)
  warm = -(-sac_cfg.learning_starts // sac_cfg.num_envs) + 1 + 2 * max_wait
  ts, _ = fns.run_chunk(ts, warm)  # the buffers pass learning_starts: every later iteration may learn
  # run_chunk donates its state, so each timed call continues from the last one's.
  walls, learned = [], []
  for _ in range(4):
    before = int(jnp.sum(ts.grad_steps))
    t0 = time.perf_counter()
    ts, log = fns.run_chunk(ts, iters)
    ts = jax.block_until_ready(ts)
    walls.append(time.perf_counter() - t0)
    learned.append(np.asarray(log.learned))  # (M, iters)
  best = min(walls[1:])
  due = np.concatenate(learned[1:], axis=1).sum(axis=0)  # models due per iteration
  k = train.learn_capacity(sac_cfg, models)
  return {"models": models, "grad_steps_per_iter": sac_cfg.grad_steps_per_iter, "iters": iters,
          "learn_capacity": sac_cfg.learn_capacity, "capacity_models": k, "max_wait": max_wait,
          "first_call_s": walls[0], "wall_s": best, "s_per_iter": best / iters,
          "grad_steps_last_call": int(jnp.sum(ts.grad_steps)) - before,
          "due_share": float(due.mean() / models), "over_capacity_share": float(np.mean(due > k))}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--models", default="40,160,280")
  p.add_argument("--iters", type=int, default=20)
  p.add_argument("--max-wait", type=int, default=0,
                 help="reset phase of up to this many steps before each episode (0: every env acts every step)")
  p.add_argument("--capacities", default="",
                 help="comma-separated sac.learn_capacity values to time against each other (default: the preset's)")
  p.add_argument("--set", action="append", default=[], help="sac.KEY=VALUE overrides")
  args = p.parse_args(argv)
  sac = config_lib.apply_overrides(config_lib.default_config(), args.set).sac
  caps = [float(x) for x in args.capacities.split(",") if x.strip()] or [sac.learn_capacity]
  info = device_info()
  print(info, flush=True)
  rows = []
  for m in [int(x) for x in args.models.split(",")]:
    r0 = measure(dataclasses.replace(sac, grad_steps_per_iter=0), m, args.iters, args.max_wait)
    rows.append(r0)
    print(f"models {m:4d} no gradient steps: {r0['s_per_iter'] * 1e3:8.2f} ms per iteration", flush=True)
    g = sac.grad_steps_per_iter
    for cap in caps if g else []:
      r = measure(dataclasses.replace(sac, learn_capacity=cap), m, args.iters, args.max_wait)
      rows.append(r)
      learn = r["s_per_iter"] - r0["s_per_iter"]
      print(f"models {m:4d} capacity {cap:.2f} ({r['capacity_models']} models): {r['s_per_iter'] * 1e3:8.2f} ms per "
            f"iteration, learner {learn * 1e3:.2f} ms; due share {r['due_share']:.2f}, iterations over capacity "
            f"{r['over_capacity_share']:.0%}; {r['grad_steps_last_call'] / (learn * args.iters):,.0f} model "
            f"gradient steps/s (first call {r['first_call_s']:.1f} s)", flush=True)
    sac_info = {"batch_size": sac.batch_size, "num_envs": sac.num_envs, "grad_steps_per_iter": sac.grad_steps_per_iter,
                "hidden_layers": list(sac.hidden_layers), "replay_size": sac.replay_size}
    write_json(args.out, "learner.json", {"info": info, "sac": sac_info, "max_wait": args.max_wait,
                                          "rows": rows})  # after every size
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
