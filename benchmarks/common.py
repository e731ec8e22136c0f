"""Shared helpers for the benchmark scripts: device/version info, timing, JSON output."""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import jax


def device_info() -> dict:
  import mujoco

  dev = jax.devices()[0]
  info = {"platform": dev.platform, "device": getattr(dev, "device_kind", str(dev)), "num_devices": jax.device_count(),
          "jax": jax.__version__, "mujoco": mujoco.__version__, "python": platform.python_version(),
          "cpu_count": os.cpu_count(), "date": datetime.date.today().isoformat()}
  try:
    info["nvidia_smi"] = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"],
                                        capture_output=True, text=True, timeout=20).stdout.strip()
  except (OSError, subprocess.SubprocessError):
    pass
  return info


def choice_list(flag: str, text: str, allowed) -> list[str]:
  """The comma-separated entries of option ``flag`` (``text``), each checked against ``allowed``."""
  items = [x.strip() for x in text.split(",") if x.strip()]
  for x in items:
    if x not in allowed:
      raise SystemExit(f"{flag}: {x!r} is not one of {tuple(allowed)}")
  return items


def timed(fn, *args, repeats: int = 3):
  """(first-call seconds incl. compile, best of ``repeats`` later calls, last output)."""
  t0 = time.perf_counter()
  out = jax.block_until_ready(fn(*args))
  first = time.perf_counter() - t0
  best = float("inf")
  for _ in range(repeats):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    best = min(best, time.perf_counter() - t0)
  return first, best, out


def write_json(out_dir: str | Path, name: str, payload: dict) -> Path:
  out = Path(out_dir)
  out.mkdir(parents=True, exist_ok=True)
  path = out / name
  path.write_text(json.dumps(payload, indent=2, default=float))
  return path
