"""The only module that touches MJX internals (``Model._impl``, ``Data._impl``).

Everything else reads physics through public fields (qpos, xpos, sensordata, ...). When MJX changes its private
layout, this file is the one to update.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx


def mesh_vertices(mx: mjx.Model, mesh_id: int) -> jax.Array | None:
  """Convex-hull vertices (nvert, 3) of mesh ``mesh_id`` in its geom frame, as MJX collides them (None when no
  collision pair uses the mesh: MJX then builds no convex hull for it)."""
  convex = mx._impl.mesh_convex[mesh_id]
  return None if convex is None else convex.vert


def with_mesh_vertices(mx: mjx.Model, mesh_id: int, vert: jax.Array) -> mjx.Model:
  """Model with the convex vertices of one mesh replaced (same topology: faces, edges and normals kept).

  Valid for scalings that keep every face normal's direction, e.g. (r, r, L) on a z-prism: MJX's convex collider
  reads ``vert`` for support points and ``face_normal`` for the separating axes.
  """
  meshes = list(mx._impl.mesh_convex)
  meshes[mesh_id] = meshes[mesh_id].replace(vert=vert)
  return mx.tree_replace({"_impl.mesh_convex": tuple(meshes)})


def contacts(d: mjx.Data):
  """Raw contact arrays of MJX-JAX data: (geom (ncon, 2), dist (ncon,), pos (ncon, 3), frame (ncon, 3, 3))."""
  c = d._impl.contact
  return c.geom, c.dist, c.pos, c.frame


def contact_forces(mx: mjx.Model, d: mjx.Data) -> jax.Array:
  """Contact-frame forces (ncon, 6) of every contact, as mj_contactForce computes them (tests only)."""
  from mujoco.mjx._src import support

  return jnp.stack([support.contact_force(mx, d, i, to_world_frame=False) for i in range(d._impl.ncon)])


def num_contacts(d: mjx.Data) -> int:
  return int(np.asarray(d._impl.ncon))


def contacts_per_pair(m: mujoco.MjModel) -> dict[frozenset, int]:
  """Contacts MJX-JAX reserves for each colliding geom pair of ``m`` (each collider returns a fixed count)."""
  from mujoco.mjx._src import collision_driver

  out = {}
  for g1, g2, _ in collision_driver.geom_pairs(m):
    types = (mjx.GeomType(int(m.geom_type[g1])), mjx.GeomType(int(m.geom_type[g2])))
    func = collision_driver._COLLISION_FUNC.get(types)
    out[frozenset((int(g1), int(g2)))] = int(getattr(func, "ncon", 1)) if func is not None else 0
  return out
