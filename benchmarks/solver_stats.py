"""How hard the contact solver works on the scripted grasp, and how full MuJoCo Warp's buffers get: MuJoCo C per tick.

    python -m benchmarks.solver_stats --out DIR [--squeeze max] [--every 1] [--procs 2] [--warp-cases 3,90,170]

Replays the project's scripted grasp (close, squeeze, lift, hold; ``benchmarks.contact_physics.c_episode``) of the
authors' 240 cases (every ``--every``-th) in MuJoCo C under the default physics at dt 1/240, and after every 1/60 s
tick reads the last physics step's Newton iterations (``mjData.solver_niter``), contacts (``ncon``) and constraint
rows (``nefc``). It reports their mean, median and maximum, the share of steps at the iteration cap
(``sim.iterations``), and the held count. The contact and row maxima size MuJoCo Warp's per-world buffers
(``sim.warp_contacts_per_world``, ``sim.warp_constraints_per_world``; a world that needs more is flagged as an
overflow).

``--warp-cases`` also steps, for those case indices, every 6th tick's MuJoCo C state once in MuJoCo Warp on the CPU
(float32, the same model and warm start) and compares the Newton iterations per world with MuJoCo C's at that tick:
whether float32 convergence needs more iterations than float64.

Writes DIR/solver_stats.json and prints one line per measurement.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os

import numpy as np

from benchmarks.common import device_info, write_json
from benchmarks.contact_physics import SQUEEZES, c_episode


def _episode(args) -> dict:
  """One scripted episode in MuJoCo C; per tick (niter, ncon, nefc), the outcome and, when asked, tick states."""
  object_type, size, mass, wrist_error, tighten, keep_states = args
  rec, states = [], []

  def on_tick(m, d):
    rec.append((int(d.solver_niter[0]), int(d.ncon), int(d.nefc)))
    if keep_states:
      states.append((d.qpos.copy(), d.qvel.copy(), d.act.copy(), d.ctrl.copy(), d.qacc_warmstart.copy(),
                     int(d.solver_niter[0])))

  out = c_episode(object_type, size, mass, wrist_error, ["sim.timestep=1/240"], tighten, on_tick=on_tick)
  return {"ticks": np.asarray(rec, int), "held": bool(out["held"]), "states": states}


def _warp_niter(case_args, every: int = 6) -> tuple[np.ndarray, np.ndarray]:
  """Newton iterations of MuJoCo Warp (CPU, float32) and of MuJoCo C at every ``every``-th tick of one episode."""
  import mujoco
  import warp as wp
  from mujoco.mjx.third_party import mujoco_warp as mjw

  from mjx_grasp import model as model_lib
  from mjx_grasp import scripted
  from mjx_grasp.types import OBJECT_TYPES

  object_type, size, mass, wrist_error, tighten, _ = case_args
  ep = _episode((object_type, size, mass, wrist_error, tighten, True))
  sel = ep["states"][::every]
  cfg = scripted.scripted_config(["sim.impl=auto", "sim.timestep=1/240", f"env.close_tighten={tighten}"])
  m = model_lib.load_mj_model(OBJECT_TYPES[object_type], size, mass, sim=cfg.sim, pairs="object", impl="warp")
  wp.config.quiet = True
  with wp.ScopedDevice("cpu"):
    mw = mjw.put_model(m)
    dw = mjw.put_data(m, mujoco.MjData(m), nworld=len(sel), nconmax=cfg.sim.warp_contacts_per_world,
                      njmax=cfg.sim.warp_constraints_per_world)
    for k, field in enumerate(("qpos", "qvel", "act", "ctrl", "qacc_warmstart")):
      if getattr(m, {"qpos": "nq", "qvel": "nv", "act": "na", "ctrl": "nu", "qacc_warmstart": "nv"}[field]):
        wp.copy(getattr(dw, field), wp.array(np.stack([s[k] for s in sel]).astype(np.float32)))
    mjw.step(mw, dw)
    warp = dw.solver_niter.numpy().copy()
  return warp, np.array([s[5] for s in sel])


def _summary(ticks: np.ndarray, cap: int) -> dict:
  niter, ncon, nefc = ticks[:, 0], ticks[:, 1], ticks[:, 2]
  return {"ticks": int(len(ticks)), "niter_mean": float(niter.mean()), "niter_median": float(np.median(niter)),
          "niter_max": int(niter.max()), "share_at_cap": float(np.mean(niter >= cap)), "ncon_mean": float(ncon.mean()),
          "ncon_max": int(ncon.max()), "nefc_mean": float(nefc.mean()), "nefc_max": int(nefc.max())}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--squeeze", default="max", choices=sorted(SQUEEZES))
  p.add_argument("--every", type=int, default=1, help="every n-th of the 240 cases")
  p.add_argument("--procs", type=int, default=os.cpu_count() or 1)
  p.add_argument("--warp-cases", default="", help="comma-separated case indices to compare with MuJoCo Warp (CPU)")
  a = p.parse_args(argv)
  from mjx_grasp import cases as cases_lib
  from mjx_grasp import config as config_lib
  from mjx_grasp.assets import paper_test_cases_path
  from mjx_grasp.types import OBJECT_TYPES

  c = cases_lib.load_test_cases(paper_test_cases_path()).to_grasp_cases(as_numpy=True)
  tighten = SQUEEZES[a.squeeze]
  job = lambda i: (int(c.object_type[i]), np.asarray(c.size[i], float), float(c.mass[i]),
                   np.asarray(c.wrist_error[i], float), tighten, False)
  idx = list(range(0, len(c.mass), max(1, a.every)))
  with multiprocessing.get_context("spawn").Pool(max(1, a.procs)) as pool:
    eps = pool.map(_episode, [job(i) for i in idx], chunksize=2)
  cap = config_lib.default_config().sim.iterations
  out = {"info": device_info(), "squeeze": a.squeeze, "cases": idx, "iteration_cap": cap,
         "held": int(sum(e["held"] for e in eps)),
         "all": _summary(np.concatenate([e["ticks"] for e in eps]), cap)}
  for t, name in enumerate(OBJECT_TYPES):
    sel = [e["ticks"] for i, e in zip(idx, eps) if int(c.object_type[i]) == t]
    if sel:
      out[name] = _summary(np.concatenate(sel), cap)
  print(f"MuJoCo C, {len(idx)} cases, squeeze {a.squeeze}: held {out['held']}", flush=True)
  for k in ("all", *OBJECT_TYPES):
    if k in out:
      s = out[k]
      print(f"  {k}: Newton iterations mean {s['niter_mean']:.2f}, max {s['niter_max']}, at the cap "
            f"{s['share_at_cap']:.3%}; contacts max {s['ncon_max']}; constraint rows max {s['nefc_max']}", flush=True)
  if a.warp_cases:
    rows = []
    for i in (int(x) for x in a.warp_cases.split(",")):
      warp, cc = _warp_niter(job(i))
      rows.append({"case": i, "warp_niter_mean": float(warp.mean()), "c_niter_mean": float(cc.mean()),
                   "warp_at_cap": float(np.mean(warp >= cap)), "states": int(len(cc))})
      print(f"  case {i}: Newton iterations MuJoCo Warp (CPU, float32) {warp.mean():.2f}, MuJoCo C {cc.mean():.2f} "
            f"over {len(cc)} states", flush=True)
    out["warp_vs_c"] = rows
  write_json(a.out, "solver_stats.json", out)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
