"""Multi-device scaling of the sweep: the same sweep on 1 device and on all visible devices, one after the other.

    python -m benchmarks.scaling --out DIR                                   # the full protocol (--seeds 40)
    python -m benchmarks.scaling --out DIR --sweep-args "--seeds 8 --steps 2000 --test-cases 24"   # a slice
    python -m benchmarks.scaling --out DIR --devices 1,2,4,8

Each device count runs ``python -m mjx_grasp.sweep <sweep args> --devices N --force --out DIR/devices_N`` in its
own process (a fresh process holds no compiled program and no device memory of the previous one), with the
persistent compile cache off so that every run compiles its programs itself. Reported per run:

  - wall: the whole sweep process (start-up, compilation, training, testing, tables, statistics, figures, report);
  - train rate: policy steps per second of all models, from the run's DONE record (chunks after the first of each
    group, so compilation excluded), summed over groups as the total steps over the total time;
  - scaling efficiency of both: ``T_1 / (N * T_N)`` for wall time, ``rate_N / (N * rate_1)`` for the rate.

The per-seed results of the runs are equal to float rounding (``tests/test_sharding.py``), so the runs do the same
work. Results: ``DIR/scaling.json`` and one line per run on stdout. This parent process never initializes jax, so
the sweep processes have every device to themselves.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def run_one(out: Path, sweep_args: list[str], devices: str, timeout: float) -> dict[str, Any]:
  """One sweep process on ``devices`` devices ("all": every visible one); its wall time and DONE record."""
  run_dir = out / f"devices_{devices}"
  cmd = [sys.executable, "-m", "mjx_grasp.sweep", *sweep_args, "--force", "--quiet", "--compile-cache", "off",
         "--out", str(run_dir)]
  if devices != "all":
    cmd += ["--devices", devices]
  t0 = time.perf_counter()
  proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
  wall = time.perf_counter() - t0
  result: dict[str, Any] = {"devices_asked": devices, "command": cmd, "returncode": proc.returncode,
                            "wall_s": wall}
  if proc.returncode != 0:
    result["stderr_tail"] = proc.stderr[-4000:]
    return result
  done = json.loads((run_dir / "DONE").read_text())
  config = json.loads((run_dir / "config.json").read_text())
  groups = done["groups"]
  steps = sum(g.get("env_steps", 0) for g in groups.values())
  rates = [g.get("env_steps_per_s") for g in groups.values()]
  # Total steps over the total steady-state time of the groups (each group's rate weighted by its steps).
  steady_time = sum(g["env_steps"] / r for g, r in zip(groups.values(), rates) if r)
  result.update({
      "devices": done["devices"]["count"], "device_kind": done["devices"]["device_kind"],
      "platform": done["devices"]["platform"], "env_steps": steps,
      "train_steps_per_s": steps / steady_time if steady_time > 0 and all(rates) else None,
      "train_seconds": sum(g.get("train_seconds_this_process", 0.0) for g in groups.values()),
      "models": {name: {"models": config["groups"][name]["num_models"], "on_devices": g.get("models_on_devices")}
                 for name, g in groups.items()},
      "versions": {k: config["versions"].get(k) for k in ("jax", "jaxlib", "mujoco", "python")},
  })
  return result


def efficiencies(runs: list[dict[str, Any]]) -> None:
  """Add speedups and scaling efficiencies relative to the 1-device run (in place)."""
  base = next((r for r in runs if r.get("devices") == 1), None)
  if base is None:
    return
  for r in runs:
    n = r.get("devices")
    if not n:
      continue
    r["wall_speedup"] = base["wall_s"] / r["wall_s"]
    r["wall_efficiency"] = r["wall_speedup"] / n
    if base.get("train_steps_per_s") and r.get("train_steps_per_s"):
      r["train_speedup"] = r["train_steps_per_s"] / base["train_steps_per_s"]
      r["train_efficiency"] = r["train_speedup"] / n


def main(argv: list[str] | None = None) -> int:
  p = argparse.ArgumentParser(prog="python -m benchmarks.scaling", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True, metavar="DIR", help="where the runs and scaling.json go")
  p.add_argument("--sweep-args", default="--seeds 40", metavar="ARGS",
                 help="options of every sweep, one string (default: '--seeds 40', the full protocol)")
  p.add_argument("--devices", default="1,all", metavar="N,M,...",
                 help="device counts to run, in order; 'all' = every visible device (default: 1,all)")
  p.add_argument("--timeout", type=float, default=24 * 3600.0, metavar="S", help="limit per sweep process")
  args = p.parse_args(argv)
  out = Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  sweep_args = shlex.split(args.sweep_args)
  runs = []
  for devices in [d.strip() for d in args.devices.split(",") if d.strip()]:
    r = run_one(out, sweep_args, devices, args.timeout)
    runs.append(r)
    if r["returncode"] != 0:
      print(f"devices {devices}: sweep failed (exit {r['returncode']}):\n{r.get('stderr_tail', '')}", file=sys.stderr)
      continue
    rate = r["train_steps_per_s"]
    print(f"devices {r['devices']} ({r['device_kind']}): wall {r['wall_s']:.1f} s, train "
          f"{f'{rate:,.0f}' if rate else '?'} policy steps/s", flush=True)
  efficiencies(runs)
  for r in runs:
    if "wall_efficiency" in r and r["devices"] != 1:
      line = f"devices {r['devices']}: wall speedup {r['wall_speedup']:.2f}x, efficiency {r['wall_efficiency']:.1%}"
      if "train_efficiency" in r:
        line += f"; train speedup {r['train_speedup']:.2f}x, efficiency {r['train_efficiency']:.1%}"
      print(line)
  payload = {"date": datetime.date.today().isoformat(), "sweep_args": sweep_args, "cpu_count": os.cpu_count(),
             "runs": runs}
  try:
    payload["nvidia_smi"] = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"],
                                           capture_output=True, text=True, timeout=20).stdout.strip()
  except (OSError, subprocess.SubprocessError):
    pass
  (out / "scaling.json").write_text(json.dumps(payload, indent=2))
  print(f"wrote {out / 'scaling.json'}")
  return 0 if all(r["returncode"] == 0 for r in runs) else 1


if __name__ == "__main__":
  sys.exit(main())
