"""The only module that touches MJX internals (``Model._impl``, ``Data._impl``).

Everything else reads physics through public fields (qpos, xpos, sensordata, ...). When MJX changes its private
layout, this file is the one to update.

MuJoCo Warp data (``impl="warp"``) has fields that no vmap maps: the contact buffer and a few counters are shared by
every world of a batched call. Any per-env operation on trees that hold such data (select, gather, slice) goes
through ``map_batched``, which leaves the shared fields alone.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx


# MuJoCo Warp buffer overflows that make a world's physics wrong (contacts or constraint rows dropped). The solver's
# iteration-limit bits are not among them: a fixed iteration count is the design.
_BUFFER_OVERFLOW_BITS = (1 << 0) | (1 << 1) | (1 << 2) | (1 << 3) | (1 << 4) | (1 << 5) | (1 << 6) | (1 << 8)


def _shared_fields() -> frozenset[str]:
  from mujoco.mjx.warp import types as warp_types

  return frozenset(warp_types.DATA_NON_VMAP)


def _is_warp(d) -> bool:
  return isinstance(d, mjx.Data) and d.impl == mjx.Impl.WARP


def map_batched(fn, *trees):
  """``jax.tree.map(fn, *trees)``, except on the fields of MuJoCo Warp data that every world shares (the contact
  buffer, its counters): those come from the last tree unchanged. For MJX-JAX data and any other leaf, ``fn`` applies.

  Use it for every per-env select, gather or slice of a tree that holds physics data.
  """
  from mujoco.mjx._src.types import tree_path_to_attr_str

  def on_node(*nodes):
    if not _is_warp(nodes[-1]):
      return jax.tree_util.tree_map(fn, *nodes)
    shared = _shared_fields()
    return jax.tree_util.tree_map_with_path(
        lambda path, *xs: xs[-1] if tree_path_to_attr_str(path) in shared else fn(*xs), *nodes)

  return jax.tree_util.tree_map(on_node, *trees, is_leaf=lambda x: isinstance(x, mjx.Data))


def with_shared(tree, source: mjx.Data):
  """``tree`` with every MuJoCo Warp data in it made like the Warp data ``source`` where the worlds share: its shared
  arrays (the contact buffer, its counters) and its sizes (``naconmax``, ``nworld``, ...) come from ``source``, its
  per-world arrays stay the node's. For data of other worlds than ``source`` was made for (the models of a smaller
  call); everything that is not Warp data is unchanged."""
  from mujoco.mjx._src.types import tree_path_to_attr_str

  shared = _shared_fields()
  src, src_def = jax.tree_util.tree_flatten_with_path(source)
  src_names = [tree_path_to_attr_str(path) for path, _ in src]

  def on_node(node):
    if not _is_warp(node):
      return node
    leaves = jax.tree_util.tree_leaves_with_path(node)
    if [tree_path_to_attr_str(path) for path, _ in leaves] != src_names:
      raise ValueError("with_shared: the Warp data and the source have different fields")
    return src_def.unflatten([s if name in shared else x for name, (_, x), (_, s) in zip(src_names, leaves, src)])

  return jax.tree_util.tree_map(on_node, tree, is_leaf=lambda x: isinstance(x, mjx.Data))


def shared_mask(tree) -> list[bool]:
  """For each leaf of ``tree`` (flatten order): whether it is an array that the worlds of a MuJoCo Warp data share."""
  from mujoco.mjx._src.types import tree_path_to_attr_str

  shared = _shared_fields()
  out: list[bool] = []
  for node in jax.tree_util.tree_leaves(tree, is_leaf=lambda x: isinstance(x, mjx.Data)):
    if _is_warp(node):
      out += [tree_path_to_attr_str(path) in shared for path, _ in jax.tree_util.tree_leaves_with_path(node)]
    else:
      out += [False] * len(jax.tree_util.tree_leaves(node))
  return out


def where(mask: jax.Array, a, b):
  """Per-env select of two trees (leaves with a leading env axis matching ``mask``, or ``mask`` a scalar inside a
  vmap): True takes ``a``. Shared MuJoCo Warp fields come from ``b``."""

  def sel(x, y):
    m = jnp.reshape(mask, jnp.shape(mask) + (1,) * (jnp.ndim(x) - jnp.ndim(mask)))
    return jnp.where(m, x, y)

  return map_batched(sel, a, b)


def warp_graph_mode(name: str) -> Any:
  """MuJoCo Warp's graph-capture mode for ``sim.warp_graph_mode`` (``config.WARP_GRAPH_MODES``); None for "auto"
  (``mjx.put_model`` then picks its default for the device)."""
  if name == "auto":
    return None
  from mujoco.mjx.warp import types as warp_types  # pylint: disable=import-outside-toplevel

  modes = {"warp": "WARP", "jax": "JAX", "warp_staged": "WARP_STAGED", "warp_staged_ex": "WARP_STAGED_EX",
           "none": "NONE"}
  if name not in modes:
    raise ValueError(f"sim.warp_graph_mode must be one of {('auto',) + tuple(modes)}, got {name!r}")
  return getattr(warp_types.GraphMode, modes[name])


def quiet_solver_limits(mx: mjx.Model) -> mjx.Model:
  """A Warp model that does not print a warning whenever the solver stops at its iteration limits (a fixed
  iteration count is the design); buffer overflows still warn, and ``buffer_overflow`` flags them."""
  if mx.impl != mjx.Impl.WARP:
    return mx
  bits = int(mx.opt._impl.warn_overflow) & ~((1 << 9) | (1 << 10))
  return mx.tree_replace({"opt._impl.warn_overflow": bits})


def with_solver_conditional(mx: mjx.Model, on: bool) -> mjx.Model:
  """A Warp model whose solver runs its iterations in a CUDA conditional while loop (``on``, MuJoCo Warp's default)
  or as plain launches (``opt.graph_conditional``, a static that MuJoCo Warp reads when it builds the step's graph)."""
  if mx.impl != mjx.Impl.WARP:
    return mx
  return mx.tree_replace({"opt._impl.graph_conditional": bool(on)})


def warp_solver_conditional(mx: mjx.Model) -> bool:
  """``opt.graph_conditional`` of a Warp model."""
  return bool(mx.opt._impl.graph_conditional)


def warp_warn_overflow(mx: mjx.Model) -> int:
  """The ``opt.warn_overflow`` bits of a Warp model: MuJoCo Warp compiles them into its kernels (a static)."""
  return int(mx.opt._impl.warn_overflow)


def buffer_overflow(d: mjx.Data) -> jax.Array:
  """() bool per world: MuJoCo Warp dropped contacts or constraint rows of this world in the last step (its
  buffers, sized by ``naconmax`` and ``njmax``, were too small); always False for MJX-JAX, whose sizes are static.

  Besides the per-world flags, the shared contact counter is compared with the buffer size: when the worlds of one
  call together need more contacts than the buffer holds, every world of the call is flagged.
  """
  if not _is_warp(d):
    return jnp.bool_(False)
  impl = d._impl
  own = (impl.overflow & _BUFFER_OVERFLOW_BITS) != 0
  total = jnp.any(jnp.asarray(impl.nacon) > impl.naconmax)
  return own | total


def warp_buffers(d: mjx.Data) -> dict[str, int]:
  """Buffer sizes of MuJoCo Warp data: naconmax (contacts, all worlds) and njmax (constraint rows per world)."""
  return {"naconmax": int(d._impl.naconmax), "njmax": int(d._impl.njmax)}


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
