"""Analytic grasp quality metrics of Koenig et al. (IROS 2022), exact and jit/vmap/grad-able.

Every function takes ONE grasp: ``n`` contact slots of which a boolean ``mask`` marks the ones in use (fixed shapes,
so a batch of grasps is a plain :func:`jax.vmap`). Slots that are masked out may hold anything, NaN included; they
never reach arithmetic that a gradient could see.

Conventions (all arrays in one common frame, e.g. world or hand frame):
  * ``normals[i]`` points from the hand into the object; it need not be unit length. A zero normal (all components
    exactly 0) or a non-finite one makes its slot inactive.
  * ``forces[i]`` is the force the hand applies to the object, so a pushing contact has ``f . n > 0``.
  * A task wrench ``(f, tau)`` is the wrench the contacts must apply to the object, e.g. ``(0, 0, m g, 0, 0, 0)``
    against gravity (:func:`gravity_wrench`); torques are taken about ``center`` (the object's centre of mass).
  * If any input of a masked-in slot (or ``center``, a task wrench, ``mu``) is not finite, every metric is 0 and
    :attr:`GraspQuality.finite_input` is False.
  * Computation runs in the inputs' float type, at least float32.

Metrics:
  * :func:`epsilon_f`, :func:`epsilon_tau`: Mirtich-Canny decoupled force / torque epsilon (paper eqs. 1-2).
  * :func:`delta_cur`: force-weighted mean friction-cone margin of the current forces (paper eq. 3).
  * :func:`delta_task`: the same margin after adding the least-norm contact forces ``G^+ w`` for each task wrench,
    minimised over the task wrenches (paper eq. 4).
  * :func:`grasp_quality`: all four at once, with the flags that say why a value is 0.

How the hulls are searched and delta_task's pseudoinverse is computed is a static, keyword-only ``options``
argument, a :class:`HullOptions` (None: the defaults); :func:`resolve_options` says what its "auto" values choose on
a backend.

This module imports only jax, numpy and the standard library, so it can be used without MuJoCo.
"""

from mjx_grasp.metrics._core import (STANDARD_GRAVITY, GraspQuality, contact_frames, friction_cone_edges,
                                     hull_primitive_count)
from mjx_grasp.metrics.options import PINV_METHODS, HullOptions, resolve_options
from mjx_grasp.metrics.quality import (delta_cur, delta_task, epsilon_f, epsilon_tau, grasp_matrix, grasp_pinv,
                                       grasp_quality, gravity_wrench)

__all__ = [
    "STANDARD_GRAVITY",
    "GraspQuality",
    "HullOptions",
    "PINV_METHODS",
    "contact_frames",
    "delta_cur",
    "delta_task",
    "epsilon_f",
    "epsilon_tau",
    "friction_cone_edges",
    "grasp_matrix",
    "grasp_pinv",
    "grasp_quality",
    "gravity_wrench",
    "hull_primitive_count",
    "resolve_options",
]
