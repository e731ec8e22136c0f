"""How far float32 rounding-sized changes carry in a closed grasp: MJX, from a closed MuJoCo C box grasp at case A
(the grasp of tests/test_physics.py's one-type scene test), qpos after 20 physics steps with one qpos entry moved by
1e-6, against the unmoved run.

    python -m tools.qpos_sensitivity [--steps 20] [--delta 1e-6]

Prints the largest qpos change for each moved entry (docs/performance.md, "Colliders of the inactive shapes").
"""
import argparse

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjx_grasp import env as env_lib
from mjx_grasp import model as model_lib
from mjx_grasp.config import SimConfig

BOX = ("box", (0.07, 0.065, 0.18), 0.3)


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--steps", type=int, default=20)
  p.add_argument("--delta", type=float, default=1e-6)
  args = p.parse_args()
  sim = SimConfig()
  name, size, mass = BOX
  m = model_lib.load_mj_model(name, size, mass, sim=sim)
  case = model_lib.case_from_object(name, size, mass)
  d_c = env_lib.mujoco_c_grasp(m, case, (2.6, 2.6, 2.6), steps=400)
  mx = model_lib.apply_case(model_lib.build(sim), case)

  @jax.jit
  def run(q):
    d = mjx.make_data(mx).replace(qpos=q, qvel=jnp.asarray(d_c.qvel), ctrl=jnp.asarray(d_c.ctrl))
    d, _ = jax.lax.scan(lambda x, _: (mjx.step(mx, x), None), d, None, length=args.steps)
    return d.qpos

  q0 = jnp.asarray(d_c.qpos, jnp.float32)
  base = run(q0)
  for k in (0, 13):
    moved = run(q0.at[k].add(args.delta))
    diff = np.abs(np.asarray(moved - base))
    print(f"qpos[{k}] + {args.delta:g}: largest qpos change after {args.steps} steps {diff.max():.2e} "
          f"(entry {int(diff.argmax())})")


if __name__ == "__main__":
  main()
