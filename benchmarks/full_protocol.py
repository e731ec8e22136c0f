"""The paper's whole protocol, timed from a fresh process, and its science against the paper's, on each test set.

    python -m benchmarks.full_protocol --out DIR [--runs /tmp/protocol] [--seeds 40] [--cases authors,generated]
                                       [--sweep-args "..."]

1. ``python -m mjx_grasp.sweep --seeds N --no-render --cases FIRST`` in a new process (compilation, MuJoCo Warp's
   kernel build and every artifact included): its wall time is the protocol's.
2. For every further test set: the same command with ``--cases SET --models-from <first run>``, which tests the
   same trained models on that set (no training); timed too.
3. From each run's stats.json: hold success per configuration and object type (mean over seeds, standard error),
   the paper's t-tests and point differences, and the end reasons; each set's eps_delta row is checked against
   the paper's claims (SPEC: at least 83.6% overall, every type within 3 points of the paper or above it; the
   t-tests at p < 0.01 where the paper's are; normal vs full not significant; full, normal and binary above none).

Writes DIR/full_protocol.json (and each run's log, config.json, stats.json, report.md, figures and gzipped
tables under DIR/<set>/; the checkpoints stay in --runs) and prints the success table last.
"""

from __future__ import annotations

import argparse
import gzip
import json
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.common import write_json


#: Points below the paper's per-type hold success that still count as matching it (SPEC).
TOLERANCE_POINTS = 3.0
ALPHA = 0.01
TYPES = ("all", "box", "cylinder", "sphere")


def light_info() -> dict[str, Any]:
  """The card and versions, without initializing JAX's backends in this process (``benchmarks.common.device_info``
  would: the sweep's process must own the GPU)."""
  import datetime
  import os
  import platform
  from importlib import metadata

  info: dict[str, Any] = {"date": datetime.date.today().isoformat(), "python": platform.python_version(),
                          "cpu_count": os.cpu_count()}
  for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "warp-lang", "brax"):
    try:
      info[pkg] = metadata.version(pkg)
    except metadata.PackageNotFoundError:
      info[pkg] = None
  try:
    info["gpu"] = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"],
                                 capture_output=True, text=True, timeout=30).stdout.strip() or None
  except (OSError, subprocess.SubprocessError):
    info["gpu"] = None
  return info


def run_logged(cmd: list[str], log: Path) -> tuple[int, float]:
  """Run ``cmd``, streaming its output to stdout and to ``log`` (each line there prefixed with the seconds since the
  start, so the log times every stage); returns (exit code, wall seconds)."""
  log.parent.mkdir(parents=True, exist_ok=True)
  t0 = time.time()
  with open(log, "w") as f:
    f.write("$ " + shlex.join(cmd) + "\n")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    for line in proc.stdout:
      sys.stdout.write(line)
      sys.stdout.flush()
      f.write(f"[{time.time() - t0:7.1f} s] {line}")
      f.flush()
    code = proc.wait()
  return code, time.time() - t0


def success_rows(stats: dict) -> dict[str, dict[str, dict[str, float]]]:
  """``{config: {object_type: {rate, se, n_seeds}}}`` of hold success over all wrist-error cases, in percent."""
  out: dict[str, dict[str, dict[str, float]]] = {}
  for r in stats["success"]["hold_success"]:
    if r.get("wrist_case") != "all":
      continue
    out.setdefault(r["config"], {})[r["object_type"]] = {
        "rate": 100.0 * r["rate"], "se": 100.0 * r["se"] if r.get("se") is not None else None,
        "n_seeds": r.get("n_seeds"), "n_nonfinite": r.get("n_nonfinite", 0), "n_invalid": r.get("n_invalid", 0)}
  return out


def claims(stats: dict, rows: dict) -> dict[str, Any]:
  """The paper's claims checked on one run (see the module docstring); each entry says what was asked and seen."""
  from mjx_grasp.stats import PAPER

  out: dict[str, Any] = {}
  ed = rows.get("eps_delta", {})
  paper = PAPER["hold_success"]["eps_delta"]
  if ed:
    out["eps_delta_overall_at_least_paper"] = {"paper": paper["all"], "ours": ed["all"]["rate"],
                                               "holds": ed["all"]["rate"] >= paper["all"]}
    for t in ("box", "cylinder", "sphere"):
      out[f"eps_delta_{t}_within_{TOLERANCE_POINTS:g}_points"] = {
          "paper": paper[t], "ours": ed[t]["rate"], "holds": ed[t]["rate"] >= paper[t] - TOLERANCE_POINTS}
  for name, exp in stats.get("experiments", {}).items():
    for key, test in exp.get("tests", {}).items():
      p_paper = PAPER["pvalues"].get(key)
      p = test.get("pvalue")
      if p is None or p_paper is None:
        continue
      want_significant = p_paper < ALPHA
      out[f"ttest {key}"] = {"paper_p": p_paper, "ours_p": p, "paper_significant": want_significant,
                             "ours_significant": p < ALPHA, "holds": (p < ALPHA) == want_significant}
  sensing = stats.get("experiments", {}).get("sensing", {}).get("rates", {})
  none = sensing.get("none", {}).get("all", {}).get("all", {}).get("rate")
  for lab in ("full", "normal", "binary"):
    r = sensing.get(lab, {}).get("all", {}).get("all", {}).get("rate")
    if r is not None and none is not None:
      out[f"{lab} above none"] = {"ours": 100 * r, "none": 100 * none, "holds": r > none}
  return out


