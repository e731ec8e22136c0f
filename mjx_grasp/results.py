"""Run directory of a sweep: layout, recorded settings and versions, long-format CSV tables and checkpoint slots.

Layout of a run directory ``DIR``::

  DIR/config.json                      the run's settings (configurations, seeds, cases, command), versions, git
  DIR/checkpoints/<group>/chunk_XXXX/  orbax train-state checkpoints of one model group (the latest two are kept)
  DIR/episodes/<group>_chunk_XXXX.csv  training episodes that ended in chunk XXXX of a group
  DIR/test/<group>.csv                 test results of a group; its presence means the group is finished
  DIR/train_episodes.csv               all training episodes (one row per finished episode)
  DIR/test_results.csv                 all test results (one row per configuration x seed x test case)
  DIR/figures/*.png                    training curves and test success by wrist-error case (plots.make_figures)
  DIR/stats.json                       success tables and the paper's paired t-tests (stats.summarize)
  DIR/report.md                        the run beside the paper's numbers
  DIR/DONE                             written last; a run with it is finished

A *group* is a set of configurations that share every static setting (the reward and sensing frameworks are
per-model data) and train as one model-batched program; its name is the ``+``-joined names of its configurations.

Only the standard library and numpy (and, for device names, jax) are used here, so a run directory can be inspected
without MuJoCo. Every table is written to a temporary file and renamed into place, so an interrupted write never leaves a
half file that a resume would read.
"""

from __future__ import annotations

import csv
import datetime
import importlib.metadata
import json
import os
import platform
import re
import shutil
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

CONFIG_JSON = "config.json"
TRAIN_EPISODES_CSV = "train_episodes.csv"
TEST_RESULTS_CSV = "test_results.csv"
FIGURES_DIR = "figures"
STATS_JSON = "stats.json"
REPORT_MD = "report.md"
DONE_MARKER = "DONE"
CHECKPOINTS_DIR = "checkpoints"
EPISODES_DIR = "episodes"
TEST_DIR = "test"

#: Checkpoints kept per group: the newest and the one before it (in case the newest is damaged on disk).
KEEP_CHECKPOINTS = 2

#: Keys of config.json that describe where and when a run ran, not what it computes; a resume may differ in them
#: (``devices``: a model's results do not depend on the number of devices it was spread over).
VOLATILE_KEYS = frozenset({"versions", "git", "created", "command", "resumed", "devices"})

_CHUNK_RE = re.compile(r"^chunk_(\d{4,})$")

#: Distributions whose versions are recorded.
_PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "orbax-checkpoint", "numpy", "scipy")


class RunMismatchError(ValueError):
  """A run directory holds a different run than the one asked for."""


class RunExistsError(RuntimeError):
  """A run directory already holds a run (finished or not) and neither resume nor overwrite was asked for."""


class NotARunError(ValueError):
  """The path asked for as a run directory cannot hold a run: a file, a non-empty directory without a run of this
  format (nothing there is touched), or, for a resume, a directory without a run."""


# ----------------------------------------------------------------------------------------------------------------
# Versions and git revision.


def versions() -> dict[str, Any]:
  """Versions of Python, the numerical packages and the accelerator of this process.

  Returns:
    ``{"python": "3.11.x", "jax": ..., ..., "platform": ..., "device_kind": ..., "device_count": n}``; a package
    that is not installed reads ``None``.
  """
  out: dict[str, Any] = {"python": platform.python_version(), "platform": platform.platform()}
  for name in _PACKAGES:
    try:
      out[name] = importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
      out[name] = None
  try:
    import jax  # the device is part of what produced the numbers

    devices = jax.devices()
    out["backend"] = jax.default_backend()
    out["device_kind"] = devices[0].device_kind if devices else None
    out["device_count"] = len(devices)
  except Exception as e:  # a broken accelerator setup must not stop the record of everything else
    out["backend"] = f"unavailable ({type(e).__name__})"
  return out


