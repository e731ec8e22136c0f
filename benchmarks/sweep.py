"""The sweep against the physics floor and the CPU peer, measured in one run.

    python -m benchmarks.sweep --out DIR [--sweep-args "--configs eps_delta,eps,delta,beta --seeds 40 --steps 2000"]
                               [--peer-threads 16] [--sb3] [--profile [--profile-variant V ...]]

1. Runs one sweep (``mjx_grasp.sweep``, the options of ``--sweep-args``) and times it: compilation (the first chunk
   of each group minus its steady-state time), training chunks, evaluation, analysis and I/O (the rest).
2. The floor: ``mjx.step`` alone (``benchmarks.physics.physics_fn``) on grasp states at the sweep's total batch
   (models x envs per model of the largest group) and timestep. The sweep's effective physics rate is its steady
   training env periods/s (every env of every model a chunk steps advances one policy period per iteration, acting
   or in a reset phase; a chunk of the tail program steps its models only) x physics steps per period;
   ``physics_fraction`` = effective / floor. ``policy_physics_fraction`` counts
   policy steps only (``physics_fraction`` x ``acting_fraction``, the share of env periods that are policy steps).
3. The env step alone on the same batch (``GraspEnv.step`` vmapped, no learning): training time minus the env-step
   time of its iterations estimates the learner's share (a derived split, labelled so).
4. The peer a user would pick instead, measured here: MuJoCo C through ``mujoco.rollout`` on all CPU cores for the
   same scene and timestep, and (``--sb3``, where stable-baselines3 and torch import) SB3 SAC gradient steps/s with
   the same networks and batch size on torch's best device. The peer's time for the paper's protocol
   (280 models x 25,000 steps, one gradient step per env step) is a **projection** from those rates, and so is ours
   when the sweep run here is a slice; both are labelled in the output.

Writes DIR/sweep_benchmark.json and prints a table; the sweep's run directory is DIR/run.
"""

from __future__ import annotations

import argparse
import re
import shlex
import time
from pathlib import Path

import jax
import numpy as np

from benchmarks.common import device_info, write_json
from mjx_grasp.types import OBJECT_TYPES

#: The paper's protocol: 7 configurations x 40 seeds, 25,000 policy steps each, 240 test episodes per model.
PAPER_MODELS = 7 * 40
PAPER_STEPS = 25_000
PAPER_TEST_EPISODES = 240


def peak_memory_gb() -> float | None:
  stats = getattr(jax.devices()[0], "memory_stats", lambda: None)()
  if not stats:
    return None
  peak = stats.get("peak_bytes_in_use") or stats.get("bytes_in_use")
  return None if peak is None else peak / 2**30


def run_sweep_timed(out: Path, sweep_args: list[str], envs_per_model: int) -> dict:
  """Run one sweep; returns its phase timings and rates.

  Every training iteration steps every env of every model by one policy period, whether the env acts (a policy step,
  which counts toward the budget) or is in a reset phase (approach, closing, settling: simulated, not counted). So a
  chunk's simulated env periods are its iterations x models x ``envs_per_model``, and its policy steps are fewer.
  """
  from mjx_grasp import sweep

  args = sweep.build_parser().parse_args(sweep_args + ["--out", str(out / "run"), "--force"])
  spec = sweep.spec_from_args(args)
  chunks, lines = [], []
  tested = []

  def say(line: str) -> None:
    lines.append(line)
    print(line, flush=True)
    m = re.search(r"tested (\d+) models x (\d+) cases in (\d+) s", line)
    if m:
      tested.append({"models": int(m.group(1)), "cases": int(m.group(2)), "seconds": float(m.group(3))})

  last_iteration: dict[str, int] = {}

  def on_chunk(prog) -> None:
    iters = prog.iteration - last_iteration.get(prog.group, 0)
    last_iteration[prog.group] = prog.iteration
    chunks.append({"group": prog.group, "chunk": prog.chunk, "seconds": prog.chunk_seconds,
                   "env_steps": prog.chunk_env_steps, "grad_steps": prog.chunk_grad_steps,
                   "iterations": iters, "env_periods": iters * prog.models_stepped * envs_per_model,
                   "compiled": bool(prog.compiled), "models": prog.num_models, "models_stepped": prog.models_stepped})

  t0 = time.perf_counter()
  sweep.run_sweep(spec, out / "run", force=True, say=say, on_chunk=on_chunk, devices=args.devices,
                  checkpoint_every_s=args.checkpoint_every)
  wall = time.perf_counter() - t0
  steady = [c for c in chunks if not c["compiled"]]
  steady_s = sum(c["seconds"] for c in steady)
  steady_rate = (sum(c["env_steps"] for c in steady) / steady_s) if steady else None
  steady_grad_rate = (sum(c["grad_steps"] for c in steady) / steady_s) if steady else None
  steady_period_rate = (sum(c["env_periods"] for c in steady) / steady_s) if steady else None
  # An iteration costs the same whether its envs act or reset, so the first chunk's compile time is its time minus
  # its env periods at the steady period rate.
  compile_s = 0.0
  for c in chunks:
    if c["compiled"] and steady_period_rate:
      compile_s += max(c["seconds"] - c["env_periods"] / steady_period_rate, 0.0)
  train_s = sum(c["seconds"] for c in chunks)
  eval_s = sum(t["seconds"] for t in tested)
  return {"sweep_args": sweep_args, "wall_s": wall, "compile_s_est": compile_s, "train_chunks_s": train_s,
          "train_steady_s": train_s - compile_s, "eval_s": eval_s,
          "analysis_and_io_s": wall - train_s - eval_s, "steady_env_steps_per_s": steady_rate,
          "steady_grad_steps_per_s": steady_grad_rate, "steady_env_periods_per_s": steady_period_rate,
          "acting_fraction": (steady_rate / steady_period_rate) if steady_period_rate else None,
          "chunks": chunks, "tested": tested,
          "models": sum(t["models"] for t in tested),
          "env_steps_total": sum(c["env_steps"] for c in chunks),
          "env_periods_total": sum(c["env_periods"] for c in chunks),
          "grad_steps_total": sum(c["grad_steps"] for c in chunks)}


