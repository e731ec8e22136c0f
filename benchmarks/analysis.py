"""The sweep's last stage on the host: tables, statistics, figures and report, at the size of the paper's protocol.

    python -m benchmarks.analysis --out DIR [--models-per-config 40] [--cases 240] [--train-episodes 345037]
                                  [--chunks 12] [--repeats 1]

After the evaluation ``mjx_grasp.sweep`` joins the group's test table and the training chunks' episode files into
``test_results.csv`` and ``train_episodes.csv``, reads them back, computes ``stats.json``, draws the figures and
writes ``report.md`` (``sweep.write_analysis``). No device is involved, so this runs anywhere. It writes synthetic
tables of the protocol's size with the sweep's own columns (the 7 configurations x ``--models-per-config`` seeds x
``--cases`` test episodes; ``--train-episodes`` training episodes split into ``--chunks`` files), then times each
step as the sweep runs it. Outcomes are random (seeded), so the statistics have the work of real ones but no meaning.
In the same run it also times the two slowest steps the plain way (the episode files parsed and rewritten instead of
copied as text; the training table read with Python's cyclic garbage collector running) and reports the ratios.

Writes DIR/analysis.json and prints a table.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.common import device_info, write_json


def protocol_spec(out: Path, models_per_config: int):
  """The sweep's spec for the paper preset with ``models_per_config`` seeds, and its one group."""
  from mjx_grasp import sweep

  spec = sweep.spec_from_args(sweep.build_parser().parse_args(
      ["--seeds", str(models_per_config), "--out", str(out)]))
  cfgs = {c: sweep.build_config(c, spec.overrides, spec.study) for c in spec.configs}
  (group,) = sweep.make_groups(cfgs, spec.seeds, spec.shared_sensing)
  return spec, group


