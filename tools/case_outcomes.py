"""Which test cases every model fails (or holds): the per-case outcome of a finished run's test results.

    python -m tools.case_outcomes RUN [--metric hold_success] [--object-type cylinder] [--json OUT.json]

RUN is a run directory or its ``test_results.csv`` (also ``.csv.gz``). For every test case it prints the rate over
the models of each configuration and the end reasons of the failures, then the cases that fail in every model of
every configuration: outcomes that no policy changes are decided by the case and the physics, not by learning (a
case every configuration fails, ``none`` and ``beta`` included, points at the grasp the case starts from). Episodes
with a non-finite state or an invalid case are left out of the rates, as the sweep's statistics leave them out.
Exit code 0, or 2 on bad input.
"""
from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np

from mjx_grasp import stats

METRICS = ("hold_success", "lift_success")
_COLUMNS = ("config", "case_id", "object_type", "wrist_case", "end_reason", "nonfinite", "invalid")


def _results_path(arg: str) -> Path:
  p = Path(arg)
  if p.is_dir():
    gz = p / "test_results.csv.gz"
    p = p / "test_results.csv" if (p / "test_results.csv").is_file() or not gz.is_file() else gz
  if not p.is_file():
    raise SystemExit(f"case_outcomes: no test results at {p} (give a finished run directory or its test_results.csv)")
  return p


def case_outcomes(table: dict[str, np.ndarray], metric: str = "hold_success") -> dict:
  """Per-case rates by configuration and the failures' end reasons.

  Args:
    table: a test-results table (``stats.load_table``) with the columns of ``_COLUMNS`` and ``metric``.
    metric: ``hold_success`` or ``lift_success``.

  Returns:
    ``{"configs": [...], "cases": [{"case_id", "object_type", "wrist_case", "rate": {config: rate}, "n": {config:
    n}, "fail_reasons": {reason: count}}, ...], "always_fail": [case_id, ...], "always_succeed": [case_id, ...]}``;
    a case is in ``always_fail`` when no scored episode of any configuration succeeded (and at least one was scored).
  """
  if metric not in METRICS:
    raise ValueError(f"metric = {metric!r}: must be one of {', '.join(METRICS)}")
  scored = (table["nonfinite"] == 0) & (table["invalid"] == 0)
  configs = sorted(set(table["config"].tolist()))
  success = collections.defaultdict(lambda: collections.defaultdict(list))
  reasons = collections.defaultdict(collections.Counter)
  meta = {}
  for i in np.flatnonzero(scored):
    cid = int(table["case_id"][i])
    meta.setdefault(cid, (str(table["object_type"][i]), str(table["wrist_case"][i])))
    ok = int(table[metric][i])
    success[cid][str(table["config"][i])].append(ok)
    if not ok:
      reasons[cid][str(table["end_reason"][i])] += 1
  cases = []
  for cid in sorted(success):
    per = success[cid]
    cases.append({"case_id": cid, "object_type": meta[cid][0], "wrist_case": meta[cid][1],
                  "rate": {c: float(np.mean(per[c])) for c in configs if per[c]},
                  "n": {c: len(per[c]) for c in configs if per[c]},
                  "fail_reasons": dict(reasons[cid])})
  always_fail = [c["case_id"] for c in cases if all(r == 0.0 for r in c["rate"].values())]
  always_succeed = [c["case_id"] for c in cases if all(r == 1.0 for r in c["rate"].values())]
  return {"metric": metric, "configs": configs, "cases": cases, "always_fail": always_fail,
          "always_succeed": always_succeed}


def format_table(result: dict, object_type: str | None = None) -> str:
  """The per-case rates (%) as a markdown table, and the always-failing cases per object type."""
  configs = result["configs"]
  lines = ["| case | type | wrist case | " + " | ".join(configs) + " | failures' end reasons |",
           "|---|---|---|" + "---|" * len(configs) + "---|"]
  for c in result["cases"]:
    if object_type and c["object_type"] != object_type:
      continue
    rates = " | ".join(f"{100 * c['rate'][k]:.0f}" if k in c["rate"] else "-" for k in configs)
    why = ", ".join(f"{k} {v}" for k, v in sorted(c["fail_reasons"].items(), key=lambda kv: -kv[1]))
    lines.append(f"| {c['case_id']} | {c['object_type']} | {c['wrist_case']} | {rates} | {why} |")
  by_type = collections.defaultdict(list)
  kinds = {c["case_id"]: c["object_type"] for c in result["cases"]}
  for cid in result["always_fail"]:
    by_type[kinds[cid]].append(cid)
  n_type = collections.Counter(kinds.values())
  lines.append("")
  lines.append(f"Cases that every model of every configuration fails ({result['metric']}):")
  for t in sorted(n_type):
    if object_type and t != object_type:
      continue
    ids = by_type.get(t, [])
    lines.append(f"- {t}: {len(ids)} of {n_type[t]}" + (f" ({', '.join(map(str, ids))})" if ids else ""))
  return "\n".join(lines)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(prog="python -m tools.case_outcomes", description=__doc__.splitlines()[0])
  p.add_argument("run", help="a finished run directory (or its test_results.csv / .csv.gz)")
  p.add_argument("--metric", default="hold_success", choices=METRICS)
  p.add_argument("--object-type", choices=("box", "cylinder", "sphere"), help="show only this object type")
  p.add_argument("--json", help="write the result as JSON here")
  args = p.parse_args(argv)
  try:
    table = stats.load_table(_results_path(args.run), required=_COLUMNS + (args.metric,))
  except ValueError as e:
    print(f"case_outcomes: {e}", file=sys.stderr)
    return 2
  result = case_outcomes(table, args.metric)
  print(format_table(result, args.object_type))
  if args.json:
    Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
  return 0


if __name__ == "__main__":
  sys.exit(main())