def run_results(run_dir: Path) -> dict:
  """What the sweep's models did, kept beside its timings: lift and hold success per configuration and object type
  (all wrist-error cases; mean over seeds and its standard error) and the evaluation's excluded-episode counts,
  from the run's stats.json (empty when the run wrote none)."""
  path = Path(run_dir) / "stats.json"
  if not path.is_file():
    return {}
  import json

  stats = json.loads(path.read_text())
  keep = ("config", "object_type", "metric", "rate", "se", "n_valid", "n_nonfinite", "n_invalid", "n_seeds")
  rows = [{k: r[k] for k in keep if k in r} for rows in stats.get("success", {}).values() for r in rows
          if r.get("wrist_case") == "all"]
  return {"success": rows, "evaluation": stats.get("evaluation", {})}


def floor_and_env(cfg, batch: int, repeats: int = 3) -> dict:
  """Raw physics and the env step alone at ``batch`` envs (grasp states, all object types)."""
  from benchmarks.env import batched_env_fns, time_env, time_physics
  from benchmarks.physics import physics_fn
  from mjx_grasp.env import GraspEnv

  env = GraspEnv.create(cfg, worlds=batch)  # MuJoCo Warp sizes its contact buffer for the batch
  params = env.default_params()
  reset, step = batched_env_fns(env)
  state, _, env_s = time_env(reset, step, batch, params, repeats, jax.random.PRNGKey(7))
  per_step = env.substeps * 20
  phys_s = time_physics(physics_fn(env, per_step), state, repeats)
  return {"batch": batch, "physics_steps_per_env_step": per_step, "env_steps_per_s": batch / env_s,
          "floor_physics_steps_per_s": batch * per_step / phys_s, "floor_env_steps_per_s": batch / phys_s,
          "env": env, "state": state}