def git_revision(path: str | os.PathLike | None = None) -> dict[str, Any]:
  """Git commit of the source tree (default: the one this package is in) and whether it has local changes.

  Returns:
    ``{"revision": sha or None, "dirty": bool or None}``; both None when git or the repository is absent (e.g. an
    installed wheel).
  """
  where = Path(path) if path is not None else Path(__file__).resolve().parent
  try:
    rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=10)
    if rev.returncode != 0:
      return {"revision": None, "dirty": None}
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=where,
                            capture_output=True, text=True, timeout=10)
    dirty = bool(status.stdout.strip()) if status.returncode == 0 else None
    return {"revision": rev.stdout.strip(), "dirty": dirty}
  except (OSError, subprocess.SubprocessError):
    return {"revision": None, "dirty": None}


def now() -> str:
  """Current UTC time, ISO 8601 to the second."""
  return datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()


# ----------------------------------------------------------------------------------------------------------------
# Tables.


def format_value(v: Any) -> str:
  """CSV text of one cell: bools as 0/1 (as the stats module reads them), floats with full precision.

  numpy scalars are written as the Python value they hold (``np.float32(0.1)`` as ``0.10000000149011612``, the
  float64 it reads back as).
  """
  if isinstance(v, np.generic):
    v = v.item()
  if isinstance(v, bool):
    return "1" if v else "0"
  if isinstance(v, float):
    return repr(v)
  return str(v)