def synthetic_tables(out: Path, group, cases: int, train_episodes: int, chunks: int,
                     seed: int = 0) -> tuple[list[Path], list[Path]]:
  """Write one test table and ``chunks`` episode files the way the sweep writes them (``evaluate.records`` and
  ``sweep.episode_table`` shape the rows); returns (test parts, episode parts)."""
  from mjx_grasp import evaluate, results, sweep
  from mjx_grasp.rewards import TERM_NAMES
  from mjx_grasp.types import END_REASONS, OBJECT_TYPES, WRIST_CASES

  rng = np.random.default_rng(seed)
  m = group.num_models
  n = m * cases
  outcome = {
      "case_id": np.tile(np.arange(cases), m), "object_type": rng.integers(0, len(OBJECT_TYPES), n),
      "wrist_case": rng.integers(0, len(WRIST_CASES), n), "lift_success": rng.random(n) < 0.5,
      "hold_success": rng.random(n) < 0.4, "step_count": rng.integers(1, 28, n), "nonfinite": np.zeros(n, bool),
      "overflow": np.zeros(n, bool), "invalid": rng.random(n) < 0.01, "done": np.ones(n, bool),
      "retries": rng.integers(0, 2, n), "reward_terms": rng.random((n, len(TERM_NAMES))).astype(np.float32),
      "end_reason": rng.integers(0, len(END_REASONS), n), "hold_slip": 0.01 * rng.random(n)}
  rep = lambda values: np.repeat(np.asarray(values), cases)
  cols = {"config": rep(group.model_configs), "reward": rep(group.model_rewards),
          "sensing": rep(group.model_sensings), "seed": rep(group.model_seeds)}
  cols.update(evaluate.records(outcome))
  (out / "parts").mkdir(parents=True, exist_ok=True)
  test_part = out / "parts" / "test_group.csv"
  order = list(sweep.TEST_KEY_COLUMNS) + [c for c in cols if c not in sweep.TEST_KEY_COLUMNS]
  results.write_columns(test_part, cols, order)

  per_chunk = -(-train_episodes // chunks)
  offsets = np.zeros(m, np.int64)
  parts, written = [], 0
  for k in range(chunks):
    rows = []  # as train.episode_rows gives them
    for i in range(written, min(written + per_chunk, train_episodes)):
      mi = i % m
      rows.append({"config": group.model_configs[mi], "seed": group.model_seeds[mi], "episode": i // m,
                   "env_step": 20 * (i // m), "object": OBJECT_TYPES[i % len(OBJECT_TYPES)],
                   "lift_success": bool(rng.random() < 0.5), "hold_success": bool(rng.random() < 0.4),
                   "return": float(rng.normal()), "length": int(rng.integers(1, 28)), "nonfinite": False,
                   "invalid": False, "end_reason": "held", "hold_slip_mm": float(rng.random()),
                   **{f"mean_{t}": float(rng.random()) for t in sweep.EPISODE_TERMS}})
    written += len(rows)
    path = out / "parts" / f"episodes_{k:03d}.csv"
    results.write_csv(path, sweep.episode_table(rows, group, offsets), sweep.TRAIN_COLUMNS)
    parts.append(path)
  return [test_part], parts


def time_analysis(out: Path, test_parts, episode_parts, spec) -> dict[str, float]:
  """Seconds of each step of the sweep's analysis, in the order the sweep runs them."""
  from mjx_grasp import plots, report, results, stats, sweep

  t: dict[str, float] = {}

  def step(name, fn):
    t0 = time.perf_counter()
    value = fn()
    t[name] = time.perf_counter() - t0
    return value

  header, _ = results.read_csv(test_parts[0])
  step("join_test_tables", lambda: results.concat_csv(out / "test_results.csv", test_parts, header))
  step("join_episode_files", lambda: results.concat_csv(out / "train_episodes.csv", episode_parts,
                                                        sweep.TRAIN_COLUMNS))
  tests = step("read_test_results", lambda: stats.load_test_results(out / "test_results.csv"))
  episodes = step("read_train_episodes", lambda: stats.load_train_episodes(out / "train_episodes.csv"))
  summary = step("statistics", lambda: stats.summarize(tests, episodes, experiments=sweep.experiments_of(spec),
                                                       study=spec.study))
  summary["evaluation"], summary["run"] = {}, {}
  step("stats_json", lambda: stats.write_stats_json(summary, out / "stats.json"))
  figures = step("figures", lambda: plots.make_figures(summary, out / "figures"))
  step("report", lambda: report.write_report(out, summary, figures, {}, study=spec.study))
  t["figures_written"] = len(figures)
  return t


def time_alternatives(out: Path, episode_parts) -> dict[str, float]:
  """The two slowest steps done the plain way, in the same run: the episode files parsed and rewritten row by row
  (``read_csv`` + ``write_csv``) instead of copied as text, and the training table read with the cyclic garbage
  collector running."""
  from mjx_grasp import results, stats, sweep

  t: dict[str, float] = {}

  def rows():
    for p in episode_parts:
      yield from results.read_csv(p)[1]

  t0 = time.perf_counter()
  results.write_csv(out / "train_episodes_parsed.csv", rows(), sweep.TRAIN_COLUMNS)
  t["join_episode_files_parsed"] = time.perf_counter() - t0
  t0 = time.perf_counter()
  stats.read_columns(out / "train_episodes.csv")
  t["read_train_episodes_collecting"] = time.perf_counter() - t0
  same = (out / "train_episodes_parsed.csv").read_bytes() == (out / "train_episodes.csv").read_bytes()
  (out / "train_episodes_parsed.csv").unlink()
  if not same:
    raise SystemExit("the parsed join differs from concat_csv's")
  return t


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--out", required=True)
  p.add_argument("--models-per-config", type=int, default=40)
  p.add_argument("--cases", type=int, default=240)
  p.add_argument("--train-episodes", type=int, default=345037, help="the full protocol of Run 5 (docs/journal/2026-12-14.md) had 345,037")
  p.add_argument("--chunks", type=int, default=12)
  p.add_argument("--repeats", type=int, default=1, help="timed passes (best per step is kept)")
  args = p.parse_args(argv)
  for name in ("models_per_config", "cases", "train_episodes", "chunks", "repeats"):
    if getattr(args, name) < 1:
      raise SystemExit(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
  out = Path(args.out)
  info = device_info()
  t0 = time.perf_counter()
  run = out / "run"
  spec, group = protocol_spec(run, args.models_per_config)
  test_parts, episode_parts = synthetic_tables(run, group, args.cases, args.train_episodes, args.chunks)
  result = {"info": info, "models": group.num_models, "cases": args.cases,
            "test_rows": group.num_models * args.cases, "train_episodes": args.train_episodes,
            "chunks": args.chunks, "synthesis_s": time.perf_counter() - t0, "passes": []}
  for _ in range(args.repeats):
    result["passes"].append(time_analysis(run, test_parts, episode_parts, spec))
    result["passes"][-1].update(time_alternatives(run, episode_parts))
  steps = [k for k in result["passes"][0] if k != "figures_written"]
  best = {k: min(p[k] for p in result["passes"]) for k in steps}
  alternatives = {k: best.pop(k) for k in ("join_episode_files_parsed", "read_train_episodes_collecting")}
  result["best_s"], result["alternatives_s"] = best, alternatives
  result["total_s"] = sum(best.values())
  result["ratios"] = {"join_episode_files": alternatives["join_episode_files_parsed"] / best["join_episode_files"],
                      "read_train_episodes": (alternatives["read_train_episodes_collecting"]
                                              / best["read_train_episodes"])}
  write_json(out, "analysis.json", result)
  print(f"{result['test_rows']:,} test rows, {args.train_episodes:,} training episodes in {args.chunks} files")
  print("| step | s | share |\n|---|---|---|")
  for k, v in result["best_s"].items():
    print(f"| {k} | {v:.2f} | {v / result['total_s']:.1%} |")
  print(f"| all | {result['total_s']:.2f} | |")
  print(f"the same run, done the plain way: joining the episode files by parsing and rewriting them "
        f"{alternatives['join_episode_files_parsed']:.2f} s ({result['ratios']['join_episode_files']:.1f}x); "
        f"reading the training table with the garbage collector running "
        f"{alternatives['read_train_episodes_collecting']:.2f} s ({result['ratios']['read_train_episodes']:.2f}x)")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
