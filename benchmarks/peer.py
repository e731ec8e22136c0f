"""The peer, measured: stable-baselines3 SAC with the paper's settings on the Gymnasium env under MuJoCo C, one model
per core, as the original system trained (one SB3 process per model, the physics on the CPU).

    python -m benchmarks.peer --out DIR [--procs 16] [--steps 2000] [--test-episodes 24] [--set sim.timestep=1/240]
        [--algo sac|random] [--ours-s 739.5]

Each of ``--procs`` processes (pinned to its own core, one thread for XLA and for torch) builds
``mjx_grasp.gym.GraspRefinementEnv`` (eps_delta reward, full sensing, the overrides given: MuJoCo C unless they name
``sim.impl``), trains SB3 SAC for ``--steps`` policy steps (``--algo random``: random actions, no learning, the env
alone) and then runs ``--test-episodes`` deterministic test episodes on evenly spaced authors' cases. The JSON has
every model's times and the projection of the paper's protocol (280 models x 25,000 steps, 240 test episodes each)
on ``--procs`` cores from the measured rates: a measured slice scaled by step and episode counts, labelled as such.
``--ours-s`` (the project's measured protocol wall time) gives the ratio.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import sys
import time

from benchmarks.common import device_info, write_json
from mjx_grasp.study.progress import heartbeat

#: The original's SB3 SAC settings (docs/fidelity.md; mjx_grasp.gym's docstring).
SAC_KWARGS = dict(learning_rate=1e-4, buffer_size=1_000_000, batch_size=64, gamma=0.99, tau=1e-4,
                  train_freq=(32, "step"), gradient_steps=32, learning_starts=100, ent_coef=0.01)
PROTOCOL_MODELS, PROTOCOL_STEPS, PROTOCOL_TESTS, N_CASES = 280, 25_000, 240, 240
#: Training steps between two progress lines of a model.
REPORT_EVERY_STEPS = 250


def _say(text: str) -> None:
  print(text, flush=True)


def _worker(args) -> dict:
  index, algo, steps, n_tests, overrides = args
  with_core = hasattr(os, "sched_setaffinity")
  if with_core:
    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cores[index % len(cores)]})
  import numpy as np

  from mjx_grasp.gym import GraspRefinementEnv

  t0 = time.time()
  env = GraspRefinementEnv(reward="eps_delta", sensing="full", overrides=tuple(overrides), cases="authors")
  env.reset(seed=index)
  out = {"index": index, "build_s": time.time() - t0}
  _say(f"model {index}: env built and compiled in {out['build_s']:.0f} s; training {steps} steps ({algo})")
  t1 = time.time()

  def progress(done: int) -> None:
    if done and done % REPORT_EVERY_STEPS == 0 and done < steps:
      rate = done / max(time.time() - t1, 1e-9)
      _say(f"model {index}: step {done}/{steps}, {rate:.1f} steps/s, ETA {(steps - done) / rate:.0f} s")
  if algo == "sac":
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)

    class Progress(BaseCallback):
      def _on_step(self) -> bool:
        progress(self.num_timesteps)
        return True

    model = SAC("MlpPolicy", env, seed=index, verbose=0, **SAC_KWARGS)
    model.learn(total_timesteps=steps, callback=Progress())
    act = lambda obs: model.predict(obs, deterministic=True)[0]
  else:
    rng = np.random.default_rng(index)
    env.action_space.seed(index)
    done = True
    for k in range(steps):
      progress(k)
      if done:
        env.reset()
      _, _, term, trunc, _ = env.step(env.action_space.sample())
      done = term or trunc
    act = lambda obs: rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
  out["train_s"] = time.time() - t1
  _say(f"model {index}: trained in {out['train_s']:.0f} s; {n_tests} test episodes")
  t2, held, test_steps = time.time(), 0, 0
  for j in range(n_tests):
    obs, _ = env.reset(options={"case": (j * N_CASES) // max(n_tests, 1)})
    while True:
      obs, _, term, trunc, info = env.step(act(obs))
      test_steps += 1
      if term or trunc:
        held += int(bool(info.get("hold_success", False)))
        break
  out.update(test_s=time.time() - t2, test_episodes=n_tests, test_steps=test_steps, test_held=held,
             pinned=with_core)
  return out


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--out", required=True)
  p.add_argument("--procs", type=int, default=os.cpu_count() or 1)
  p.add_argument("--steps", type=int, default=2000)
  p.add_argument("--test-episodes", type=int, default=24)
  p.add_argument("--algo", choices=("sac", "random"), default="sac")
  p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
  p.add_argument("--ours-s", type=float, default=None, help="the project's measured protocol wall time (s)")
  a = p.parse_args(argv)
  if a.procs < 1 or a.steps < 1 or a.test_episodes < 0:
    p.error("--procs and --steps must be >= 1 and --test-episodes >= 0")
  # One thread per process for XLA's CPU client, set before any child imports jax.
  os.environ.setdefault("JAX_PLATFORMS", "cpu")
  os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false "
                             "intra_op_parallelism_threads=1").strip()
  t0 = time.time()
  ctx = multiprocessing.get_context("spawn")
  runs = []
  with ctx.Pool(a.procs) as pool, heartbeat(_say, f"peer: {a.procs} models of {a.algo}, {a.steps} steps each"):
    jobs = [(i, a.algo, a.steps, a.test_episodes, a.overrides) for i in range(a.procs)]
    for r in pool.imap_unordered(_worker, jobs):
      runs.append(r)
      _say(f"peer: model {r['index']} done ({len(runs)}/{a.procs}): train {r['train_s']:.0f} s, "
           f"test {r['test_s']:.0f} s, {r['test_held']}/{r['test_episodes']} held")
  runs.sort(key=lambda r: r["index"])
  wall = time.time() - t0
  train_s = sorted(r["train_s"] for r in runs)
  per_step = sum(train_s) / len(train_s) / a.steps
  tests = [r for r in runs if r["test_episodes"]]
  per_test = (sum(r["test_s"] for r in tests) / sum(r["test_episodes"] for r in tests)) if tests else 0.0
  model_s = per_step * PROTOCOL_STEPS + per_test * PROTOCOL_TESTS
  protocol_s = math.ceil(PROTOCOL_MODELS / a.procs) * model_s
  result = {
      "info": device_info(), "algo": a.algo, "procs": a.procs, "steps": a.steps, "test_episodes": a.test_episodes,
      "overrides": a.overrides, "sac_kwargs": {k: list(v) if isinstance(v, tuple) else v
                                               for k, v in SAC_KWARGS.items()} if a.algo == "sac" else None,
      "wall_s": wall, "runs": runs,
      "train_s_per_step_mean": per_step, "train_steps_per_s_per_model": 1.0 / per_step,
      "test_s_per_episode_mean": per_test,
      "projection": {
          "note": (f"measured slice scaled: {a.steps} training steps and {a.test_episodes} test episodes per model "
                   f"on {a.procs} cores, scaled to {PROTOCOL_STEPS:,} steps and {PROTOCOL_TESTS} test episodes per "
                   f"model and {PROTOCOL_MODELS} models, {a.procs} at a time"),
          "model_s": model_s, "protocol_s": protocol_s,
          "ours_s": a.ours_s, "speedup": protocol_s / a.ours_s if a.ours_s else None},
  }
  write_json(a.out, "peer.json", result)
  print(f"{a.procs} x {a.algo}, {a.steps} steps: train {train_s[0]:.1f}-{train_s[-1]:.1f} s per model "
        f"({1.0 / per_step:.1f} steps/s), test {per_test:.2f} s per episode; protocol on {a.procs} cores "
        f"~{protocol_s:,.0f} s" + (f", {protocol_s / a.ours_s:.1f}x ours ({a.ours_s} s)" if a.ours_s else ""))
  return 0


if __name__ == "__main__":
  sys.exit(main())
