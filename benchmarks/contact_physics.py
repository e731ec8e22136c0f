"""The contact-physics study: the scripted grasp (close until contact, squeeze, lift 15 cm, hold) on the test cases
under variants of MuJoCo's contact physics, with the step cost of each variant against today's physics.

    python -m benchmarks.contact_physics --engine env --out DIR     # the project's env (sim.impl, e.g. warp on a GPU)
    python -m benchmarks.contact_physics --engine c --out DIR       # the same schedule replayed in MuJoCo C (CPU)
        [--cases PATH] [--physics today,noslip3,noslip10,elliptic20] [--squeeze paper,0.3,max] [--timestep 1/240]
        [--cost-batch 8960] [--cost-steps 80]

Physics variants (``PHYSICS``): "today" (pyramidal cone, impratio 1, no noslip: the scene before this study),
"noslipN" (N noslip iterations after the main solver), "ellipticN" (elliptic cone, impratio 10, N main solver
iterations, 20 line-search iterations, or K with "ellipticN_lsK"). Squeezes: "paper" (stop at first touch, the paper's rule), "0.3" (0.3 rad more motor command on every
finger once closing stops, ``env.close_tighten``) and "max" (the motor command to its maximum, 3.55 rad).

Per cell it reports held, lifted, dropped and knocked-over counts per object type, the end reasons, the in-hand slip
during the hold (the object's displacement in the palm frame, ``hold_slip_mm``) and, for the env engine, the physics
step's cost at ``--cost-batch`` worlds relative to today's physics, measured in the same run from the same grasps (every object type, a third each).

The C engine replays the env's scripted schedule tick by tick in MuJoCo C (approach over 30 ticks, +0.1 rad every 3
ticks per untouched finger until all touch or 6 s, the squeeze, 0.5 s settle, then 6 lift and 6 hold periods of 20
ticks, 1/60 s each), with touch and support read from the scene's contact sensors, as the env reads them. Its
cylinder is MuJoCo's primitive cylinder (as under MuJoCo Warp). It does not regenerate the wrist error of a
knocked-over grasp (the env retries up to 3 times); such cases are counted as knocked over.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time

import numpy as np

from benchmarks.common import choice_list, device_info, write_json
from mjx_grasp.assets import paper_test_cases_path

SQUEEZES = {"paper": 0.0, "0.3": 0.3, "max": 3.55}


def physics_overrides(name: str) -> list[str]:
  """Config overrides of a physics variant name (see the module docstring)."""
  if name == "today":
    return ["sim.cone=pyramidal", "sim.impratio=1", "sim.noslip_iterations=0", "sim.iterations=4",
            "sim.ls_iterations=6"]
  if name.startswith("noslip") and name[6:].isdigit():
    return ["sim.cone=pyramidal", "sim.impratio=1", f"sim.noslip_iterations={int(name[6:])}", "sim.iterations=4",
            "sim.ls_iterations=6"]
  base, _, ls = name.partition("_ls")
  if base.startswith("elliptic") and base[8:].isdigit() and (not ls or ls.isdigit()):
    # 20 line-search iterations unless _lsK says otherwise: with 6, MuJoCo C knocked the objects over while closing.
    return ["sim.cone=elliptic", "sim.impratio=10", "sim.noslip_iterations=0", f"sim.iterations={int(base[8:])}",
            f"sim.ls_iterations={int(ls) if ls else 20}"]
  raise SystemExit(f"--physics: {name!r} is not 'today', 'noslipN' or 'ellipticN[_lsK]' (N, K whole numbers)")


# ----------------------------------------------------------------------------------------------------------------
# MuJoCo C replay of the env's scripted schedule.


def _rpy(r: np.ndarray) -> np.ndarray:
  """env.matrix_rpy in numpy."""
  yaw = np.arctan2(r[1, 0], r[0, 0])
  pitch = np.arctan2(-r[2, 0], np.sqrt(r[2, 1] ** 2 + r[2, 2] ** 2))
  roll = np.arctan2(r[2, 1], r[2, 2])
  return np.array([roll, pitch, yaw])


def c_episode(object_type: int, size, mass: float, wrist_error, overrides: list[str], tighten: float,
              on_tick=None) -> dict:
  """One scripted episode in MuJoCo C; returns its outcome (held, lifted, knocked, end_reason, hold_slip_mm).
  ``on_tick(m, d)``, when given, is called after every 1/60 s tick (for tracing contacts)."""
  import jax
  import mujoco

  from mjx_grasp import env as env_lib
  from mjx_grasp import hand, scripted
  from mjx_grasp import model as model_lib
  from mjx_grasp.schedule import APPROACH_DISTANCE, Schedule
  from mjx_grasp.types import OBJECT_TYPES, GraspCase

  with jax.default_device(jax.devices("cpu")[0]):
    # sim.impl "auto" is checked against the contact settings only when an MJX scene is built; this is MuJoCo C.
    cfg = scripted.scripted_config(["sim.impl=auto", *overrides, f"env.close_tighten={tighten}"])
    name = OBJECT_TYPES[object_type]
    m = model_lib.load_mj_model(name, size, mass, sim=cfg.sim, pairs="object", impl="warp")
    idx = model_lib.hand_index(m)
    case = GraspCase(object_type=np.int32(object_type), size=np.asarray(size, np.float32), mass=np.float32(mass),
                     wrist_error=np.asarray(wrist_error, np.float32), wrist_case=np.int32(-1), case_id=np.int32(-1))
    final = np.asarray(env_lib.grasp_shell_pose(case), np.float64)
    rest_z = float(model_lib.object_rest_height(object_type, np.asarray(size, np.float32)))
  ecfg, sch = cfg.env, Schedule.of(cfg)
  start = final.copy()
  start[:3, 3] = final[:3, 3] - APPROACH_DISTANCE * final[:3, 2]
  d = mujoco.MjData(m)
  d.qpos[idx.wrist_qpos] = np.concatenate([start[:3, 3], _rpy(start[:3, :3])[::-1]])
  d.qpos[idx.object_qpos:idx.object_qpos + 7] = [hand.OBJECT_XY[0], hand.OBJECT_XY[1], rest_z, 1, 0, 0, 0]
  rest = d.qpos[idx.object_qpos:idx.object_qpos + 7].copy()
  sub = sch.substeps
  per_motor = np.array([hand.MOTOR_TO_PROXIMAL, hand.MOTOR_TO_FLEX, hand.MOTOR_TO_FLEX])
  finger_act = np.asarray(idx.finger_act).reshape(3, 3)

  def tick(pose, motor):
    d.ctrl[:] = 0.0
    d.ctrl[idx.wrist_act] = np.concatenate([pose[:3, 3], _rpy(pose[:3, :3])[::-1]])
    d.ctrl[finger_act.reshape(-1)] = (motor[:, None] * per_motor[None, :]).reshape(-1)
    for _ in range(sub):
      mujoco.mj_step(m, d)
    if on_tick is not None:
      on_tick(m, d)

  def pad_active():
    return np.any(d.sensordata[np.asarray(idx.pad_sensor_adr)] > 0, axis=1)

  def on_support():
    return bool(np.any(d.sensordata[np.asarray(idx.support_found_adr)] > 0))

  def in_palm():
    return d.xmat[idx.shell_body].reshape(3, 3).T @ (d.xpos[idx.object_body] - d.xpos[idx.shell_body])

  period = sch.ticks_per_step
  motor, touched = np.zeros(3), np.zeros(3, bool)
  close_period = sch.close_period_ticks
  stage, phase, ticks = "approach", 0, 0
  while True:  # reset phases, in whole periods
    for _ in range(period):
      if stage == "approach":
        alpha = min((phase + 1) / sch.approach_ticks, 1.0)
        pose = final.copy()
        pose[:3, 3] = start[:3, 3] + alpha * (final[:3, 3] - start[:3, 3])
      else:
        pose = final
      if stage == "close" and phase % close_period == 0:
        motor = np.where(touched, motor, motor + ecfg.close_increment)
      motor = np.clip(motor, 0.0, hand.MOTOR_MAX)
      tick(pose, motor)
      a = pad_active()
      if stage == "close":
        touched |= np.array([a[1] | a[2], a[3] | a[4], a[5] | a[6]])
      nxt = phase + 1
      if stage == "approach" and nxt >= sch.approach_ticks:
        stage, nxt = "close", 0
      elif stage == "close" and (np.all(touched | (motor >= 3.5)) or nxt >= sch.close_timeout_ticks):
        motor = np.clip(motor + ecfg.close_tighten, 0.0, hand.MOTOR_MAX)
        stage, nxt = "settle", 0
      elif stage == "settle" and nxt >= sch.settle_ticks:
        stage = "ready"
      phase = nxt
      ticks += 1
    if stage == "ready":
      break
  pos = d.qpos[idx.object_qpos:idx.object_qpos + 3]
  q = d.qpos[idx.object_qpos + 3:idx.object_qpos + 7]
  tilt = 2.0 * np.arccos(np.clip(abs(np.dot(q, rest[3:])), 0.0, 1.0))
  knocked = np.linalg.norm(pos - rest[:3]) > ecfg.knock_shift or (
      tilt > np.deg2rad(ecfg.knock_rotation_deg) and object_type != 2)
  out = {"held": False, "lifted": False, "knocked": bool(knocked), "end_reason": "invalid", "hold_slip_mm": np.nan,
         "close_motor": motor.tolist()}
  if knocked:
    return out
  lift_z, rate = 0.0, sch.lift_rate
  for _ in range(ecfg.lift_steps):
    for _ in range(period):
      lift_z = min(lift_z + rate, ecfg.lift_height)
      lp = final.copy()
      lp[2, 3] += lift_z
      tick(lp, motor)
  if on_support():
    out["end_reason"] = "dropped_in_lift"
    return out
  out["lifted"] = True
  p0 = in_palm()
  for _ in range(ecfg.hold_steps):
    for _ in range(period):
      tick(lp, motor)
    out["hold_slip_mm"] = 1000.0 * float(np.linalg.norm(in_palm() - p0))
    if on_support():
      out["end_reason"] = "dropped_in_hold"
      return out
  out.update(held=True, end_reason="held")
  return out


def _c_worker(args):
  return c_episode(*args)


def run_c(cases, overrides: list[str], tighten: float, procs: int) -> dict[str, np.ndarray]:
  """Scripted episodes of every case in MuJoCo C, over ``procs`` processes."""
  n = len(cases.mass)
  jobs = [(int(cases.object_type[i]), np.asarray(cases.size[i], float), float(cases.mass[i]),
           np.asarray(cases.wrist_error[i], float), overrides, tighten) for i in range(n)]
  if procs > 1:
    with multiprocessing.get_context("spawn").Pool(procs) as pool:
      res = pool.map(_c_worker, jobs, chunksize=4)
  else:
    res = [_c_worker(j) for j in jobs]
  return {"hold_success": np.array([r["held"] for r in res], int), "lift_success": np.array([r["lifted"] for r in res], int),
          "knocked": np.array([r["knocked"] for r in res], int), "end_reason": np.array([r["end_reason"] for r in res]),
          "hold_slip_mm": np.array([r["hold_slip_mm"] for r in res], float)}


# ----------------------------------------------------------------------------------------------------------------
# Summaries.


def summarize(rows: dict, cases) -> dict:
  """Counts per object type (and spheres at cases A-D): held, lifted, knocked, dropped, end reasons, slip."""
  from mjx_grasp.types import OBJECT_TYPES

  ot = np.asarray(cases.object_type)
  wc = np.asarray(cases.wrist_case)
  knocked = rows["knocked"] if "knocked" in rows else ((rows["knocked_retries"] > 0) | (rows["invalid"] == 1)).astype(int)
  out = {}
  groups = {t: ot == k for k, t in enumerate(OBJECT_TYPES)}
  groups["sphere_A-D"] = (ot == 2) & (wc <= 3)
  groups["all"] = np.ones_like(ot, bool)
  for name, sel in groups.items():
    held = rows["hold_success"][sel] == 1
    slip = rows["hold_slip_mm"][sel]
    reasons, counts = np.unique(rows["end_reason"][sel], return_counts=True)
    out[name] = {
        "n": int(sel.sum()), "held": int(held.sum()), "lifted": int((rows["lift_success"][sel] == 1).sum()),
        "knocked": int(knocked[sel].sum()), "held_pct": round(100.0 * float(held.mean()), 1) if sel.any() else None,
        "end_reasons": {str(r): int(c) for r, c in zip(reasons, counts)},
        "slip_mm_held_median": _stat(np.median, slip[held]), "slip_mm_held_p90": _stat(lambda x: np.percentile(x, 90), slip[held]),
        "slip_mm_all_median": _stat(np.median, slip[np.isfinite(slip)]),
    }
  return out


def agreement(rows: dict, fine: dict, cases, dt: str) -> dict:
  """Share of cases whose hold outcome is the same in ``rows`` and ``fine`` (the same cases at a finer timestep),
  overall and per object type."""
  from mjx_grasp.types import OBJECT_TYPES

  same = rows["hold_success"] == fine["hold_success"]
  ot = np.asarray(cases.object_type)
  out = {"dt_fine": dt, "all": float(same.mean())}
  out.update({t: float(same[ot == k].mean()) for k, t in enumerate(OBJECT_TYPES)})
  out["held_fine"] = int(fine["hold_success"].sum())
  return out


def _stat(fn, x):
  x = np.asarray(x, float)
  x = x[np.isfinite(x)]
  return round(float(fn(x)), 2) if x.size else None


# ----------------------------------------------------------------------------------------------------------------
# Env engine: the project's scripted run, and the physics step's cost.


def env_cells(cases, physics: list[str], squeezes: list[str], base: list[str], say) -> list[dict]:
  from mjx_grasp import scripted

  cells = []
  for ph in physics:
    for sq in squeezes:
      cfg = scripted.scripted_config([*base, *physics_overrides(ph), f"env.close_tighten={SQUEEZES[sq]}"])
      t0 = time.perf_counter()
      rows = scripted.run_scripted(cfg, cases, progress=False)
      wall = time.perf_counter() - t0
      cell = {"physics": ph, "squeeze": sq, "wall_s": round(wall, 1), "summary": summarize(rows, cases)}
      cells.append(cell)
      say(_cell_line(cell))
  return cells


def step_costs(physics: list[str], base: list[str], batch: int, nsteps: int, say, pool: int = 512) -> dict:
  """Physics steps/s of the scene of every object type at ``batch`` worlds for each variant, from the same closed
  grasps (``pool`` distinct training grasps of every type, after reset, closing and settling under today's physics,
  repeated to ``batch``), and each variant's time relative to today's, measured in this run."""
  import jax

  from benchmarks.physics import closed_grasps, physics_fn, states_on
  from mjx_grasp import config as config_lib
  from mjx_grasp.env import GraspEnv

  cfg0 = config_lib.apply_overrides(config_lib.default_config(), [*base, *physics_overrides("today")])
  env0 = GraspEnv.create(cfg0, worlds=batch)
  grasps = [closed_grasps(env0, t, -(-batch // 3), jax.random.PRNGKey(t), pool=pool) for t in range(3)]
  grasps = jax.tree_util.tree_map(lambda *x: jax.numpy.concatenate(x)[:batch], *grasps)
  out = {}
  for ph in physics:
    cfg = config_lib.apply_overrides(cfg0, physics_overrides(ph))
    env = env0 if ph == "today" else GraspEnv.create(cfg, worlds=batch)
    fn = physics_fn(env, nsteps)
    d = states_on(env.scene, grasps.data)
    t0 = time.perf_counter()
    jax.block_until_ready(fn(d, grasps.case))
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for _ in range(3):
      t0 = time.perf_counter()
      jax.block_until_ready(fn(d, grasps.case))
      best = min(best, time.perf_counter() - t0)
    out[ph] = {"s_per_call": best, "physics_steps_per_s": batch * nsteps / best, "first_call_s": compile_s}
    say(f"  cost {ph:12s} {batch * nsteps / best:12,.0f} physics steps/s (batch {batch}, {nsteps} steps per call)")
  ref = out.get("today", {}).get("s_per_call")
  for ph in out:
    out[ph]["relative_to_today"] = round(out[ph]["s_per_call"] / ref, 3) if ref else None
  return out


def _cell_line(cell: dict) -> str:
  s = cell["summary"]
  return (f"{cell['physics']:12s} {cell['squeeze']:6s} held box {s['box']['held']:3d}/{s['box']['n']} "
          f"cyl {s['cylinder']['held']:3d}/{s['cylinder']['n']} sph {s['sphere']['held']:3d}/{s['sphere']['n']} "
          f"(A-D {s['sphere_A-D']['held']}/{s['sphere_A-D']['n']}) all {s['all']['held_pct']}%  "
          f"knocked {s['all']['knocked']}  slip median {s['all']['slip_mm_held_median']} mm  ({cell['wall_s']} s)")


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--engine", choices=("env", "c"), default="env")
  p.add_argument("--cases", default=None, help="test-case CSV (default: the authors' 240 cases, package data)")
  p.add_argument("--physics", default="today,noslip3,noslip10,elliptic20")
  p.add_argument("--squeeze", default="paper,0.3,max")
  p.add_argument("--timestep", default="1/240")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="more config overrides (env engine)")
  p.add_argument("--cost-batch", type=int, default=0, help="worlds for the step-cost measurement (0: skip it)")
  p.add_argument("--cost-steps", type=int, default=80)
  p.add_argument("--agreement-dt", default=None, metavar="DT",
                 help="C engine: also run each cell at this timestep (e.g. 1/960, a quarter of 1/240) and report the "
                      "share of cases whose hold outcome agrees (the timestep study)")
  p.add_argument("--procs", type=int, default=os.cpu_count() or 1, help="processes of the C engine")
  a = p.parse_args(argv)
  from mjx_grasp import cases as cases_lib

  physics = [x.strip() for x in a.physics.split(",") if x.strip()]
  for ph in physics:
    physics_overrides(ph)
  squeezes = choice_list("--squeeze", a.squeeze, SQUEEZES)
  ts = cases_lib.load_test_cases(a.cases or paper_test_cases_path())
  cases = ts.to_grasp_cases(as_numpy=True)
  base = [f"sim.timestep={a.timestep}", *a.set]
  say = lambda s: print(s, flush=True)
  info = device_info()
  say(f"contact-physics study, engine {a.engine}, {len(cases.mass)} cases, dt {a.timestep}, {info.get('device')}")
  payload = {"info": info, "engine": a.engine, "cases": a.cases or "authors' 240 cases (package data)",
             "timestep": a.timestep, "overrides": base, "squeezes": SQUEEZES,
             "physics": {ph: physics_overrides(ph) for ph in physics}, "cells": []}
  if a.engine == "c":
    for ph in physics:
      for sq in squeezes:
        t0 = time.perf_counter()
        rows = run_c(cases, [*base, *physics_overrides(ph)], SQUEEZES[sq], a.procs)
        cell = {"physics": ph, "squeeze": sq, "wall_s": round(time.perf_counter() - t0, 1),
                "summary": summarize(rows, cases)}
        if a.agreement_dt:
          fine = run_c(cases, [*base, *physics_overrides(ph), f"sim.timestep={a.agreement_dt}"], SQUEEZES[sq],
                       a.procs)
          cell["agreement"] = agreement(rows, fine, cases, a.agreement_dt)
          say(f"  hold outcomes at dt {a.timestep} and {a.agreement_dt} agree in "
              f"{cell['agreement']['all']:.1%} of cases ({cell['agreement']})")
        payload["cells"].append(cell)
        say(_cell_line(cell))
        write_json(a.out, "contact_physics.json", payload)
  else:
    if a.cost_batch:
      payload["step_cost"] = step_costs(physics, base, a.cost_batch, a.cost_steps, say)
      payload["step_cost_batch"] = a.cost_batch
      write_json(a.out, "contact_physics.json", payload)
    for cell in env_cells(cases, physics, squeezes, base, say):
      payload["cells"].append(cell)
      write_json(a.out, "contact_physics.json", payload)
  path = write_json(a.out, "contact_physics.json", payload)
  say(f"wrote {path}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
