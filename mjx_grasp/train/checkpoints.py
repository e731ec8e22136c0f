"""Checkpoints of model-batched training states (orbax-checkpoint)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import uuid
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp.train.state import PyTree


_FORMAT = "mjx_grasp.train_state.v1"


def _leaf_table(tree: PyTree) -> list[dict]:
  """Path, shape and dtype of every leaf (arrays or ShapeDtypeStructs), in flattening order."""
  leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
  return [{"path": jax.tree_util.keystr(p), "shape": [int(d) for d in np.shape(x)],
           "dtype": str(np.dtype(x.dtype))} for p, x in leaves]


def save_checkpoint(path: str | os.PathLike, train_state: PyTree, meta: dict) -> None:
  """Save a (possibly model-batched) TrainState and a JSON-serializable ``meta`` dict to directory ``path``.

  The checkpoint is written to a temporary sibling directory and renamed into place, so ``path`` holds either the
  previous complete checkpoint or the new one, never a partial write. Leaves are stored by index, with a table of
  their tree paths, shapes and dtypes that ``load_checkpoint`` checks; zero-size leaves (orbax cannot store them)
  are recorded in the table only and rebuilt on load.

  Args:
    path: checkpoint directory (created; an existing one is replaced).
    train_state: pytree of arrays, e.g. TrainState or TrainState[M] (a host copy from ``gather_models`` for a state
      sharded over devices: the checkpoint then holds no device layout and restores onto any number of devices).
    meta: JSON-serializable metadata (config, seed ids, chunk index ...; dataclasses and numpy values are
      converted); returned by ``load_checkpoint`` as read back from JSON.
  """
  import orbax.checkpoint as ocp  # heavy import, only needed here

  path = os.path.abspath(os.fspath(path))
  table = _leaf_table(train_state)
  leaves = jax.tree_util.tree_leaves(train_state)
  arrays = {f"leaf_{i:05d}": x for i, x in enumerate(leaves) if np.size(x) > 0}
  # Round trip now: a meta that is not JSON-serializable fails before anything is written.
  record = {"format": _FORMAT, "leaves": table, "meta": _jsonable(meta)}

  parent = os.path.dirname(path)
  os.makedirs(parent, exist_ok=True)
  tmp = os.path.join(parent, f".{os.path.basename(path)}.tmp-{uuid.uuid4().hex[:8]}")
  checkpointer = _checkpointer(ocp)
  try:
    checkpointer.save(tmp, args=ocp.args.Composite(
        state=ocp.args.PyTreeSave(arrays), record=ocp.args.JsonSave(record)))
  finally:
    checkpointer.close()
  old = None
  if os.path.exists(path):
    old = os.path.join(parent, f".{os.path.basename(path)}.old-{uuid.uuid4().hex[:8]}")
    os.rename(path, old)
  os.rename(tmp, path)
  if old is not None:
    shutil.rmtree(old, ignore_errors=True)


def load_checkpoint(path: str | os.PathLike, like_state: PyTree, expected_meta: dict | None = None, *,
                    place: Callable[[np.ndarray], Any] | None = None) -> tuple[PyTree, dict]:
  """Restore a checkpoint written by ``save_checkpoint`` into the structure of ``like_state``.

  Args:
    path: checkpoint directory.
    like_state: a state of the expected structure (arrays or ``jax.ShapeDtypeStruct``, e.g. from
      ``jax.eval_shape(batched.init, keys)``).
    expected_meta: optional entries that the stored meta must equal (e.g. ``{"sac": to_dict(cfg.sac)}``).
    place: called with each restored host leaf (numpy, model axis leading) to put it where the caller wants it,
      e.g. padded and sharded over a mesh of another size than the run that saved it; by default a leaf goes where
      the corresponding ``like_state`` leaf is (committed arrays) or to the default device.

  Returns:
    ``(state, meta)``: the restored state (same tree as ``like_state``) and the stored meta dict.

  Raises:
    FileNotFoundError: no checkpoint at ``path``.
    ValueError: the checkpoint does not match ``like_state`` (tree paths, shapes or dtypes) or ``expected_meta``;
      the message names the first differing fields.
  """
  import orbax.checkpoint as ocp

  path = os.path.abspath(os.fspath(path))
  if not os.path.isdir(path):
    raise FileNotFoundError(f"no checkpoint directory at {path}")
  checkpointer = _checkpointer(ocp)
  try:
    record = checkpointer.restore(path, args=ocp.args.Composite(record=ocp.args.JsonRestore()))["record"]
    if not isinstance(record, dict) or record.get("format") != _FORMAT:
      raise ValueError(f"{path} is not a mjx_grasp train-state checkpoint (format {_FORMAT!r} expected)")
    meta = record["meta"]
    _check_meta(path, meta, expected_meta)
    stored, wanted = record["leaves"], _leaf_table(like_state)
    _check_leaves(path, stored, wanted)

    # Restored to host first: device placement below then matches what a fresh ``init`` returns, so the jitted
    # chunk function sees the same input shardings and is not compiled a second time.
    restore_args = {f"leaf_{i:05d}": ocp.RestoreArgs(restore_type=np.ndarray)
                    for i, w in enumerate(wanted) if math.prod(w["shape"]) > 0}
    arrays = checkpointer.restore(path, args=ocp.args.Composite(
        state=ocp.args.PyTreeRestore(restore_args=restore_args)))["state"] if restore_args else {}
  finally:
    checkpointer.close()
  like_leaves, treedef = jax.tree_util.tree_flatten(like_state)
  leaves = []
  for i, (w, like) in enumerate(zip(wanted, like_leaves)):
    host = arrays.get(f"leaf_{i:05d}")
    host = np.zeros(tuple(w["shape"]), np.dtype(w["dtype"])) if host is None else np.asarray(host, np.dtype(w["dtype"]))
    if place is not None:
      leaves.append(place(host))
    elif isinstance(like, jax.Array) and like.committed:
      leaves.append(jax.device_put(host, like.sharding))
    else:
      leaves.append(jnp.asarray(host))  # uncommitted, on the default device, like the outputs of a fresh init
  return jax.tree_util.tree_unflatten(treedef, leaves), meta


def _checkpointer(ocp: Any) -> Any:
  """An orbax Checkpointer for this process.

  With several processes (``jax.distributed``) each process reads checkpoints alone and only the sweep's process 0
  writes them (host copies of the gathered state), so orbax is told that the calling process is the only one taking
  part and holds no barriers with the others.
  """
  if jax.process_count() == 1:
    return ocp.Checkpointer(ocp.CompositeCheckpointHandler())
  me = jax.process_index()
  mp = ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})
  return ocp.Checkpointer(
      ocp.CompositeCheckpointHandler(composite_options=ocp.CompositeOptions(multiprocessing_options=mp)),
      multiprocessing_options=mp)


def _check_meta(path: str, meta: dict, expected: dict | None) -> None:
  if not expected:
    return
  bad = [k for k in expected if _jsonable(expected[k]) != meta.get(k)]
  if bad:
    k = bad[0]
    raise ValueError(f"checkpoint {path} does not match the expected run: meta field {k!r} is {meta.get(k)!r}, "
                     f"expected {_jsonable(expected[k])!r} (mismatched fields: {bad})")


def _json_default(x: Any) -> Any:
  if dataclasses.is_dataclass(x) and not isinstance(x, type):
    return dataclasses.asdict(x)
  if isinstance(x, (np.generic, np.ndarray, jax.Array)):
    return np.asarray(x).tolist()
  raise TypeError(f"checkpoint meta value of type {type(x).__name__} is not JSON-serializable: {x!r}")


def _jsonable(x: Any) -> Any:
  """``x`` as it reads back from JSON (dataclasses as dicts, tuples as lists, numpy values as Python ones)."""
  return json.loads(json.dumps(x, default=_json_default))


def _check_leaves(path: str, stored: list[dict], wanted: list[dict]) -> None:
  if len(stored) != len(wanted):
    s_paths, w_paths = {l["path"] for l in stored}, {l["path"] for l in wanted}
    raise ValueError(
        f"checkpoint {path} has {len(stored)} arrays but the expected train state has {len(wanted)} (different "
        f"config or code?); only in checkpoint: {sorted(s_paths - w_paths)[:5]}, only expected: "
        f"{sorted(w_paths - s_paths)[:5]}")
  diffs = [(s, w) for s, w in zip(stored, wanted) if s != w]
  if diffs:
    lines = [f"{w['path']}: checkpoint {s['path'] if s['path'] != w['path'] else ''}shape {tuple(s['shape'])} "
             f"{s['dtype']} vs expected shape {tuple(w['shape'])} {w['dtype']}" for s, w in diffs[:5]]
    raise ValueError(f"checkpoint {path} does not match the expected train state (different config, number of "
                     f"models or code?) in {len(diffs)} arrays:\n  " + "\n  ".join(lines))
