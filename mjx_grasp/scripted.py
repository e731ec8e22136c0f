"""The scripted baseline: close until contact, no refinement, lift 15 cm, hold (the hand's success without RL).

    python -m mjx_grasp.scripted --out scripted.csv [--cases PATH] [--set sim.timestep=...] [--batch N]

Every argument is checked before any simulation; a bad one gives one line ``error: ...`` on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import numpy as np

from mjx_grasp import cases as cases_lib
from mjx_grasp import config as config_lib
from mjx_grasp import evaluate
from mjx_grasp.env import GraspEnv
# sweep imports no module of the package at its top but config and results, and never scripted: no import cycle.
from mjx_grasp.model import CPU_LAPACK_SAFE_BATCH, cpu_lapack_warning
from mjx_grasp.types import OBJECT_TYPES, WRIST_CASES


class Chunk(NamedTuple):
  """One batch of ``run_scripted``: the case indices it steps (all chunks of a plan have one length) and how many
  of them are real (the rest repeat the last real index, padding)."""

  indices: np.ndarray
  n_real: int


def scripted_config(overrides=()) -> config_lib.Config:
  return config_lib.apply_overrides(config_lib.default_config(name="scripted"), ["env.refine_steps=0", *overrides])


def load_cases(path: str | None):
  """The grasp cases of a test set named as in ``cases.CASE_SETS`` ("authors", "generated") or a CSV file (None:
  the generated set)."""
  return cases_lib.load_test_set(path).to_grasp_cases()


def cpu_batch_limit_applies(impl: str, backend: str, jaxlib_version: str) -> bool:
  """Whether an MJX-JAX batch above :data:`~mjx_grasp.model.CPU_LAPACK_SAFE_BATCH` envs may deadlock here: MJX-JAX
  (``impl``, as resolved by the scene) on the CPU under jaxlib before 0.11 (see that constant)."""
  return cpu_lapack_warning(CPU_LAPACK_SAFE_BATCH + 1, impl, backend, jaxlib_version) is not None


def plan_batches(n_cases: int, limit: int | None, applies: bool = True) -> list[Chunk]:
  """Split ``n_cases`` cases into batches of at most ``limit`` envs.

  Args:
    n_cases: the number of cases (>= 1).
    limit: the most envs per batch; None for no limit.
    applies: whether the limit applies (False: one batch of every case).

  Returns:
    One chunk of every case in order when the limit does not apply or is not exceeded; otherwise
    ``ceil(n_cases / limit)`` chunks of ``limit`` indices each, in order, the last padded by repeating its last case
    (so that every chunk has one shape and the program compiles once).
  """
  if n_cases < 1:
    raise ValueError(f"plan_batches: n_cases must be >= 1, got {n_cases}")
  if limit is not None and limit < 1:
    raise ValueError(f"plan_batches: limit must be >= 1 or None, got {limit}")
  if not applies or limit is None or n_cases <= limit:
    return [Chunk(np.arange(n_cases), n_cases)]
  chunks = []
  for start in range(0, n_cases, limit):
    stop = min(start + limit, n_cases)
    chunks.append(Chunk(np.minimum(np.arange(start, start + limit), stop - 1), stop - start))
  return chunks


def _take(tree, indices: np.ndarray):
  return jax.tree_util.tree_map(lambda x: x[indices], tree)


def make_env(cfg: config_lib.Config, n_cases: int, batch: int | None = None) -> GraspEnv:
  """The scripted baseline's env for ``n_cases`` cases, at most ``batch`` per batch (None: automatic). Raises
  ValueError for a configuration the scene cannot be built for (e.g. a timestep that does not divide the tick)."""
  return GraspEnv.create(cfg, worlds=n_cases if batch is None else min(batch, n_cases))


def run_scripted(cfg: config_lib.Config, cases, seed: int = 0, progress: bool = True, batch: int | None = None,
                 env: GraspEnv | None = None, say: Callable[[str], None] = print, final: bool = False):
  """Run the scripted baseline on ``cases``; one row per case, in order.

  Args:
    cfg: the configuration (``scripted_config``).
    cases: (N,) batched GraspCase.
    seed: the reset keys are ``jax.random.split(PRNGKey(seed), N)``, key i for case i, however the cases are
      batched, so the rows do not depend on the batching.
    progress: print the evaluation's progress lines.
    batch: the most envs per batch (always applied); None: automatic, i.e. at most
      :data:`~mjx_grasp.model.CPU_LAPACK_SAFE_BATCH` where MJX-JAX on the CPU under jaxlib before 0.11 could
      deadlock above that, else every case in one batch.
    env: the env (``make_env(cfg, N, batch)``; built here by default).
    say: receives the notice printed when the cases are split.
    final: also return what the episodes' final states show (``evaluate.final_physics``, one row per case).

  Returns:
    The rows (``evaluate.records``), or with ``final`` the pair (rows, final physics).
  """
  n = int(jax.numpy.shape(cases.mass)[0])
  env = make_env(cfg, n, batch) if env is None else env
  if batch is None:
    limit = CPU_LAPACK_SAFE_BATCH
    applies = cpu_batch_limit_applies(env.scene.impl, jax.default_backend(), jax.lib.__version__)
  else:
    limit, applies = batch, True
    warning = cpu_lapack_warning(min(batch, n), env.scene.impl, jax.default_backend(), jax.lib.__version__)
    if warning:
      say(warning.replace("fewer models, envs per model (sac.num_envs) or test cases (--test-cases)",
                          f"--batch {CPU_LAPACK_SAFE_BATCH} or less"))
  plan = plan_batches(n, limit, applies)
  key = jax.random.PRNGKey(seed)
  if len(plan) == 1:
    state = evaluate.run(env, cases, key, progress=progress)
    rows = evaluate.records(state)
    return (rows, evaluate.final_physics(env, state)) if final else rows

  size = len(plan[0].indices)
  pad = size * len(plan) - n
  reason = ("--batch" if batch is not None else
            f"MJX-JAX on the CPU under jaxlib {jax.lib.__version__} can deadlock above {CPU_LAPACK_SAFE_BATCH} envs")
  say(f"running {n} cases in {len(plan)} batches of {size} ({reason})"
      + (f"; the last padded with {pad} copies of its last case, not reported" if pad else ""))
  # The keys of the unsplit run (evaluate.run splits the seed's key over the N cases), so each case gets the same
  # key in any batching.
  keys = jax.random.split(key, n)
  fns = evaluate.make_batched(env, evaluate.zero_policy, over_models=False)  # one program for every chunk
  env_params = env.default_params()
  parts, finals = [], []
  for i, chunk in enumerate(plan):
    if progress:
      say(f"batch {i + 1}/{len(plan)}: cases {int(chunk.indices[0])}..{int(chunk.indices[chunk.n_real - 1])}")
    state = evaluate.run_keyed(env, _take(cases, chunk.indices), keys[chunk.indices], policy_params=None,
                               env_params=env_params, fns=fns, progress=progress)
    rows = evaluate.records(state)
    parts.append({k: v[:chunk.n_real] for k, v in rows.items()})
    if final:
      finals.append({k: v[:chunk.n_real] for k, v in evaluate.final_physics(env, state).items()})
  join = lambda ps: {k: np.concatenate([p[k] for p in ps]) for k in ps[0]}
  return (join(parts), join(finals)) if final else join(parts)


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


def _parse_batch(text: str | None) -> int | None:
  """``--batch``: None (automatic) or a positive int; ValueError otherwise."""
  if text is None or text.strip().lower() == "auto":
    return None
  try:
    value = int(text)
  except ValueError:
    value = 0
  if value < 1:
    raise ValueError(f"--batch {text}: must be a positive integer (the most envs per batch) or 'auto'")
  return value


def _config_from_sets(sets: list[str]) -> config_lib.Config:
  """``scripted_config(sets)``; a ValueError names the ``--set`` item that caused it."""
  try:
    return scripted_config(sets)
  except ValueError as e:
    error = e
  for i, item in enumerate(sets):  # the first item that fails on its own (with those before it)
    try:
      scripted_config(sets[: i + 1])
    except ValueError as e:
      raise ValueError(f"--set {item}: {e}") from None
  raise ValueError(f"--set: {error}") from None


def _cases_from(path: str | None):
  """``load_cases(path)``; any failure to read or validate the file is a ValueError naming it."""
  try:
    return load_cases(path)
  except (ValueError, OSError) as e:  # UnicodeDecodeError and CaseFileError are ValueErrors
    text = " ".join(str(e).split())
    if path is None:
      raise ValueError(f"generated test set: {text}") from None
    raise ValueError(text if text.startswith(str(path)) else f"--cases {path}: {text}") from None


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True, help="CSV file, one row per test case (its directory must exist)")
  p.add_argument("--cases", default=None, help="test cases CSV (schema of the authors' paper_test_cases.csv); "
                 "default: the project's generated set")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override, repeatable")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--batch", default=None, metavar="N",
                 help="most envs stepped in one batch; the cases run in batches of N (default: automatic, i.e. "
                      f"{CPU_LAPACK_SAFE_BATCH} for MJX-JAX on the CPU under jaxlib before 0.11, where larger "
                      "batches can deadlock, else all cases in one batch)")
  args = p.parse_args(argv)
  problem = cases_lib.check_output_path(args.out)
  if problem is not None:
    print(f"error: --out {args.out}: {problem}", file=sys.stderr)
    return 2
  try:
    batch = _parse_batch(args.batch)
    cfg = _config_from_sets(args.set)
    cases = _cases_from(args.cases)
    env = make_env(cfg, int(np.shape(cases.mass)[0]), batch)  # builds the scene, no simulation
  except ValueError as e:
    print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
    return 2
  t0 = time.time()
  rows = run_scripted(cfg, cases, args.seed, batch=batch, env=env)
  write_csv(rows, args.out)
  print(summary_table(rows))
  print(f"wrote {len(rows['case_id'])} rows to {args.out} in {time.time() - t0:.0f} s")
  return 0


if __name__ == "__main__":
  sys.exit(main())
