"""MuJoCo C replay of the scripted grasp (close until contact, settle, lift 15 cm, hold) at case A, for studying why
a grasp holds or drops under variants of the closing rule and the physics options.

    python tools/closing_study.py [--boxes 12] [--cylinders 8] [--spheres 0]

Prints held / total per variant (docs/fidelity.md, "Known gaps"). The env itself runs on MJX; this replay follows
its closing rule tick by tick (1/60 s ticks, +0.1 rad every 3 ticks per untouched finger).
"""
import argparse

import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_grasp import env as env_lib
from mjx_grasp import hand
from mjx_grasp import model as model_lib
from mjx_grasp.config import SimConfig


def _ctrl(m, pose, motor):
  return np.asarray(env_lib.hand_ctrl(model_lib.hand_index(m), m.nu, jnp.asarray(pose), jnp.asarray(motor)))


def run(object_type, size, mass, sim=SimConfig(), inc=0.1, tighten=0.0, verbose=False, xml_edit=None, lat=0, vlim=None):
  m = model_lib.load_mj_model(object_type, size, mass, sim=sim)
  if xml_edit: xml_edit(m)
  case = model_lib.case_from_object(object_type, size, mass)
  d = env_lib.mujoco_c_grasp(m, case, np.zeros(3))
  pose = np.asarray(env_lib.grasp_shell_pose(case))
  obj = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
  pads = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in hand.PAD_GEOMS]
  ogeoms = set(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in hand.OBJECT_GEOMS)
  sub = int(round((1/60)/m.opt.timestep))
  motor = np.zeros(3); touched = np.zeros(3, bool)
  def touching():
    t = np.zeros(7, bool); f = np.zeros(7)
    for i in range(d.ncon):
      c = d.contact[i]
      if c.efc_address < 0 or c.dist - c.includemargin >= 0: continue
      for k, p in enumerate(pads):
        if (c.geom1 == p and c.geom2 in ogeoms) or (c.geom2 == p and c.geom1 in ogeoms):
          t[k] = True; fr = np.zeros(6); mujoco.mj_contactForce(m, d, i, fr); f[k] += fr[0]
    return t, f
  idx = model_lib.hand_index(m)
  fa = np.array(idx.finger_act).reshape(3, 3)
  fq = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in sum(hand.FINGER_JOINTS, ())]).reshape(3, 3)
  sp = {"v": None}
  def tick(p, mo):
    c = _ctrl(m, p, mo)
    if vlim is not None:
      if sp["v"] is None: sp["v"] = c[fa].copy()
      q = d.qpos[fq]; s0 = sp["v"]; rate = np.array([vlim, vlim / 2, vlim / 2]) / 60.0
      lo = np.minimum(s0, q) - rate; hi = np.maximum(s0, q) + rate
      sp["v"] = np.clip(c[fa], lo, hi); c[fa] = sp["v"]
    d.ctrl[:] = c
    for _ in range(sub): mujoco.mj_step(m, d)
  for _ in range(30): tick(pose, motor)  # settle hand open
  z0 = d.xpos[obj].copy()
  hist = []
  for k in range(360):
    if k % 3 == 0: motor = np.where(touched, motor, motor + inc)
    tick(pose, motor)
    t, f = touching()
    fin = np.array([t[1]|t[2], t[3]|t[4], t[5]|t[6]])
    hist.append(fin)
    if len(hist) > lat: touched |= hist[-1 - lat]
    if touched.all() or np.all(touched | (motor >= 3.5)): break
  motor = motor + tighten
  for _ in range(30): tick(pose, motor)
  t, f = touching()
  if verbose: print("after settle motor", motor, "pad normal forces", np.round(f, 2), "close ticks", k)
  for k in range(120):
    lp = env_lib.translation(jnp.array([0, 0, 0.15 * (k + 1) / 120])) @ pose
    tick(np.asarray(lp), motor)
  for k in range(120): tick(np.asarray(lp), motor)
  t, f = touching()
  dz = d.xpos[obj][2] - z0[2]
  if verbose: print("end dz %.3f" % dz, "forces", np.round(f, 2))
  return dz > 0.1


def _torsion(v):
  def edit(m):
    for i in range(m.npair):
      n = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_PAIR, i)
      if "ground" not in n and "mount" not in n:
        m.pair_dim[i] = 4
        m.pair_friction[i, 2] = v
  return edit


VARIANTS = {
    "original rule": {},
    "50 iterations": dict(sim=SimConfig(iterations=50, ls_iterations=20)),
    "elliptic cone": dict(sim=SimConfig(cone="elliptic")),
    "dt 1/1920, 10 iterations": dict(sim=SimConfig(timestep=1 / 1920, iterations=10)),
    "torsional friction 10 mm": dict(xml_edit=_torsion(0.01)),
    "touch latency 1 tick": dict(lat=1),
    "touch latency 2 ticks": dict(lat=2),
    "tighten 0.1 rad": dict(tighten=0.1),
    "tighten 0.2 rad": dict(tighten=0.2),
    "tighten 0.3 rad": dict(tighten=0.3),
}


def main():
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--boxes", type=int, default=12)
  p.add_argument("--cylinders", type=int, default=8)
  p.add_argument("--spheres", type=int, default=0, help="spheres on their mount (radius 6.5-8 cm, 0.1-0.4 kg)")
  p.add_argument("--variants", default=",".join(VARIANTS))
  a = p.parse_args()
  rng = np.random.default_rng(0)
  boxes = [((rng.uniform(.04, .1), rng.uniform(.04, .1), rng.uniform(.13, .23)), rng.uniform(.1, .4))
           for _ in range(a.boxes)]
  cyls = [((rng.uniform(.03, .05), rng.uniform(.13, .23), 0.0), rng.uniform(.1, .4)) for _ in range(a.cylinders)]
  spheres = [((rng.uniform(.065, .08), 0.0, 0.0), rng.uniform(.1, .4)) for _ in range(a.spheres)]
  for name in a.variants.split(","):
    kw = VARIANTS[name]
    rb = sum(bool(run("box", s, m, **kw)) for s, m in boxes)
    rc = sum(bool(run("cylinder", s, m, **kw)) for s, m in cyls)
    rs = sum(bool(run("sphere", s, m, **kw)) for s, m in spheres)
    print(f"{name:28s} boxes held {rb}/{len(boxes)}   cylinders held {rc}/{len(cyls)}"
          + (f"   spheres held {rs}/{len(spheres)}" if spheres else ""), flush=True)


if __name__ == "__main__":
  main()
