"""Compare the test success rates of two finished sweep runs of one protocol (e.g. before and after a change).

    python -m tools.compare_runs RUN_A RUN_B [--metric hold_success] [--alpha 0.05] [--json OUT.json]

RUN_A and RUN_B are run directories or their ``test_results.csv`` (also gzip-compressed, ``.csv.gz``). Prints, per
configuration, per object type and for all models, both runs' rates (mean over models, +- one standard error),
Welch's t-test and the paired t-test (models both runs have) on the per-model rates and Fisher's exact test on the
pooled grasps (``mjx_grasp.stats.compare_runs``), then the verdict. Exit code 0 when the runs are statistically
indistinguishable at ``--alpha``, 1 when they differ, 2 on bad input.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from mjx_grasp import report, stats

METRICS = ("hold_success", "lift_success")


def _results_path(arg: str) -> Path:
  p = Path(arg)
  if p.is_dir():
    p = p / "test_results.csv"
  if not p.is_file():
    raise SystemExit(f"compare_runs: no test results at {p} (give a finished run directory or its test_results.csv)")
  return p


def _pct(v) -> str:
  return "-" if v is None or not math.isfinite(v) else f"{100 * v:.1f}"


def format_table(result: dict, label_a: str = "a", label_b: str = "b") -> str:
  """The comparison as a markdown table."""
  lines = [f"| group | {label_a} rate % (models, grasps) | {label_b} rate % (models, grasps) | diff pp | "
           "Welch p | Holm p | paired p (models) | Fisher p |", "|---|---|---|---|---|---|---|---|"]

  def line(name, r, holm="-"):
    lines.append(
        f"| {name} | {_pct(r['rate_a'])} +- {_pct(r['se_a'])} ({r['models_a']}, {r['grasps_a']}) | "
        f"{_pct(r['rate_b'])} +- {_pct(r['se_b'])} ({r['models_b']}, {r['grasps_b']}) | {_pct(r['diff'])} | "
        f"{report.format_pvalue(r['p_welch'])} | {holm} | {report.format_pvalue(r['p_paired'])} "
        f"({r['models_paired']}) | {report.format_pvalue(r['p_fisher'])} |")

  for r in result["configs"]:
    line(r["config"], r, report.format_pvalue(r["p_holm"]))
  for r in result["object_types"]:
    line(f"all configs, {r['object_type']}", r)
  if result["overall"] is not None:
    line("all", result["overall"])
  return "\n".join(lines)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(prog="python -m tools.compare_runs", description=__doc__.splitlines()[0])
  p.add_argument("run_a", help="first run directory (or its test_results.csv)")
  p.add_argument("run_b", help="second run directory (or its test_results.csv)")
  p.add_argument("--metric", default="hold_success", choices=METRICS)
  p.add_argument("--alpha", type=float, default=0.05)
  p.add_argument("--configs", default=None, help="comma-separated configurations (default: those in both runs)")
  p.add_argument("--json", default=None, metavar="PATH", help="also write the comparison as JSON")
  args = p.parse_args(argv)
  if not 0.0 < args.alpha < 1.0:
    p.error(f"--alpha must lie in (0, 1), got {args.alpha}")
  try:
    a = stats.load_test_results(_results_path(args.run_a))
    b = stats.load_test_results(_results_path(args.run_b))
    configs = None if args.configs is None else [c.strip() for c in args.configs.split(",") if c.strip()]
    result = stats.compare_runs(a, b, metric=args.metric, configs=configs, alpha=args.alpha)
  except (ValueError, KeyError) as e:
    print(f"compare_runs: {e}", file=sys.stderr)
    return 2
  if not result["configs"]:
    print(f"compare_runs: the runs share no configuration (a: {result['only_a']}, b: {result['only_b']})",
          file=sys.stderr)
    return 2
  print(f"{args.metric}: a = {args.run_a}, b = {args.run_b}")
  print(format_table(result))
  for side in ("a", "b"):
    if result[f"only_{side}"]:
      print(f"only in run {side} (not compared): {', '.join(result[f'only_{side}'])}")
  verdict = "indistinguishable" if result["indistinguishable"] else "different"
  print(f"verdict at alpha {args.alpha}: {verdict}")
  if args.json:
    Path(args.json).write_text(json.dumps(stats.to_jsonable(result), indent=1, allow_nan=False))
  return 0 if result["indistinguishable"] else 1


if __name__ == "__main__":
  sys.exit(main())
