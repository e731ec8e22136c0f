"""The run's tables: the long-format CSV files of a sweep read into columns, written back, and selected from.

A *table* is a ``dict[str, np.ndarray]`` of equally long columns. Rows flagged ``nonfinite`` (the physics state blew
up) or ``invalid`` (the object was knocked over on every retry) are no policy outcome (:func:`unscored`).
"""

from __future__ import annotations

import csv
import gc
import gzip
import math
import os
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

Table = dict[str, np.ndarray]

#: Columns a test-results table must have (one row per (config, seed, case)).
TEST_REQUIRED_COLUMNS: tuple[str, ...] = (
    "config", "seed", "case_id", "object_type", "wrist_case", "lift_success", "hold_success", "nonfinite")
#: Columns of ``test_results.csv`` that the statistics read; those not required are optional here (the sweep writes
#: more: ``sweep.TEST_KEY_COLUMNS`` and ``evaluate.records``).
TEST_READ_COLUMNS: tuple[str, ...] = (
    "config", "reward", "sensing", "seed", "case_id", "object_type", "wrist_case", "lift_success", "hold_success",
    "episode_length", "nonfinite", "knocked_retries", "final_epsilon_f", "final_epsilon_tau", "final_delta")
#: Columns a training-episodes table must have (one row per finished training episode).
TRAIN_REQUIRED_COLUMNS: tuple[str, ...] = ("config", "seed", "episode", "object_type", "hold_success")
#: Columns of ``train_episodes.csv`` that the statistics read (the sweep writes more: ``sweep.TRAIN_COLUMNS``).
TRAIN_READ_COLUMNS: tuple[str, ...] = (
    "config", "seed", "episode", "env_step", "object_type", "lift_success", "hold_success", "return", "nonfinite")

#: Columns always read as strings, even when every value looks like a number.
_STRING_COLUMNS = frozenset({"config", "reward", "sensing", "object_type", "wrist_case"})

#: Label used for "all object types" / "all wrist cases" in aggregated rows.
ALL = "all"


def _convert_column(name: str, values: Sequence[str]) -> np.ndarray:
  """Parse one CSV column: int64 if every value is an integer, else float64 if numeric, else str."""
  if name in _STRING_COLUMNS:
    return np.asarray(values, dtype=str)
  try:
    return np.asarray([int(v) for v in values], dtype=np.int64)
  except ValueError:
    pass
  try:
    # Empty fields become NaN so a missing final metric does not turn a whole column into strings.
    return np.asarray([float(v) if v.strip() != "" else math.nan for v in values], dtype=np.float64)
  except ValueError:
    return np.asarray(values, dtype=str)


def load_table(path: str | os.PathLike, required: Iterable[str] = ()) -> Table:
  """Read a long-format CSV file into a columnar table.

  Args:
    path: CSV file with a header row (gzip-compressed when the name ends in ``.gz``).
    required: column names that must be present.

  Returns:
    ``{column: (n_rows,) array}``; integer columns are int64, other numeric columns float64, the rest str.

  Raises:
    ValueError: a required column is missing or a row has the wrong number of fields.
  """
  # A protocol's table is millions of small objects without reference cycles; the cyclic collector would scan them
  # again and again as they are made (more than half the time of reading 345,000 training episodes).
  collecting = gc.isenabled()
  gc.disable()
  try:
    table = read_columns(path)
  finally:
    if collecting:
      gc.enable()
  check_columns(table, required, str(path))
  return table


def read_columns(path: str | os.PathLike) -> Table:
  """Read a CSV file into columns as :func:`load_table` does, without its column check and with the cyclic garbage
  collector left as it is."""
  opener = gzip.open if str(path).endswith(".gz") else open
  with opener(path, "rt", newline="") as f:
    reader = csv.reader(f)
    try:
      header = next(reader)
    except StopIteration:
      raise ValueError(f"{path}: empty file, expected a header row") from None
    rows = list(reader)
  header = [h.strip() for h in header]
  for i, row in enumerate(rows):
    if len(row) != len(header):
      raise ValueError(f"{path}: row {i + 2} has {len(row)} fields, header has {len(header)}")
  columns = list(zip(*rows)) if rows else [()] * len(header)
  return {name: _convert_column(name, list(col)) for name, col in zip(header, columns)}


def check_columns(table: Mapping[str, np.ndarray], required: Iterable[str], where: str) -> None:
  """Raise ValueError naming ``where`` if ``table`` lacks a column of ``required``."""
  missing = [c for c in required if c not in table]
  if missing:
    raise ValueError(f"{where}: missing columns {missing}; has {sorted(table)}")


def load_test_results(path: str | os.PathLike) -> Table:
  """Read ``test_results.csv`` (columns :data:`TEST_READ_COLUMNS`; :data:`TEST_REQUIRED_COLUMNS` must be present)."""
  return load_table(path, TEST_REQUIRED_COLUMNS)


def load_train_episodes(path: str | os.PathLike) -> Table:
  """Read ``train_episodes.csv`` (columns :data:`TRAIN_READ_COLUMNS`; :data:`TRAIN_REQUIRED_COLUMNS` must be present)."""
  return load_table(path, TRAIN_REQUIRED_COLUMNS)


def save_table(table: Mapping[str, np.ndarray], path: str | os.PathLike) -> None:
  """Write a columnar table as CSV (column order as in the mapping); floats keep full precision."""
  names = list(table)
  n = num_rows(table)
  with open(path, "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(names)
    cols = [np.asarray(table[c]) for c in names]
    for i in range(n):
      writer.writerow([repr(float(c[i])) if c.dtype.kind == "f" else str(c[i]) for c in cols])


def num_rows(table: Mapping[str, np.ndarray]) -> int:
  """Number of rows; raises ValueError if columns differ in length."""
  lengths = {len(np.asarray(v)) for v in table.values()}
  if len(lengths) > 1:
    raise ValueError(f"columns differ in length: { {k: len(np.asarray(v)) for k, v in table.items()} }")
  return lengths.pop() if lengths else 0


def select(table: Mapping[str, np.ndarray], mask: np.ndarray) -> Table:
  """Rows of ``table`` where the boolean ``mask`` is true."""
  return {k: np.asarray(v)[mask] for k, v in table.items()}


def flag(table: Mapping[str, np.ndarray], name: str) -> np.ndarray:
  """Boolean flag column per row (all false if the column is absent)."""
  if name in table:
    return np.asarray(table[name]).astype(bool)
  return np.zeros(num_rows(table), dtype=bool)


def unscored(table: Mapping[str, np.ndarray]) -> np.ndarray:
  """Rows that are no policy outcome: a non-finite physics state, or ``invalid`` (knocked over on every retry)."""
  return flag(table, "nonfinite") | flag(table, "invalid")


def ordered(values: np.ndarray, order: Sequence[str] | None = None) -> list[str]:
  """Distinct values, in ``order`` where given (absent ones dropped), else sorted (row order must not matter)."""
  present = {str(v) for v in np.unique(values)} if len(values) else set()
  if order is not None:
    return [v for v in order if v in present]
  return sorted(present)


def configs_of(table: Mapping[str, np.ndarray]) -> list[str]:
  """Sorted configuration names present in a table."""
  return ordered(np.asarray(table["config"]))
