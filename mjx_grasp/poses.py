"""The hand's poses: 4x4 rigid transforms, the planned side grasp's shell pose with a case's wrist error, the wrist
joint targets and actuator controls that realise a shell pose, and the MuJoCo C twin of the env's grasp pose."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp import hand
from mjx_grasp import model as model_lib
from mjx_grasp.types import GraspCase


def rot_x(a):
  c, s = jnp.cos(a), jnp.sin(a)
  return jnp.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
  c, s = jnp.cos(a), jnp.sin(a)
  return jnp.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
  c, s = jnp.cos(a), jnp.sin(a)
  return jnp.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def euler_sxyz(rpy: jax.Array) -> jax.Array:
  """Static-axes x-y-z Euler angles (tf 'sxyz'): R = Rz(yaw) Ry(pitch) Rx(roll)."""
  return rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0])


def matrix_rpy(r: jax.Array) -> jax.Array:
  """Inverse of euler_sxyz (tf2 getRPY); the wrist's yaw, pitch and roll joint targets."""
  yaw = jnp.arctan2(r[1, 0], r[0, 0])
  pitch = jnp.arctan2(-r[2, 0], jnp.sqrt(r[2, 1] ** 2 + r[2, 2] ** 2))
  roll = jnp.arctan2(r[2, 1], r[2, 2])
  return jnp.stack([roll, pitch, yaw])


def transform(rot: jax.Array, pos: jax.Array) -> jax.Array:
  top = jnp.concatenate([rot, pos[:, None]], axis=1)
  return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]])], axis=0)


def translation(p: jax.Array) -> jax.Array:
  return transform(jnp.eye(3), p)


def grasp_shell_pose(case: GraspCase) -> jax.Array:
  """Shell pose of the planned side grasp composed with the case's wrist error (OI §3.1, step 5)."""
  z = model_lib.object_rest_height(case.object_type, case.size)
  center = jnp.array([hand.OBJECT_XY[0], hand.OBJECT_XY[1], 0.0]) + jnp.array([0.0, 0.0, 1.0]) * z
  tcp_truth = transform(euler_sxyz(jnp.asarray(hand.GRASP_RPY)), center - jnp.array([0.0, hand.GRASP_OFFSET, 0.0]))
  err = case.wrist_error
  tcp = tcp_truth @ translation(err[:3]) @ transform(euler_sxyz(err[3:]), jnp.zeros(3))
  return tcp @ translation(-jnp.asarray(hand.TCP_IN_SHELL))


def wrist_targets(pose: jax.Array) -> jax.Array:
  """The 6 wrist joint targets (x, y, z, yaw, pitch, roll in chain order) that put the shell at ``pose``."""
  return jnp.concatenate([pose[:3, 3], matrix_rpy(pose[:3, :3])[::-1]])


def hand_ctrl(index: model_lib.HandIndex, nu: int, pose: jax.Array, motor: jax.Array) -> jax.Array:
  """Actuator controls: wrist servos to ``pose``, each finger's 3 servos from its motor command, preshape 0.

  Works on MJX and, through ``np.asarray``, on MuJoCo C data (``mujoco.MjData.ctrl``).
  """
  ctrl = jnp.zeros(nu)
  ctrl = ctrl.at[index.wrist_act].set(wrist_targets(pose))
  motor = jnp.asarray(motor)
  per_joint = jnp.stack([motor * hand.MOTOR_TO_PROXIMAL, motor * hand.MOTOR_TO_FLEX, motor * hand.MOTOR_TO_FLEX], 1)
  ctrl = ctrl.at[np.asarray(index.finger_act).reshape(-1)].set(per_joint.reshape(-1))
  return ctrl.at[index.preshape_act].set(0.0)


def mujoco_c_grasp(m, case: GraspCase, motor, steps: int = 0):
  """MuJoCo C data of the hand at ``case``'s shell pose (its wrist error included), servoed to that pose and to the
  finger motor commands ``motor`` (3,) for ``steps`` physics steps.

  The wrist joints start at their targets and the fingers open. This is the C-side twin of the env's grasp pose,
  for comparing MJX with MuJoCo C and for closed-grasp benchmarks; ``m`` is a model of ``case``'s object
  (``model.load_mj_model``).
  """
  import mujoco

  idx = model_lib.hand_index(m)
  pose = grasp_shell_pose(case)
  d = mujoco.MjData(m)
  d.qpos[:] = m.qpos0
  d.qpos[idx.wrist_qpos] = np.asarray(wrist_targets(pose))
  d.ctrl[:] = np.asarray(hand_ctrl(idx, m.nu, pose, jnp.asarray(motor)))
  for _ in range(steps):
    mujoco.mj_step(m, d)
  return d