def keep_artifacts(run: Path, dest: Path) -> None:
  """The run's small artifacts into ``dest`` (tables gzipped; no checkpoints)."""
  dest.mkdir(parents=True, exist_ok=True)
  for name in ("config.json", "stats.json", "report.md", "DONE"):
    if (run / name).is_file():
      shutil.copy2(run / name, dest / name)
  for name in ("test_results.csv", "train_episodes.csv"):
    if (run / name).is_file():
      with open(run / name, "rb") as src, gzip.open(dest / f"{name}.gz", "wb") as dst:
        shutil.copyfileobj(src, dst)
  if (run / "figures").is_dir():
    shutil.copytree(run / "figures", dest / "figures", dirs_exist_ok=True)


def table(result: dict) -> str:
  from mjx_grasp.stats import PAPER

  lines = [f"{'set':<10} {'config':<10} " + " ".join(f"{t:>14}" for t in TYPES)]
  for name, s in result["sets"].items():
    for cfg, per in s.get("hold_success", {}).items():
      cells = [f"{per[t]['rate']:6.1f} +- {per[t]['se'] or 0:4.1f}" if t in per else "" for t in TYPES]
      lines.append(f"{name:<10} {cfg:<10} " + " ".join(f"{c:>14}" for c in cells))
  paper = PAPER["hold_success"]["eps_delta"]
  lines.append(f"{'paper':<10} {'eps_delta':<10} " + " ".join(f"{paper[t]:>14}" for t in TYPES))
  for name, s in result["sets"].items():
    lines.append(f"{name}: wall {s['wall_s']:.0f} s; claims held: "
                 f"{sum(c['holds'] for c in s.get('claims', {}).values())}/{len(s.get('claims', {}))}")
    for key, c in s.get("claims", {}).items():
      if not c["holds"]:
        lines.append(f"  not held: {key}: {c}")
  return "\n".join(lines)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True, help="results directory (JSON, logs, small artifacts)")
  p.add_argument("--runs", default="/tmp/mjx_grasp_protocol", help="where the run directories go (checkpoints)")
  p.add_argument("--seeds", type=int, default=40)
  p.add_argument("--cases", default="authors,generated",
                 help="comma-separated test sets; the first trains, the others test its models")
  p.add_argument("--sweep-args", default="", help="further options of mjx_grasp.sweep (for every set)")
  args = p.parse_args(argv)
  out, runs = Path(args.out), Path(args.runs)
  sets = [s for s in args.cases.split(",") if s]
  result: dict[str, Any] = {"info": light_info(), "seeds": args.seeds, "sweep_args": args.sweep_args, "sets": {}}
  write_json(out, "full_protocol.json", result)
  base = [sys.executable, "-m", "mjx_grasp.sweep", "--seeds", str(args.seeds), "--no-render",
          *shlex.split(args.sweep_args)]
  first = runs / sets[0]
  code = 0
  for i, name in enumerate(sets):
    run = runs / name
    cmd = [*base, "--cases", name, "--out", str(run), "--force"]
    if i:
      cmd += ["--models-from", str(first)]
    code, wall = run_logged(cmd, out / name / "sweep.log")
    entry: dict[str, Any] = {"command": cmd, "exit_code": code, "wall_s": wall,
                             "trained": i == 0, "models_from": None if i == 0 else str(first)}
    if code == 0:
      stats = json.loads((run / "stats.json").read_text())
      entry["hold_success"] = success_rows(stats)
      entry["claims"] = claims(stats, entry["hold_success"])
      entry["tests"] = {n: e.get("tests", {}) for n, e in stats.get("experiments", {}).items()}
      entry["differences"] = {n: e.get("differences", {}) for n, e in stats.get("experiments", {}).items()}
      entry["end_reasons"] = stats.get("end_reasons")
      keep_artifacts(run, out / name)
    result["sets"][name] = entry
    write_json(out, "full_protocol.json", result)
    if code != 0:
      break
  print(table(result), flush=True)
  return code


if __name__ == "__main__":
  sys.exit(main())
