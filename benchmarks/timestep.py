"""Timestep / solver study: scripted close-lift-hold on the test cases at several (dt, iterations) settings.

    python -m benchmarks.timestep --out DIR [--candidates 1/240:4,1/480:4,1/1920:10] [--cases PATH]
                                  [--set sim.impl=warp ...]

The last candidate is the fine reference. For each other setting: the fraction of cases whose hold outcome agrees
with the reference (target >= 95%), non-finite episodes, lift/hold rates, and wall time per setting.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.common import device_info, write_json
from mjx_grasp import scripted


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--candidates", default="1/240:4,1/480:4,1/1920:10", help="dt:iterations, comma separated")
  p.add_argument("--cases", default=None, help="a test set (authors, generated) or a CSV file (default: generated)")
  p.add_argument("--limit", type=int, default=0, help="use only the first N cases (0 = all)")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="a config override for every candidate (e.g. sim.impl=warp)")
  args = p.parse_args(argv)
  cases = scripted.load_cases(args.cases)
  if args.limit:
    import jax

    cases = jax.tree_util.tree_map(lambda x: x[: args.limit], cases)
  info = device_info()
  print(info, flush=True)
  results = []
  for cand in args.candidates.split(","):
    dt, iters = cand.split(":")
    cfg = scripted.scripted_config([*args.set, f"sim.timestep={dt}", f"sim.iterations={iters}"])
    t0 = time.time()
    rows = scripted.run_scripted(cfg, cases, progress=False)
    wall = time.time() - t0
    results.append({"dt": cfg.sim.timestep, "dt_label": dt, "iterations": int(iters), "wall_s": wall, "rows": rows})
    write_json(args.out, f"timestep_{len(results)}.json", {"dt": dt, "iterations": int(iters), "wall_s": wall,
                                                            "rows": {k: v.tolist() for k, v in rows.items()}})
    print(f"dt {dt} iters {iters}: hold {rows['hold_success'].mean():.3f} lift {rows['lift_success'].mean():.3f} "
          f"nonfinite {rows['nonfinite'].sum()} invalid {rows['invalid'].sum()} ({wall:.0f} s)", flush=True)
  ref = results[-1]["rows"]
  summary = []
  for r in results:
    rows = r["rows"]
    valid = (rows["nonfinite"] == 0) & (ref["nonfinite"] == 0)
    agree = float(np.mean(rows["hold_success"][valid] == ref["hold_success"][valid]))
    per_obj = {o: float(np.mean((rows["hold_success"] == ref["hold_success"])[valid & (rows["object_type"] == o)]))
               for o in ("box", "cylinder", "sphere")}
    summary.append({"dt": r["dt"], "dt_label": r["dt_label"], "iterations": r["iterations"], "wall_s": r["wall_s"],
                    "hold_agreement_with_reference": agree, "agreement_by_object": per_obj,
                    "hold_rate": float(rows["hold_success"].mean()), "lift_rate": float(rows["lift_success"].mean()),
                    "nonfinite": int(rows["nonfinite"].sum()), "invalid": int(rows["invalid"].sum()),
                    "knocked_retry_cases": int((rows["knocked_retries"] > 0).sum()),
                    "hold_by_object": {o: float(rows["hold_success"][rows["object_type"] == o].mean())
                                       for o in ("box", "cylinder", "sphere")}})
    print(summary[-1], flush=True)
  write_json(args.out, "timestep.json", {"info": info, "n_cases": int(len(ref["case_id"])), "cases": args.cases,
                                          "overrides": list(args.set), "summary": summary,
                                          "reference": results[-1]["dt_label"],
                                          "hold": {r["dt_label"] + f":{r['iterations']}": r["rows"]["hold_success"].tolist()
                                                   for r in results}})
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
