"""Devices: the model axis partitioned over a mesh (train and evaluate both use these)."""

from __future__ import annotations

from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp import _mjx_compat
from mjx_grasp.train.state import PyTree


#: Name of the mesh axis that the model axis is partitioned over.
MODEL_AXIS = "models"


def model_mesh(devices: Sequence[jax.Device]) -> jax.sharding.Mesh:
  """A one-axis mesh (axis :data:`MODEL_AXIS`) over ``devices``, in the given order."""
  return jax.sharding.Mesh(np.asarray(list(devices), dtype=object), (MODEL_AXIS,))


def model_sharding(mesh: jax.sharding.Mesh) -> jax.sharding.NamedSharding:
  """Sharding of an array whose leading axis is the model axis: that axis split over the mesh, the rest whole."""
  return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(MODEL_AXIS))


def replicated_sharding(mesh: jax.sharding.Mesh) -> jax.sharding.NamedSharding:
  """Sharding of an array every device needs whole (e.g. test cases shared by all models)."""
  return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())


def per_device(fn: Callable, mesh: jax.sharding.Mesh | None, replicated: tuple[int, ...] = ()) -> Callable:
  """``fn`` (vmapped over the leading model axis of every argument and result) run on each device's models: the
  one place where a model-batched function is spread over a mesh (training, ``sac.make_batched``; testing,
  ``evaluate.make_batched``).

  Args:
    fn: the model-batched function.
    mesh: a one-axis mesh (``model_mesh``), or None: ``fn`` itself.
    replicated: positions of arguments without a model axis, which every device receives whole (the test cases).
  """
  if mesh is None:
    return fn
  spec = jax.sharding.PartitionSpec(MODEL_AXIS)
  # No collectives inside: each device's block of models is an independent vmapped program, so a model's results do
  # not depend on the device count.
  if not replicated:
    return jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)

  def run(*args):
    in_specs = tuple(jax.sharding.PartitionSpec() if i in replicated else spec for i in range(len(args)))
    return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=spec, check_vma=False)(*args)

  return run


def padded_size(num_models: int, num_devices: int) -> int:
  """Smallest multiple of ``num_devices`` that holds ``num_models`` models."""
  return -(-num_models // num_devices) * num_devices


def pad_models(tree: PyTree, size: int) -> PyTree:
  """Host copy of a model-batched tree with its model axis padded to ``size`` by repeating the last model.

  A padding model is a copy of the last real one (same key, same parameters), so it computes the same thing as that
  model and never influences any other; drop it from every result (``gather_models(..., num_models)``).
  """

  def pad(x):
    x = np.asarray(x)
    extra = size - x.shape[0]
    if extra < 0:
      raise ValueError(f"pad_models: {x.shape[0]} models do not fit {size}")
    return x if extra == 0 else np.concatenate([x, np.repeat(x[-1:], extra, axis=0)], axis=0)

  # MuJoCo Warp's shared buffers have no model axis: they stay as they are.
  return _mjx_compat.map_batched(pad, tree)


def take_models(tree: PyTree, index: jax.Array, shared: Any = None) -> PyTree:
  """Models ``index`` (an int array) of a model-batched tree, gathered along the model axis.

  MuJoCo Warp's shared buffers (one contact buffer for every world of a call, no model axis) stay ``tree``'s when
  ``shared`` is None; otherwise every Warp data of the result takes them from ``shared``, Warp data whose buffers
  are sized for the ``len(index)`` models' worlds (the template of the scene that will step them)."""
  sub = _mjx_compat.map_batched(lambda x: x[index], tree)
  return sub if shared is None else _mjx_compat.with_shared(sub, shared)


def put_models(tree: PyTree, index: jax.Array, sub: PyTree) -> PyTree:
  """``tree`` with its models ``index`` replaced by the models of ``sub`` (a scatter along the model axis; the
  inverse of ``take_models``). Warp's shared buffers and sizes stay ``tree``'s."""
  leaves, treedef = jax.tree_util.tree_flatten(tree)
  sub_leaves, mask = jax.tree_util.tree_leaves(sub), _mjx_compat.shared_mask(tree)
  if not len(leaves) == len(sub_leaves) == len(mask):
    raise ValueError(f"put_models: the trees differ ({len(leaves)} and {len(sub_leaves)} leaves)")
  return treedef.unflatten([x if shared else jnp.asarray(x).at[index].set(s)
                            for x, s, shared in zip(leaves, sub_leaves, mask)])


def _place(x: np.ndarray, sharding: jax.sharding.Sharding) -> jax.Array:
  # Every process builds only its own shards from the (identical) host array, so this also serves several hosts.
  x = np.asarray(x)
  return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def shard_models(tree: PyTree, mesh: jax.sharding.Mesh) -> PyTree:
  """Place a model-batched tree (host or device arrays, model axis a multiple of the mesh size) on the mesh."""
  sharding = model_sharding(mesh)
  return jax.tree_util.tree_map(lambda x: _place(np.asarray(x), sharding), tree)


def replicate(tree: PyTree, mesh: jax.sharding.Mesh) -> PyTree:
  """Place a tree whole on every device of the mesh."""
  sharding = replicated_sharding(mesh)
  return jax.tree_util.tree_map(lambda x: _place(np.asarray(x), sharding), tree)


def gather_models(tree: PyTree, num_models: int | None = None) -> PyTree:
  """Host (numpy) copy of a model-batched tree, keeping the first ``num_models`` models (padding dropped).

  With several processes (``jax.distributed``) every process must call this together: the models held by other
  hosts are gathered to each of them.
  """
  if jax.process_count() > 1:
    from jax.experimental import multihost_utils

    host = multihost_utils.process_allgather(tree, tiled=True)
  else:
    host = jax.device_get(tree)
  host = jax.tree_util.tree_map(np.asarray, host)
  if num_models is None:
    return host
  return _mjx_compat.map_batched(lambda x: x[:num_models], host)
