"""The host side of a sweep checkpoint: copying M models' training state to the host and writing it.

    python -m benchmarks.checkpoint_io --out DIR [--models 70] [--dir PATH]

Builds the model-batched TrainState of M models with the sweep's sizes (``train.make_batched`` over an env of the
grasp env's observation and action sizes, ``benchmarks.learner.FreeEnv``; replay buffers of ``sac.replay_size``),
fills every leaf with random values of its dtype (partly empty buffers of a real run compress better), and
times, best of 2 (after one untimed write):

* ``host_copy``: ``jax.device_get`` of the whole state (what the sweep does before a checkpoint; on a GPU this is the
  copy that cannot overlap the next chunk, because the next chunk donates the state);
* ``save_checkpoint``: ``mjx_grasp.train.save_checkpoint`` (orbax, compressed, as the sweep writes it);
* ``orbax_uncompressed``: an orbax ``PyTreeSave`` of the same leaves with ``use_compression=False`` (without the
  checkpoint's JSON record);
* ``np_save``: ``np.save`` of the leaves into one ``.npz`` without compression (a floor for the disk).

Reports seconds and GB/s per method and writes DIR/checkpoint_io.json. Orbax needs several times the state's size
in host memory while writing; pick ``--models`` to fit (280 models: 5.3 GB without the envs' physics states).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import device_info, write_json
from benchmarks.learner import FreeEnv
from mjx_grasp import config as config_lib
from mjx_grasp import train


def random_state(models: int, sac_cfg, seed: int = 0):
  """A model-batched TrainState of ``models`` models (sweep sizes) on the device, every leaf random."""
  fns = train.make_batched(train.make_train(FreeEnv(), sac_cfg))
  like = jax.eval_shape(fns.init, jax.vmap(jax.random.PRNGKey)(jnp.arange(models)))
  rng = np.random.default_rng(seed)

  def fill(x):
    if np.issubdtype(x.dtype, np.floating):
      return jnp.asarray(rng.standard_normal(x.shape, dtype=np.float32).astype(x.dtype))
    if x.dtype == bool:
      return jnp.asarray(rng.random(x.shape) < 0.5)
    return jnp.asarray(rng.integers(0, 1000, x.shape).astype(x.dtype))

  return jax.tree_util.tree_map(fill, like)


def _orbax_uncompressed(path: str, host_state) -> None:
  import orbax.checkpoint as ocp
  arrays = {f"leaf_{i:05d}": x for i, x in enumerate(jax.tree_util.tree_leaves(host_state)) if np.size(x) > 0}
  ck = ocp.Checkpointer(ocp.PyTreeCheckpointHandler(use_compression=False))
  try:
    ck.save(path, args=ocp.args.PyTreeSave(arrays))
  finally:
    ck.close()


def _np_save(path: str, host_state) -> None:
  leaves = {f"leaf_{i:05d}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_leaves(host_state))}
  with open(path + ".npz", "wb") as f:
    np.savez(f, **leaves)
    f.flush()
    os.fsync(f.fileno())


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--models", type=int, default=70)
  p.add_argument("--dir", default=None, help="where to write the checkpoints (default: a temporary directory)")
  args = p.parse_args(argv)
  if args.models < 1:
    p.error(f"--models must be >= 1, got {args.models}")
  sac = config_lib.default_config().sac
  info = device_info()
  print(info, flush=True)
  state = jax.block_until_ready(random_state(args.models, sac))
  nbytes = sum(int(np.size(x)) * np.dtype(x.dtype).itemsize for x in jax.tree_util.tree_leaves(state))
  gb = nbytes / 1e9
  print(f"{args.models} models: {gb:.2f} GB of training state (replay {sac.replay_size:,} per model)", flush=True)
  base = tempfile.mkdtemp(prefix="ckpt_io_", dir=args.dir)
  rows = []
  try:
    host = jax.device_get(state)
    methods = {
        "host_copy": lambda path: jax.device_get(state),
        "save_checkpoint": lambda path: train.save_checkpoint(path, host, {"chunk": 1}),
        "orbax_uncompressed": lambda path: _orbax_uncompressed(path, host),
        "np_save": lambda path: _np_save(path, host),
    }
    for name, fn in methods.items():
      walls = []
      for i in range(3):
        path = os.path.join(base, f"{name}_{i}")
        t0 = time.perf_counter()
        fn(path)
        walls.append(time.perf_counter() - t0)
        for q in (path, path + ".npz"):
          if os.path.isdir(q):
            shutil.rmtree(q)
          elif os.path.exists(q):
            os.remove(q)
      best = min(walls[1:])
      rows.append({"method": name, "seconds": best, "gb_per_s": gb / best, "first_s": walls[0]})
      print(f"{name:20s} {best:7.2f} s  {gb / best:6.2f} GB/s  (first call {walls[0]:.2f} s)", flush=True)
  finally:
    shutil.rmtree(base, ignore_errors=True)
  write_json(args.out, "checkpoint_io.json", {"info": info, "models": args.models, "state_gb": gb,
                                              "replay_size": sac.replay_size, "rows": rows})
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