def sb3_grad_rate(obs_size: int, act_size: int, hidden: tuple[int, ...], batch_size: int, steps: int = 2000
                  ) -> dict | None:
  """SB3 SAC gradient steps/s with the same networks and batch size (None where SB3 or torch is missing)."""
  try:
    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC
  except ImportError as e:
    print(f"stable-baselines3 peer skipped: {e}", flush=True)
    return None

  class _Env(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (obs_size,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (act_size,), np.float32)

    def reset(self, *, seed=None, options=None):
      return self.observation_space.sample(), {}

    def step(self, action):
      return self.observation_space.sample(), 0.0, False, False, {}

  device = "cuda" if torch.cuda.is_available() else "cpu"
  model = SAC("MlpPolicy", _Env(), batch_size=batch_size, learning_starts=0, buffer_size=10_000, device=device,
              policy_kwargs={"net_arch": list(hidden)}, verbose=0)
  model.learn(total_timesteps=batch_size + 10)  # fills the buffer past one batch
  model.train(gradient_steps=50, batch_size=batch_size)  # warm-up
  if device == "cuda":
    torch.cuda.synchronize()
  t0 = time.perf_counter()
  model.train(gradient_steps=steps, batch_size=batch_size)
  if device == "cuda":
    torch.cuda.synchronize()
  dt = time.perf_counter() - t0
  import stable_baselines3

  return {"grad_steps_per_s": steps / dt, "device": device, "torch": torch.__version__,
          "stable_baselines3": stable_baselines3.__version__, "batch_size": batch_size, "hidden": list(hidden)}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--sweep-args", default="--configs eps_delta,eps,delta,beta --seeds 10 --steps 1000",
                 help="options of mjx_grasp.sweep for the measured run (default: a slice of the rewards group)")
  p.add_argument("--peer-threads", type=int, default=0, help="MuJoCo C rollout threads (0: all CPU cores)")
  p.add_argument("--peer-batch", type=int, default=256)
  p.add_argument("--sb3", action="store_true", help="measure stable-baselines3 SAC gradient steps/s")
  p.add_argument("--sb3-rate", type=float, default=None,
                 help="without --sb3: stable-baselines3 gradient steps/s measured in an earlier run, for the peer "
                      "projection (recorded as not measured in this run)")
  p.add_argument("--skip-sweep", action="store_true", help="only the floor and the peers (for a quick check)")
  p.add_argument("--profile", action="store_true",
                 help="then profile a steady training chunk of the same group in the same process (where MuJoCo "
                      "Warp's kernels are already built): benchmarks.profile_sweep into DIR/profile")
  p.add_argument("--profile-variant", action="append", default=[],
                 help="with --profile: also time this variant of the chunk (benchmarks.profile_sweep --variant; "
                      "repeatable)")
  p.add_argument("--profile-no-trace", action="store_true",
                 help="with --profile: time the chunk and its variants only (benchmarks.profile_sweep --no-trace)")
  args = p.parse_args(argv)
  out = Path(args.out)
  info = device_info()
  print(info, flush=True)
  from mjx_grasp import sweep as sweep_lib

  sweep_args = shlex.split(args.sweep_args)
  sargs = sweep_lib.build_parser().parse_args(sweep_args + ["--out", str(out / "run")])
  spec = sweep_lib.spec_from_args(sargs)
  cfgs = {c: sweep_lib.build_config(c, spec.overrides, spec.study) for c in spec.configs}
  cfg = cfgs[spec.configs[0]]
  groups = sweep_lib.make_groups(cfgs, spec.seeds, spec.shared_sensing)
  batch = max(g.num_models for g in groups) * cfg.sac.num_envs
  result: dict = {"info": info}
  # Floor and peers first, each written at once, so a sweep cut short still leaves them.
  fe = floor_and_env(cfg, batch)
  env, state = fe.pop("env"), fe.pop("state")
  result["floor"] = fe
  write_json(out, "sweep_benchmark.json", result)
  print(f"floor at batch {batch}: {fe['floor_physics_steps_per_s']:,.0f} physics steps/s; env step alone "
        f"{fe['env_steps_per_s']:,.0f} env steps/s (physics alone {fe['floor_env_steps_per_s']:,.0f})", flush=True)
  import os

  from benchmarks.physics import mujoco_c_peer
  from mjx_grasp import _mjx_compat

  threads = args.peer_threads or os.cpu_count()
  # The peer's model is built for one case: take the envs holding env 0's object type.
  types = np.asarray(state.case.object_type)
  same = np.flatnonzero(types == types[0])
  peer_c = mujoco_c_peer(env, _mjx_compat.map_batched(lambda x: x[same], state), OBJECT_TYPES[int(types[0])],
                         min(args.peer_batch, len(same)), fe["physics_steps_per_env_step"], threads)
  peer_c["object"] = OBJECT_TYPES[int(types[0])]
  result["peer_mujoco_c"] = peer_c
  print(f"MuJoCo C rollout ({threads} threads): {peer_c['physics_steps_per_s']:,.0f} physics steps/s", flush=True)
  from mjx_grasp.config import SACConfig

  paper_sac = SACConfig()  # the paper preset's learner: networks, batch size, one gradient step per policy step
  sb3 = (sb3_grad_rate(env.observation_size, env.action_size, tuple(paper_sac.hidden_layers), paper_sac.batch_size)
         if args.sb3 else None)
  if sb3 is None and args.sb3_rate:
    sb3 = {"grad_steps_per_s": args.sb3_rate, "measured_in_this_run": False}
  result["peer_sb3"] = sb3
  write_json(out, "sweep_benchmark.json", result)
  if sb3:
    print(f"stable-baselines3 SAC ({sb3.get('device', 'earlier run, given by --sb3-rate')}): "
          f"{sb3['grad_steps_per_s']:,.0f} gradient steps/s", flush=True)
  del env, state
  if not args.skip_sweep:
    sw = run_sweep_timed(out, sweep_args, cfg.sac.num_envs)
    sw["peak_device_memory_gb"] = peak_memory_gb()
    result["sweep"] = sw
    write_json(out, "sweep_benchmark.json", result)

  # Projections for the paper's protocol (labelled: computed from rates measured above).
  per = fe["physics_steps_per_env_step"]
  paper_env_steps = PAPER_MODELS * PAPER_STEPS
  grads_per_env_step = paper_sac.grad_steps_per_iter / paper_sac.num_envs
  proj = {"paper_env_steps": paper_env_steps, "paper_grad_steps": paper_env_steps * grads_per_env_step}
  peer_s = paper_env_steps * per / peer_c["physics_steps_per_s"]
  proj["peer_physics_s_projection"] = peer_s
  if sb3:
    proj["peer_learner_s_projection"] = proj["paper_grad_steps"] / sb3["grad_steps_per_s"]
    proj["peer_total_s_projection"] = peer_s + proj["peer_learner_s_projection"]
  if "sweep" in result and result["sweep"]["steady_env_steps_per_s"]:
    sw = result["sweep"]
    # Effective physics: every simulated env period (policy steps and reset phases) at the steady rate.
    eff = sw["steady_env_periods_per_s"] * per
    result["physics_fraction"] = eff / fe["floor_physics_steps_per_s"]
    result["effective_physics_steps_per_s"] = eff
    # The same counting policy steps only: physics_fraction x acting_fraction.
    result["policy_physics_fraction"] = sw["steady_env_steps_per_s"] * per / fe["floor_physics_steps_per_s"]
    # Env stepping share of training, estimated from the env step alone at the same batch (it steps every env).
    env_share = sw["env_periods_total"] / fe["env_steps_per_s"]
    sw["train_env_stepping_s_est"] = env_share
    sw["train_learner_s_est"] = max(sw["train_steady_s"] - env_share, 0.0)
    # Test episodes per second of this run's evaluation (its models x its test cases), compile included.
    tested = sum(t["models"] * t["cases"] for t in sw["tested"])
    eval_rate = (tested / sw["eval_s"]) if sw["eval_s"] else None
    ours = paper_env_steps / sw["steady_env_steps_per_s"]
    proj["ours_train_s_projection"] = ours
    if eval_rate:
      proj["ours_eval_s_projection"] = PAPER_MODELS * PAPER_TEST_EPISODES / eval_rate
    proj["ours_total_s_projection"] = ours + proj.get("ours_eval_s_projection", 0.0) + sw["compile_s_est"]
    if "peer_total_s_projection" in proj:
      result["peer_speedup_projection"] = proj["peer_total_s_projection"] / proj["ours_total_s_projection"]
    # The sweep run here was the whole protocol (every model's budget spent, every model tested on 240 cases): its
    # wall time is measured, not projected, and the speed-up is the peer's projection over it.
    if (sw["models"] >= PAPER_MODELS and sw["env_steps_total"] >= paper_env_steps
        and tested >= PAPER_MODELS * PAPER_TEST_EPISODES):
      result["full_protocol_wall_s"] = sw["wall_s"]
      if "peer_total_s_projection" in proj:
        result["peer_speedup"] = proj["peer_total_s_projection"] / sw["wall_s"]
  result["projection"] = proj
  if "sweep" in result:
    result["results"] = run_results(out / "run")
  write_json(out, "sweep_benchmark.json", result)
  print("\n| quantity | value |\n|---|---|")
  if "sweep" in result:
    sw = result["sweep"]
    for k in ("wall_s", "compile_s_est", "train_steady_s", "train_env_stepping_s_est", "train_learner_s_est",
              "eval_s", "analysis_and_io_s", "steady_env_steps_per_s", "steady_env_periods_per_s", "acting_fraction",
              "steady_grad_steps_per_s",
              "peak_device_memory_gb", "models"):
      v = sw.get(k)
      print(f"| sweep {k} | {v:,.2f} |" if isinstance(v, float) else f"| sweep {k} | {v} |")
  for k in ("physics_fraction", "policy_physics_fraction", "effective_physics_steps_per_s",
            "peer_speedup_projection", "full_protocol_wall_s", "peer_speedup"):
    if k in result:
      print(f"| {k} | {result[k]:,.3f} |")
  for k, v in proj.items():
    print(f"| {k} | {v:,.0f} |")
  for r in result.get("results", {}).get("success", []):
    if r["object_type"] == "all" and r["metric"] == "hold_success":
      print(f"| hold success {r['config']} | {100 * r['rate']:.1f} +- {100 * r['se']:.1f}% |")
  if args.profile:
    from benchmarks import profile_sweep

    profile_sweep.main(["--out", str(out / "profile"), "--sweep-args", args.sweep_args, "--warmup", "3"]
                       + [a for v in args.profile_variant for a in ("--variant", v)]
                       + (["--no-trace"] if args.profile_no_trace else []))
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
