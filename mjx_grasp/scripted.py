"""The scripted baseline: close until contact, no refinement, lift 15 cm, hold (the hand's success without RL).

    python -m mjx_grasp.scripted --out scripted.csv [--cases PATH] [--set sim.timestep=...]
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import jax
import numpy as np

from mjx_grasp import cases as cases_lib
from mjx_grasp import config as config_lib
from mjx_grasp import evaluate
from mjx_grasp.env import GraspEnv
from mjx_grasp.types import OBJECT_TYPES, WRIST_CASES


def scripted_config(overrides=()) -> config_lib.Config:
  return config_lib.apply_overrides(config_lib.default_config(name="scripted"), ["env.refine_steps=0", *overrides])


def load_cases(path: str | None):
  ts = cases_lib.load_test_cases(path) if path else cases_lib.generate_test_set()
  return ts.to_grasp_cases()


def run_scripted(cfg: config_lib.Config, cases, seed: int = 0, progress: bool = True) -> dict[str, np.ndarray]:
  env = GraspEnv.create(cfg, worlds=int(jax.numpy.shape(cases.mass)[0]))
  state = evaluate.run(env, cases, jax.random.PRNGKey(seed), progress=progress)
  return evaluate.records(state)


def write_csv(rows: dict[str, np.ndarray], path: str | Path) -> None:
  keys = list(rows)
  with open(path, "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(keys)
    for i in range(len(rows[keys[0]])):
      w.writerow([rows[k][i] for k in keys])


def summary_table(rows: dict[str, np.ndarray]) -> str:
  """Hold success (%) per object x wrist-error case, with the counts of excluded episodes."""
  valid = (rows["nonfinite"] == 0) & (rows["invalid"] == 0)
  lines = ["| object | " + " | ".join(WRIST_CASES) + " | all |", "|---" * (len(WRIST_CASES) + 2) + "|"]
  for obj in OBJECT_TYPES:
    cells = []
    for wc in list(WRIST_CASES) + [None]:
      m = valid & (rows["object_type"] == obj) & ((rows["wrist_case"] == wc) if wc else True)
      cells.append(f"{100 * rows['hold_success'][m].mean():.0f}" if m.any() else "-")
    lines.append(f"| {obj} | " + " | ".join(cells) + " |")
  overflow = int((rows["overflow"] == 1).sum()) if "overflow" in rows else 0
  lines.append(f"\nexcluded: {int((rows['nonfinite'] == 1).sum())} non-finite"
               + (f" ({overflow} of them MuJoCo Warp buffer overflows: raise sim.warp_contacts_per_world or "
                  f"sim.warp_constraints_per_world)" if overflow else "") + ", "
               f"{int((rows['invalid'] == 1).sum())} knocked over on every retry; "
               f"{int((rows['knocked_retries'] > 0).sum())} cases needed a knocked-over retry")
  return "\n".join(lines)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True, help="CSV file, one row per test case")
  p.add_argument("--cases", default=None, help="test cases CSV (schema of the authors' paper_test_cases.csv); "
                 "default: the project's generated set")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override, repeatable")
  p.add_argument("--seed", type=int, default=0)
  args = p.parse_args(argv)
  try:
    cfg = scripted_config(args.set)
    cases = load_cases(args.cases)
  except ValueError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  t0 = time.time()
  rows = run_scripted(cfg, cases, args.seed)
  write_csv(rows, args.out)
  print(summary_table(rows))
  print(f"wrote {len(rows['case_id'])} rows to {args.out} in {time.time() - t0:.0f} s")
  return 0


if __name__ == "__main__":
  sys.exit(main())
