"""Same state, three physics: the pad contacts that MuJoCo C, MJX-JAX and MuJoCo Warp compute for identical states.

    python tools/backends_contacts.py --cases ../shared/data/paper_test_cases.csv --ids 163,166,168 --out FILE.json

The scripted episode of each case (approach, close until contact, settle, lift 15 cm, hold; no refinement) runs
under one implementation (``--trajectory jax`` or ``warp``). After every policy period its physics state (qpos, qvel,
act, ctrl, qacc_warmstart) is copied into MuJoCo C and into the data of both MJX implementations for the same case,
and each runs ``forward`` on it. From the contact sensors of the 7 pads (the env's sensing) every backend then gives,
per pad: touching or not, contacts found (up to the sensor's slots) and the normal force on the object. MuJoCo C
collides the geometry of each implementation's scene (the 16-sided prism of MJX-JAX, the true cylinder of Warp;
the box is the same in both), so ``c_jax`` is the oracle of ``jax`` and ``c_warp`` the oracle of ``warp``.

Printed per backend pair, over the states in which any backend has a pad touching: the share of states with the
same set of touching pads, the same contact count on every touching pad, and the median relative difference of the
grip's total normal force.
"""
import argparse
import json
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_grasp import evaluate
from mjx_grasp import model as model_lib
from mjx_grasp import scripted
from mjx_grasp import sensing
from mjx_grasp.env import GraspEnv
from mjx_grasp.types import OBJECT_TYPES, WRIST_CASES

FIELDS = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart")
BACKENDS = ("c_jax", "jax", "c_warp", "warp")


def trajectory(env: GraspEnv, cases, max_periods: int | None):
  """States after every period of the scripted episodes (arrays (T, N, ...)) and the stage and done flags
  (``max_periods`` None: the env's ``schedule.max_periods``)."""
  reset, step = evaluate.make_batched(env, evaluate.zero_policy, over_models=False)
  params = env.default_params()
  n = int(np.shape(cases.mass)[0])
  state = reset(jax.random.split(jax.random.PRNGKey(0), n), cases, params)
  rec = {k: [] for k in FIELDS + ("stage", "done", "hold")}
  for _ in range(env.schedule.max_periods if max_periods is None else max_periods):
    state = step(state, None, params)
    for k in FIELDS:
      rec[k].append(np.asarray(getattr(state.data, k)))
    rec["stage"].append(np.asarray(state.stage))
    rec["done"].append(np.asarray(state.done))
    rec["hold"].append(np.asarray(state.hold_success))
    if bool(np.all(rec["done"][-1])):
      break
  return {k: np.stack(v) for k, v in rec.items()}


def pad_summary(env: GraspEnv, sensordata, xmat):
  """Per pad: touching (7,), contacts found (7,), normal force (7,) from one backend's sensordata."""
  idx = env.scene.index
  c = sensing.pad_contacts(jnp.asarray(sensordata), idx.pad_sensor_adr, idx.sensor_slots,
                           jnp.asarray(xmat).reshape(-1, 3, 3)[idx.pad_frame_bodies])
  offs = idx.pad_sensor_adr  # (7, S): "found" is the first value of each sensor
  found = np.asarray(sensordata)[offs].sum(axis=1)
  return np.asarray(c.active), found, np.asarray(c.force_local[:, 0])


def mjx_forward_fn(env: GraspEnv):
  def one(case, fields):
    mx = model_lib.apply_case(env.scene, case)
    d = mjx.make_data(mx) if env.scene.warp_data is None else env.scene.warp_data
    d = model_lib.place_world_geoms(env.scene, mx, d).replace(**fields)
    d = mjx.forward(mx, d)
    return d.sensordata, d.xmat
  return jax.jit(jax.vmap(one))