def _atomic_target(path: Path) -> Path:
  path.parent.mkdir(parents=True, exist_ok=True)
  return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def write_csv(path: str | os.PathLike, rows: Iterable[Mapping[str, Any]], columns: Sequence[str]) -> int:
  """Write rows as CSV with the given column order (missing cells empty), atomically.

  Args:
    path: file to write (parent directories are created).
    rows: one mapping per row; keys outside ``columns`` raise.
    columns: header.

  Returns:
    The number of rows written.

  Raises:
    ValueError: a row has a key that is not a column (a schema slip would otherwise drop data silently).
  """
  path = Path(path)
  tmp = _atomic_target(path)
  n = 0
  allowed = set(columns)
  with open(tmp, "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(columns)
    for row in rows:
      extra = set(row) - allowed
      if extra:
        raise ValueError(f"{path.name}: row has columns {sorted(extra)} that are not in the header {list(columns)}")
      w.writerow([format_value(row[c]) if c in row else "" for c in columns])
      n += 1
  os.replace(tmp, path)
  return n


def write_columns(path: str | os.PathLike, columns: Mapping[str, Sequence[Any]], order: Sequence[str]) -> int:
  """Write a columnar table (``{name: values}``, equal lengths) as CSV in the column order ``order``."""
  missing = [c for c in order if c not in columns]
  if missing:
    raise ValueError(f"{Path(path).name}: missing columns {missing}")
  lengths = {len(columns[c]) for c in order}
  if len(lengths) > 1:
    raise ValueError(f"{Path(path).name}: columns differ in length {sorted(lengths)}")
  n = lengths.pop() if lengths else 0
  return write_csv(path, ({c: columns[c][i] for c in order} for i in range(n)), order)


def read_csv(path: str | os.PathLike) -> tuple[list[str], list[dict[str, str]]]:
  """Read a CSV written by :func:`write_csv`: ``(header, rows as {column: text})``."""
  with open(path, newline="") as f:
    reader = csv.reader(f)
    header = next(reader, None)
    if header is None:
      raise ValueError(f"{path}: empty file, expected a header row")
    rows = [dict(zip(header, r)) for r in reader]
  return header, rows


def concat_csv(out: str | os.PathLike, parts: Sequence[str | os.PathLike], columns: Sequence[str]) -> int:
  """Concatenate CSV files of the same header ``columns`` into ``out``; returns the number of rows.

  The parts' rows are copied as text (a protocol's 345,000 training episodes in 0.13 s on a 2-core CPU, against 3.8 s
  to parse and rewrite them: benchmarks/analysis.py); a part with a quoted field, which could hold a line break, is
  parsed instead.

  Raises:
    ValueError: a part has a different header.
  """
  path = Path(out)
  tmp = _atomic_target(path)
  n = 0
  try:
    with open(tmp, "w", newline="") as f:
      w = csv.writer(f)
      w.writerow(columns)
      for p in parts:
        with open(p, newline="") as g:
          header = next(csv.reader([g.readline()]), None)
          if header is None or list(header) != list(columns):
            raise ValueError(f"{p}: header {header} differs from the expected {list(columns)}")
          body = g.read()
        if '"' in body:
          rows = list(csv.reader(body.splitlines(keepends=True)))
          w.writerows(rows)
          n += len(rows)
        elif body:
          if not body.endswith("\n"):
            body += "\r\n"
          f.write(body)
          n += body.count("\n")
  except BaseException:
    tmp.unlink(missing_ok=True)
    raise
  os.replace(tmp, path)
  return n


def write_json(path: str | os.PathLike, data: Any) -> None:
  """Write strict JSON (no NaN), atomically."""
  path = Path(path)
  tmp = _atomic_target(path)
  with open(tmp, "w") as f:
    json.dump(data, f, indent=2, allow_nan=False)
    f.write("\n")
  os.replace(tmp, path)


# ----------------------------------------------------------------------------------------------------------------
# Run directory.


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
  """Nested mappings (and lists of them) as ``{dotted.key: leaf}``."""
  if isinstance(d, Mapping):
    out: dict[str, Any] = {}
    for k, v in d.items():
      out.update(_flatten(v, f"{prefix}{k}."))
    return out
  return {prefix[:-1]: d}


def differing_fields(stored: Mapping[str, Any], wanted: Mapping[str, Any],
                     ignore: Iterable[str] = VOLATILE_KEYS) -> list[tuple[str, Any, Any]]:
  """Dotted keys whose values differ between two run settings, as ``(key, stored, wanted)``.

  Top-level keys in ``ignore`` are skipped; a key present on one side only counts as differing (reading
  ``<absent>`` on the other).
  """
  ignore = set(ignore)
  a = _flatten({k: v for k, v in stored.items() if k not in ignore})
  b = _flatten({k: v for k, v in json.loads(json.dumps(wanted)).items() if k not in ignore})
  out = []
  for k in sorted(set(a) | set(b)):
    va, vb = a.get(k, "<absent>"), b.get(k, "<absent>")
    if va != vb:
      out.append((k, va, vb))
  return out


def describe_differences(diffs: Sequence[tuple[str, Any, Any]], shown: int = 8) -> str:
  """``differing_fields``'s result in one phrase: the count, then the first ``shown`` fields with both values."""
  text = "; ".join(f"{k}: stored {a!r}, asked {b!r}" for k, a, b in diffs[:shown])
  more = f" (and {len(diffs) - shown} more)" if len(diffs) > shown else ""
  return f"{len(diffs)} field(s) differ: {text}{more}"


def creation_problem(path: str | os.PathLike) -> str | None:
  """Why the absent directory ``path`` cannot be created (its nearest existing ancestor is a file, or is not
  writable), as "cannot be created: ...", or None."""
  parent = Path(path).absolute().parent
  while not parent.exists() and parent != parent.parent:
    parent = parent.parent
  if not parent.is_dir():
    return f"cannot be created: {parent} is a file, not a directory"
  if not os.access(parent, os.W_OK | os.X_OK):
    return f"cannot be created: {parent} is not writable"
  return None


class RunDir:
  """Paths and bookkeeping of one run directory (see the module docstring for the layout).

  Args:
    path: the run directory (need not exist yet).
  """

  def __init__(self, path: str | os.PathLike):
    self.path = Path(path)

  # -- paths ------------------------------------------------------------------------------------------------------
  @property
  def config_path(self) -> Path:
    return self.path / CONFIG_JSON

  @property
  def train_episodes_path(self) -> Path:
    return self.path / TRAIN_EPISODES_CSV

  @property
  def test_results_path(self) -> Path:
    return self.path / TEST_RESULTS_CSV

  @property
  def figures_dir(self) -> Path:
    return self.path / FIGURES_DIR

  @property
  def stats_path(self) -> Path:
    return self.path / STATS_JSON

  @property
  def report_path(self) -> Path:
    return self.path / REPORT_MD

  @property
  def done_path(self) -> Path:
    return self.path / DONE_MARKER

  def checkpoint_dir(self, group: str) -> Path:
    return self.path / CHECKPOINTS_DIR / group

  def checkpoint_path(self, group: str, chunk: int) -> Path:
    """Checkpoint after ``chunk`` chunks of ``group`` (1-based)."""
    return self.checkpoint_dir(group) / f"chunk_{chunk:04d}"

  def episodes_path(self, group: str, chunk: int) -> Path:
    """Training episodes that ended in chunk ``chunk`` (1-based) of ``group``."""
    return self.path / EPISODES_DIR / f"{group}_chunk_{chunk:04d}.csv"

  def group_test_path(self, group: str) -> Path:
    """Test results of ``group``; written once the group is trained and evaluated."""
    return self.path / TEST_DIR / f"{group}.csv"

  # -- state ------------------------------------------------------------------------------------------------------
  def exists(self) -> bool:
    """Whether a run was started here (its config.json exists)."""
    return self.config_path.is_file()

  def is_finished(self) -> bool:
    """Whether the run completed (every artifact written; the DONE marker exists)."""
    return self.done_path.is_file()

  def is_empty(self) -> bool:
    """Whether the directory is absent or holds no files at all."""
    return not self.path.exists() or not any(self.path.iterdir())

  def not_a_run(self, fmt: str) -> str | None:
    """Why this path cannot be a run directory of format ``fmt`` (config.json's ``format``), or None when it can:
    it is absent, an empty directory (leftover temporary files of an interrupted write aside) or holds a run of
    that format. A file, or a directory holding anything else, is never a run this layout may write into."""
    if not self.path.exists():
      problem = creation_problem(self.path)
      return None if problem is None else f"{self.path} {problem}"
    if not self.path.is_dir():
      return f"{self.path} is a file, not a run directory"
    if self.config_path.exists():
      try:
        stored = self.read_config()
      except (OSError, ValueError) as e:
        return f"{self.path} holds a {CONFIG_JSON} that is not a run's ({type(e).__name__}: {e})"
      found = stored.get("format") if isinstance(stored, dict) else None
      if found != fmt:
        return f"{self.path} holds a {CONFIG_JSON} of format {found!r}, not a run of format {fmt!r}"
      return None
    others = sorted(p.name for p in self.path.iterdir() if not _is_temporary(p.name))
    if others:
      shown = ", ".join(others[:3]) + (f" (and {len(others) - 3} more)" if len(others) > 3 else "")
      return f"{self.path} is a non-empty directory that holds no run (no {CONFIG_JSON}; it holds {shown})"
    return None

  def checkpoint_counts(self) -> dict[str, int]:
    """Complete checkpoints of each group that has any, ``{group: count}``."""
    d = self.path / CHECKPOINTS_DIR
    if not d.is_dir():
      return {}
    counts = {p.name: len(self.checkpoints(p.name)) for p in sorted(d.iterdir()) if p.is_dir()}
    return {g: n for g, n in counts.items() if n}

  def discard_unstarted(self, remove_dir: bool = False) -> bool:
    """Delete a run that has no checkpoint yet (nothing a resume could continue), so that the same directory takes a
    new run; with ``remove_dir`` also the directory, if nothing else is left in it. Returns whether it was deleted
    (False: a checkpoint exists, and nothing is touched)."""
    if self.checkpoint_counts() or not self.path.is_dir():
      return False
    self.clear()
    for p in self.path.iterdir():
      if _is_temporary(p.name) and p.is_file():
        p.unlink()
    if remove_dir and not any(self.path.iterdir()):
      self.path.rmdir()
    return True

  def mark_finished(self, info: Mapping[str, Any] | None = None) -> None:
    """Write the DONE marker (JSON: finish time and ``info``)."""
    write_json(self.done_path, {"finished": now(), **(info or {})})

  def clear(self) -> None:
    """Delete everything this layout writes (for an overwrite); other files in the directory are left alone."""
    for name in (CONFIG_JSON, TRAIN_EPISODES_CSV, TEST_RESULTS_CSV, STATS_JSON, REPORT_MD, DONE_MARKER):
      p = self.path / name
      if p.is_file():
        p.unlink()
    for name in (CHECKPOINTS_DIR, EPISODES_DIR, TEST_DIR, FIGURES_DIR):
      p = self.path / name
      if p.is_dir():
        shutil.rmtree(p)

  # -- settings ---------------------------------------------------------------------------------------------------
  def write_config(self, run_config: Mapping[str, Any]) -> None:
    """Write config.json (the run's settings; see :func:`mjx_grasp.sweep.run_config`)."""
    write_json(self.config_path, dict(run_config))

  def read_config(self) -> dict[str, Any]:
    """The stored config.json."""
    with open(self.config_path) as f:
      return json.load(f)

  def check_compatible(self, run_config: Mapping[str, Any], defaults: Mapping[str, Any] | None = None) -> None:
    """Raise unless the stored run computes the same thing as ``run_config`` (versions, times may differ).

    ``defaults`` gives the value of a top-level field that the stored record lacks (one added to the records since
    it was written).

    Raises:
      FileNotFoundError: there is no stored run to compare with.
      RunMismatchError: the settings differ; the message names the differing fields with both values.
    """
    if not self.exists():
      raise FileNotFoundError(f"{self.path} holds no run to resume ({CONFIG_JSON} is missing)")
    diffs = differing_fields({**(defaults or {}), **self.read_config()}, run_config)
    if diffs:
      raise RunMismatchError(
          f"{self.path} holds a different run; {describe_differences(diffs)}. Resume with the "
          f"options of the original run (its command is in {self.config_path}), or use --force to start over.")

  # -- checkpoints ------------------------------------------------------------------------------------------------
  def checkpoints(self, group: str) -> list[tuple[int, Path]]:
    """Complete checkpoints of ``group`` as ``(chunk, path)``, oldest first (temporary directories ignored)."""
    d = self.checkpoint_dir(group)
    if not d.is_dir():
      return []
    out = []
    for p in d.iterdir():
      m = _CHUNK_RE.match(p.name)
      if m and p.is_dir():
        out.append((int(m.group(1)), p))
    return sorted(out)

  def latest_checkpoint(self, group: str) -> tuple[int, Path] | None:
    """The newest checkpoint of ``group`` as ``(chunk, path)``, or None."""
    cps = self.checkpoints(group)
    return cps[-1] if cps else None

  def prune_checkpoints(self, group: str, keep: int = KEEP_CHECKPOINTS) -> None:
    """Delete all but the newest ``keep`` checkpoints of ``group`` (and leftovers of interrupted writes)."""
    cps = self.checkpoints(group)
    for _, p in cps[:-keep] if keep > 0 else cps:
      shutil.rmtree(p, ignore_errors=True)
    d = self.checkpoint_dir(group)
    if d.is_dir():
      for p in d.iterdir():
        if p.name.startswith(".") and (".tmp-" in p.name or ".old-" in p.name):
          shutil.rmtree(p, ignore_errors=True)

  def episode_parts(self, group: str, chunks: int) -> list[Path]:
    """Episode files of chunks 1..``chunks`` of ``group``.

    Raises:
      FileNotFoundError: one is missing (the run directory was damaged).
    """
    parts = [self.episodes_path(group, c) for c in range(1, chunks + 1)]
    missing = [str(p) for p in parts if not p.is_file()]
    if missing:
      raise FileNotFoundError(f"training-episode files missing from {self.path}: {missing[:3]}")
    return parts

  def remove_stale_episode_parts(self, group: str, after_chunk: int) -> None:
    """Delete episode files of chunks beyond ``after_chunk`` (written before an interruption hit the checkpoint)."""
    d = self.path / EPISODES_DIR
    if not d.is_dir():
      return
    pat = re.compile(rf"^{re.escape(group)}_chunk_(\d{{4,}})\.csv$")
    for p in d.iterdir():
      m = pat.match(p.name)
      if m and int(m.group(1)) > after_chunk:
        p.unlink()


def _is_temporary(name: str) -> bool:
  """A temporary file of an atomic write (``.NAME.tmp-PID``, :func:`_atomic_target`) of a top-level file."""
  return name.startswith(".") and ".tmp-" in name


def describe_layout() -> str:
  """The module docstring's layout block (for ``--help``)."""
  doc = sys.modules[__name__].__doc__ or ""
  start = doc.find("DIR/config.json")
  end = doc.find("A *group*")
  return doc[start:end].rstrip() if start >= 0 and end > start else ""
