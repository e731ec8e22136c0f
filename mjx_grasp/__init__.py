"""mjx_grasp: massively parallel learning of tactile grasp refinement on MuJoCo MJX.

Public entry points:
  * ``mjx_grasp.metrics``: exact, jit-able, differentiable grasp metrics (imports jax and numpy only).
  * ``python -m mjx_grasp.sweep``: the paper's experiments as one vectorized batch.
  * ``python -m mjx_grasp.scripted``: the scripted close-lift-hold baseline on the test cases.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
