"""The grasp-matrix pseudoinverse of delta_task, by each method, at the sweep's reward-sample batch.

    python -m benchmarks.pinv --out DIR [--batch 125440] [--contacts 7] [--methods svd,qr]

``delta_task`` needs G^+ for every reward sample: the sweep's 8,960 envs take 14 samples per period (the ticks of the
period's last window_fraction), so one training iteration computes 125,440 pseudoinverses of (6, 21) grasp matrices
(7 pad contacts). The methods (``metrics.PINV_METHODS``):

- ``svd``: ``jnp.linalg.pinv`` of G (an SVD of the (6, 3n) matrix);
- ``qr``: G^T = QR (Householder), then G^+ = Q (R^T)^+, whose SVD is of the (6, 6) R.

The grasps are drawn as the sweep sees them: 0 to n active contacts (so ranks 0, 3, 5 and 6 all occur), positions a
few centimetres around the centre. Each method's first call (compile) is reported apart from the best of the timed
calls, with its largest deviation from the ``svd`` result relative to that result's scale. Writes DIR/pinv.json.
"""

from __future__ import annotations

import argparse
import functools

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import choice_list, device_info, timed, write_json
from mjx_grasp import metrics
from mjx_grasp.metrics._core import _PINV_ULPS


def grasp_batch(batch: int, contacts: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
  """(batch, 6, 3n) float64 world-frame grasp matrices with 0..n active contacts each, and (batch, 6) task
  wrenches (an upward force)."""
  rng = np.random.default_rng(seed)
  r = rng.normal(scale=0.04, size=(batch, contacts, 3))
  active = np.arange(contacts)[None, :] < rng.integers(0, contacts + 1, size=(batch, 1))
  skew = np.zeros((batch, contacts, 3, 3))
  skew[..., 0, 1], skew[..., 0, 2], skew[..., 1, 2] = -r[..., 2], r[..., 1], -r[..., 0]
  skew -= np.swapaxes(skew, -1, -2)
  blocks = np.concatenate([np.broadcast_to(np.eye(3), skew.shape), skew], axis=2) * active[..., None, None]
  g = np.transpose(blocks, (0, 2, 1, 3)).reshape(batch, 6, 3 * contacts)
  w = np.zeros((batch, 6))
  w[:, 2] = -rng.uniform(0.5, 5.0, size=batch)
  return g, w


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--out", required=True)
  p.add_argument("--batch", type=int, default=8960 * 14)
  p.add_argument("--contacts", type=int, default=7)
  p.add_argument("--methods", default=",".join(metrics.PINV_METHODS))
  p.add_argument("--repeats", type=int, default=5)
  args = p.parse_args(argv)
  methods = choice_list("--methods", args.methods, metrics.PINV_METHODS)
  info = device_info()
  print(info, flush=True)
  g, w = (jnp.asarray(x, jnp.float32) for x in grasp_batch(args.batch, args.contacts))
  rtol = _PINV_ULPS * float(jnp.finfo(g.dtype).eps)
  result = {"info": info, "batch": args.batch, "contacts": args.contacts, "rows": []}
  ref = None
  for m in methods:
    fn = jax.jit(jax.vmap(functools.partial(metrics.grasp_pinv, rtol=rtol, method=m)))
    first, best, out = timed(fn, g, repeats=args.repeats)
    forces = np.asarray(jnp.einsum("bk,bmk->bm", w, out, precision=jax.lax.Precision.HIGHEST))
    if ref is None:
      ref = forces
    scale = np.maximum(np.max(np.abs(ref), axis=1), 1e-6)
    dev = float(np.max(np.abs(forces - ref).max(axis=1) / scale))
    row = {"method": m, "first_call_s": first, "best_s": best, "per_grasp_ns": best / args.batch * 1e9,
           "max_rel_deviation_from_first": dev}
    result["rows"].append(row)
    write_json(args.out, "pinv.json", result)
    print(f"{m:>4}: {best * 1e3:8.3f} ms per batch of {args.batch:,} ({row['per_grasp_ns']:.2f} ns each); "
          f"compile+first {first:.2f} s; max rel. deviation of G^+ w from {methods[0]}: {dev:.2e}", flush=True)
  if len(result["rows"]) > 1:
    base = result["rows"][0]["best_s"]
    for row in result["rows"][1:]:
      row["speedup_vs_first"] = base / row["best_s"]
      print(f"{row['method']} vs {methods[0]}: {row['speedup_vs_first']:.2f}x", flush=True)
    write_json(args.out, "pinv.json", result)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
