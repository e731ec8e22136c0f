"""MJX-JAX against MuJoCo Warp: the scripted close-lift-hold on the test cases under both implementations.

    python -m benchmarks.impls --out DIR [--cases PATH] [--impls jax,warp] [--limit N] [--jitter-mm X]
        [--set KEY=VALUE ...]

Every case runs the scripted episode (reset with the case's wrist error, close until contact, settle, lift 15 cm,
hold; no refinement) under each implementation, from the same keys. Reported: the fraction of cases whose hold
outcome agrees with the first implementation's (target >= 95%), per object type and per object x wrist-error case,
the hold and lift rates, non-finite and overflowed episodes, and the wall time of each run (compile included).

``--jitter-mm X`` adds one more run of the first implementation on the same cases with every wrist translation error
shifted by U[-X, X] mm per axis (a fixed draw): how often the outcome flips under a shift far below any physical
tolerance is the floor that the agreement of two implementations can be read against.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.common import device_info, write_json
from mjx_grasp import scripted
from mjx_grasp.types import OBJECT_TYPES, WRIST_CASES


def agreement(rows: dict, ref: dict) -> dict:
  """Hold-outcome agreement of ``rows`` with ``ref`` over the cases where neither ended non-finite."""
  valid = (rows["nonfinite"] == 0) & (ref["nonfinite"] == 0)
  same = rows["hold_success"] == ref["hold_success"]
  cell = {}
  for o in OBJECT_TYPES:
    for w in WRIST_CASES:
      m = valid & (rows["object_type"] == o) & (rows["wrist_case"] == w)
      if m.any():
        cell[f"{o}/{w}"] = {"n": int(m.sum()), "agree": float(same[m].mean()),
                            "hold": float(rows["hold_success"][m].mean()), "hold_ref": float(ref["hold_success"][m].mean())}
  return {"n_compared": int(valid.sum()), "hold_agreement": float(same[valid].mean()) if valid.any() else float("nan"),
          "by_object": {o: float(same[valid & (rows["object_type"] == o)].mean()) for o in OBJECT_TYPES
                        if (valid & (rows["object_type"] == o)).any()},
          "by_cell": cell}


def jittered(cases, bound: float, seed: int = 2022):
  """``cases`` with every wrist translation error shifted by U[-bound, bound] metres per axis (fixed draw)."""
  import jax.numpy as jnp

  shift = np.random.default_rng(seed).uniform(-bound, bound, size=np.shape(cases.wrist_error)[:-1] + (3,))
  err = jnp.asarray(cases.wrist_error)
  return cases.replace(wrist_error=err.at[..., :3].add(jnp.asarray(shift, err.dtype)))


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--cases", default=None, help="test cases CSV (default: the project's generated set)")
  p.add_argument("--impls", default="jax,warp")
  p.add_argument("--limit", type=int, default=0, help="use only N cases spread over the set (0 = all)")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--jitter-mm", type=float, default=0.0,
                 help="also run the first implementation with the wrist translation errors shifted by U[-X, X] mm")
  p.add_argument("--set", action="append", default=[])
  args = p.parse_args(argv)
  import jax

  cases = scripted.load_cases(args.cases)
  n_all = int(np.shape(cases.mass)[0])
  if args.limit:
    pick = np.linspace(0, n_all - 1, args.limit).astype(int)
    cases = jax.tree_util.tree_map(lambda x: x[pick], cases)
  info = device_info()
  print(info, flush=True)
  if args.jitter_mm < 0:
    raise SystemExit(f"--jitter-mm must be >= 0, got {args.jitter_mm}")
  impls = [i.strip() for i in args.impls.split(",") if i.strip()]
  plan = [(impl, impl, cases) for impl in impls]
  if args.jitter_mm > 0:
    plan.append((f"{impls[0]}+jitter{args.jitter_mm:g}mm", impls[0], jittered(cases, args.jitter_mm * 1e-3)))
  runs = []
  for name, impl, run_cases in plan:
    cfg = scripted.scripted_config(args.set + [f"sim.impl={impl}"])
    t0 = time.time()
    rows = scripted.run_scripted(cfg, run_cases, seed=args.seed, progress=False)
    wall = time.time() - t0
    runs.append({"impl": name, "wall_s": wall, "rows": rows})
    print(f"{name}: hold {rows['hold_success'].mean():.3f} lift {rows['lift_success'].mean():.3f} "
          f"nonfinite {int(rows['nonfinite'].sum())} overflow {int(rows['overflow'].sum())} "
          f"invalid {int(rows['invalid'].sum())} ({wall:.0f} s, compile included)", flush=True)
    print(scripted.summary_table(rows), flush=True)
    write_json(args.out, f"impls_{name}.json", {"impl": name, "wall_s": wall,
                                                 "rows": {k: np.asarray(v).tolist() for k, v in rows.items()}})
  ref = runs[0]["rows"]
  summary = []
  for r in runs:
    rows = r["rows"]
    s = {"impl": r["impl"], "wall_s": r["wall_s"], "reference": runs[0]["impl"], **agreement(rows, ref),
         "hold_rate": float(rows["hold_success"].mean()), "lift_rate": float(rows["lift_success"].mean()),
         "nonfinite": int(rows["nonfinite"].sum()), "overflow": int(rows["overflow"].sum()),
         "invalid": int(rows["invalid"].sum())}
    summary.append(s)
    print(f"{r['impl']} vs {runs[0]['impl']}: hold outcome agrees on {s['hold_agreement']:.1%} of "
          f"{s['n_compared']} cases; by object {s['by_object']}", flush=True)
  write_json(args.out, "impls.json", {"info": info, "n_cases": int(np.shape(cases.mass)[0]), "summary": summary,
                                       "overrides": args.set})
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
