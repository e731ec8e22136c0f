"""Checks shared by the physics tests of both MJX implementations (MuJoCo C is the oracle)."""

from __future__ import annotations

import jax
import mujoco
import numpy as np
from mujoco import mjx

from mjx_grasp import env as env_lib
from mjx_grasp import model as model_lib



def closing_matches_mujoco_c(m: mujoco.MjModel, case, impl: str, steps: int = 240, **put_data_kw) -> mjx.Data:
  """Same model ``m`` (of ``case``'s object), same controls: finger and wrist joints after ``steps`` physics steps
  of closing from ``case``'s grasp pose under MJX ``impl`` agree with MuJoCo C, and the fingers really moved.
  Returns the MJX data."""
  d = env_lib.mujoco_c_grasp(m, case, np.array([2.0, 2.0, 2.0]))
  mujoco.mj_forward(m, d)
  mx = mjx.put_model(m, impl=impl)
  dx = mjx.put_data(m, d, impl=impl, **put_data_kw)
  run = jax.jit(lambda dx: jax.lax.scan(lambda c, _: (mjx.step(mx, c), None), dx, None, length=steps)[0])
  dx = run(dx)
  for _ in range(steps):
    mujoco.mj_step(m, d)
  idx = model_lib.hand_index(m)
  fq = idx.finger_qpos.reshape(-1)
  np.testing.assert_allclose(np.asarray(dx.qpos)[fq], d.qpos[fq], atol=0.02)
  np.testing.assert_allclose(np.asarray(dx.qpos)[idx.wrist_qpos], d.qpos[idx.wrist_qpos], atol=2e-3)
  # The fingers really moved (the comparison is not between two resting hands).
  assert d.qpos[idx.finger_qpos[:, 0]].min() > 0.5
  return dx