def box_mesh_model(m: mujoco.MjModel) -> mujoco.MjModel:
  """``m`` (loaded from XML) with the object box as a convex mesh of its 8 corners (same size, mass and inertia)."""
  import os
  import tempfile

  with tempfile.TemporaryDirectory() as tmp:
    path = os.path.join(tmp, "scene.xml")
    mujoco.mj_saveLastXML(path, m)
    spec = mujoco.MjSpec.from_file(path)
  g = spec.geom("object_box")
  corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * np.array(g.size)
  mesh = spec.add_mesh()
  mesh.name = "object_box_mesh"
  mesh.uservert = corners.ravel().tolist()
  g.type = mujoco.mjtGeom.mjGEOM_MESH
  g.meshname = "object_box_mesh"
  return spec.compile()


def main():
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--cases", required=True)
  p.add_argument("--ids", default="", help="comma-separated case rows (default: every box and cylinder case)")
  p.add_argument("--trajectory", default="jax", choices=("jax", "warp"))
  p.add_argument("--max-periods", type=int, default=None, help="default: the env's longest episode")
  p.add_argument("--out", default=None)
  p.add_argument("--box-mesh", action="store_true",
                 help="also MJX-JAX (one compile per case) with the object box collided as a convex mesh of its "
                      "corners (backend jax_boxmesh, box cases only)")
  a = p.parse_args()
  t0 = time.time()
  all_cases = scripted.load_cases(a.cases)
  types = np.asarray(all_cases.object_type)
  ids = ([int(i) for i in a.ids.split(",")] if a.ids else
         [int(i) for i in np.flatnonzero(types != OBJECT_TYPES.index("sphere"))])
  cases = jax.tree_util.tree_map(lambda x: x[np.asarray(ids)], all_cases)
  n = len(ids)
  envs = {impl: GraspEnv.create(scripted.scripted_config([f"sim.impl={impl}"]), worlds=n) for impl in ("jax", "warp")}
  rec = trajectory(envs[a.trajectory], cases, a.max_periods)
  T = rec["qpos"].shape[0]
  print(f"trajectory ({a.trajectory}): {n} cases, {T} periods, {time.time() - t0:.0f} s", flush=True)

  backends = BACKENDS + (("jax_boxmesh",) if a.box_mesh else ())
  out = {b: {"active": np.zeros((T, n, 7), bool), "found": np.zeros((T, n, 7)), "fn": np.zeros((T, n, 7))}
         for b in backends}
  for impl in ("jax", "warp"):
    fwd = mjx_forward_fn(envs[impl])
    for t in range(T):
      sd, xm = fwd(cases, {k: jnp.asarray(rec[k][t]) for k in FIELDS})
      sd, xm = np.asarray(sd), np.asarray(xm)
      for i in range(n):
        act, found, fn = pad_summary(envs[impl], sd[i], xm[i])
        out[impl]["active"][t, i], out[impl]["found"][t, i], out[impl]["fn"][t, i] = act, found, fn
  sim = envs["jax"].cfg.sim
  for i, cid in enumerate(ids):
    ot = OBJECT_TYPES[int(types[cid])]
    for impl in ("jax", "warp"):
      m = model_lib.load_mj_model(ot, np.asarray(cases.size[i]), float(cases.mass[i]), sim=sim, impl=impl)
      d = mujoco.MjData(m)
      for t in range(T):
        for k in FIELDS:
          getattr(d, k)[:] = rec[k][t, i]
        mujoco.mj_forward(m, d)
        act, found, fn = pad_summary(envs[impl], d.sensordata.copy(), d.xmat.copy())
        b = f"c_{impl}"
        out[b]["active"][t, i], out[b]["found"][t, i], out[b]["fn"][t, i] = act, found, fn
      if a.box_mesh and impl == "jax" and ot == "box":
        m2 = box_mesh_model(m)
        mx2 = mjx.put_model(m2, impl="jax")
        d2 = mjx.make_data(mx2)
        fwd2 = jax.jit(lambda d: mjx.forward(mx2, d))
        for t in range(T):
          r = fwd2(d2.replace(**{k: jnp.asarray(rec[k][t, i]) for k in FIELDS}))
          act, found, fn = pad_summary(envs["jax"], np.asarray(r.sensordata), np.asarray(r.xmat))
          b = "jax_boxmesh"
          out[b]["active"][t, i], out[b]["found"][t, i], out[b]["fn"][t, i] = act, found, fn

  # States of an episode still running (the period's state, before done froze it) with any pad touching anywhere.
  live = np.concatenate([np.ones((1, n), bool), ~rec["done"][:-1]], axis=0)
  touching = live & np.any(np.stack([out[b]["active"].any(-1) for b in BACKENDS]), axis=0)
  pairs = [("jax", "c_jax"), ("warp", "c_warp"), ("c_jax", "c_warp"), ("jax", "warp")]
  if a.box_mesh:
    touching &= (types[np.asarray(ids)] == OBJECT_TYPES.index("box"))[None]
    pairs += [("jax_boxmesh", "c_jax"), ("jax_boxmesh", "warp")]
  summary = {}
  obj_of = np.broadcast_to(types[np.asarray(ids)][None], touching.shape)  # object type of every state
  print(f"{int(touching.sum())} states with a pad touching (of {int(live.sum())} live states)")
  print("| pair | same touching pads | same contact counts | median rel. diff. of total normal force |")
  print("|---|---|---|---|")
  for x, y in pairs:
    ax, ay = out[x]["active"][touching], out[y]["active"][touching]
    same_set = np.all(ax == ay, axis=-1)
    fx, fy = out[x]["found"][touching], out[y]["found"][touching]
    same_found = np.all((fx == fy) | ~(ax | ay), axis=-1)
    tx, ty = out[x]["fn"][touching].sum(-1), out[y]["fn"][touching].sum(-1)
    rel = np.abs(tx - ty) / np.maximum(np.maximum(np.abs(tx), np.abs(ty)), 1e-3)
    by_obj = {}
    obj_of_state = obj_of[touching]
    for k, name in enumerate(OBJECT_TYPES):
      sel = obj_of_state == k
      if sel.any():
        by_obj[name] = {"same_touching_pads": float(same_set[sel].mean()),
                        "same_contact_counts": float(same_found[sel].mean()),
                        "median_rel_force_diff": float(np.median(rel[sel]))}
    summary[f"{x} vs {y}"] = {"same_touching_pads": float(same_set.mean()),
                              "same_contact_counts": float(same_found.mean()),
                              "median_rel_force_diff": float(np.median(rel)), "by_object": by_obj}
    print(f"| {x} vs {y} | {same_set.mean():.1%} | {same_found.mean():.1%} | {np.median(rel):.1%} |")
  # Contacts each backend finds on a touching pad (capped at the sensor's slots), per object type.
  counts = {}
  for b in backends:
    for k, name in enumerate(OBJECT_TYPES):
      sel = touching & (obj_of == k)
      if sel.any():
        x = out[b]["found"][sel][out[b]["active"][sel]].astype(int)
        counts.setdefault(b, {})[name] = {"mean": float(x.mean()), "histogram_1_to_slots": np.bincount(
            x, minlength=envs["jax"].scene.index.sensor_slots + 1)[1:].tolist()}
        print(f"{b:7s} {name:9s} contacts per touching pad: mean {x.mean():.2f}, "
              f"histogram 1..{envs['jax'].scene.index.sensor_slots} {counts[b][name]['histogram_1_to_slots']}")
  for name, s in summary.items():
    print(name, {k: {kk: round(vv, 3) for kk, vv in v.items()} for k, v in s["by_object"].items()})
  if a.out:
    res = {"cases": a.cases, "ids": ids, "trajectory": a.trajectory, "periods": T, "summary": summary, "contacts_per_touching_pad": counts,
           "hold_success": rec["hold"][-1].astype(int).tolist(),
           "wrist_case": [WRIST_CASES[int(w)] for w in np.asarray(cases.wrist_case)],
           "per_state": {b: {k: v.tolist() for k, v in out[b].items()} for b in backends},
           "touching": touching.tolist(), "wall_s": time.time() - t0}
    with open(a.out, "w") as f:
      json.dump(res, f)
  print(f"done in {time.time() - t0:.0f} s")


if __name__ == "__main__":
  main()
