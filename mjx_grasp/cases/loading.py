"""Reading test-case files: :func:`load_test_cases` for a CSV in the authors' schema, :func:`load_test_set` for a
test set named as in :data:`~mjx_grasp.names.CASE_SETS` or given as a path.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from mjx_grasp.cases.ranges import DEFAULT_RANGES, CaseRanges
from mjx_grasp.cases.test_sets import (CSV_COLUMNS, CaseFileError, CaseFileFormatError, TestSet, generate_test_set,
                                       validate)


def load_test_cases(path: str | Path, ranges: CaseRanges = DEFAULT_RANGES) -> TestSet:
  """Read and validate a test-case CSV in the authors' schema (CSV_COLUMNS; extra columns are ignored).

  Args:
    path: CSV file, e.g. the authors' ``paper_test_cases.csv`` or one written by :meth:`TestSet.save_csv`.
    ranges: allowed ranges for the validation.

  Returns:
    TestSet in file order.

  Raises:
    CaseFileError: wrong field count, non-numeric or non-finite value, or any check of :func:`validate`; the message
      names the file, the data row (1-based) and line, and the field.
    CaseFileFormatError: (a CaseFileError) a file that is unreadable, empty, binary, UTF-16, not UTF-8 text, not
      CSV, or lacks a column of the header; the message names the file and the problem.
  """
  source = str(path)
  with io.StringIO(_read_case_text(path, source), newline="") as f:
    reader = csv.reader(f)
    try:
      header = next(reader, None)
    except csv.Error as e:
      raise CaseFileFormatError(f"{source}: line 1 (header): not a CSV file ({e})") from None
    if header is None:
      raise CaseFileFormatError(f"{source}: empty file; expected a header line with columns {', '.join(CSV_COLUMNS)}")
    header = [h.strip() for h in header]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
      if len(missing) == len(CSV_COLUMNS):
        raise CaseFileFormatError(f"{source}: line 1 (header): none of the test-case columns, not a test-case CSV; "
                                  f"required columns: {', '.join(CSV_COLUMNS)}")
      raise CaseFileFormatError(f"{source}: line 1 (header): missing column(s) {', '.join(missing)}; required "
                                f"columns: {', '.join(CSV_COLUMNS)}")
    duplicated = sorted({c for c in CSV_COLUMNS if header.count(c) > 1})
    if duplicated:
      raise CaseFileFormatError(f"{source}: line 1 (header): duplicated column(s) {', '.join(duplicated)}")
    index = {c: header.index(c) for c in CSV_COLUMNS}

    types, numbers, lines = [], [], []
    rows = _csv_rows(reader, source)
    for row in rows:
      if not any(cell.strip() for cell in row):
        continue  # blank lines (e.g. a trailing newline) carry no case
      where = f"{source}: data row {len(types) + 1} (line {reader.line_num})"
      if len(row) != len(header):
        raise CaseFileError(f"{where}: {len(row)} fields, but the header has {len(header)}")
      values = []
      for c in CSV_COLUMNS[1:]:
        text = row[index[c]].strip()
        try:
          value = float(text)
        except ValueError:
          raise CaseFileError(f"{where}: {c} = {text!r} is not a number") from None
        if not math.isfinite(value):
          raise CaseFileError(f"{where}: {c} = {text!r} is not finite")
        values.append(value)
      types.append(row[index["object_type"]].strip())
      numbers.append(values)
      lines.append(reader.line_num)
  if not types:
    raise CaseFileError(f"{source}: no data rows after the header")

  cols = np.array(numbers, dtype=np.float64)
  test_set = TestSet(
      object_type=np.array(types),
      trans_l2_error=cols[:, 0],
      rot_l2_error=cols[:, 1],
      wrist_error=cols[:, 2:8],
      dims=cols[:, 8:11],
      mass=cols[:, 11],
      inertia_scaling_factor=cols[:, 12],
  )
  validate(test_set, ranges, source, lines)
  return test_set


#: Largest test-case file read (the authors' 240 cases take 60 kB).
_MAX_CASE_FILE_BYTES = 64 << 20
#: Byte-order marks of encodings other than UTF-8, longest first (UTF-32 LE starts like UTF-16 LE).
_OTHER_BOMS = ((b"\xff\xfe\x00\x00", "UTF-32"), (b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe", "UTF-16"),
               (b"\xfe\xff", "UTF-16"))


def test_set_path(cases: str | None) -> Path | None:
  """The CSV file of a test set named as in :data:`CASE_SETS` or given as a path; None for the generated set."""
  if cases in (None, "generated"):
    return None
  if cases == "authors":
    from mjx_grasp.assets import paper_test_cases_path

    return paper_test_cases_path()
  return Path(cases)


def load_test_set(cases: str | None) -> TestSet:
  """The test set named as in :data:`CASE_SETS` (None: the generated one) or read from a CSV file.

  Raises:
    ValueError: a malformed case file (:func:`load_test_cases`).
  """
  path = test_set_path(cases)
  return load_test_cases(path) if path else generate_test_set()


def _read_case_text(path: str | Path, source: str) -> str:
  """The text of a test-case file, or CaseFileFormatError naming the file and what keeps it from being CSV text."""
  try:
    with open(path, "rb") as f:
      data = f.read(_MAX_CASE_FILE_BYTES + 1)
  except IsADirectoryError:
    raise CaseFileFormatError(f"{source}: is a directory, not a test-case file") from None
  except OSError as e:
    raise CaseFileFormatError(f"{source}: cannot read test-case file ({e.strerror or e})") from None
  if len(data) > _MAX_CASE_FILE_BYTES:
    raise CaseFileFormatError(f"{source}: larger than {_MAX_CASE_FILE_BYTES >> 20} MiB; not a test-case file")
  if not data.strip():
    raise CaseFileFormatError(f"{source}: empty file; expected a header line with columns {', '.join(CSV_COLUMNS)}")
  for bom, name in _OTHER_BOMS:
    if data.startswith(bom):
      raise CaseFileFormatError(f"{source}: {name}-encoded text; save the test-case file as UTF-8 CSV")
  if b"\x00" in data:
    raise CaseFileFormatError(f"{source}: binary file (it contains NUL bytes; UTF-16 without a byte-order mark "
                              "looks the same); a test-case file is UTF-8 CSV text")
  try:
    return data.decode("utf-8-sig")
  except UnicodeDecodeError as e:
    line = data.count(b"\n", 0, e.start) + 1
    raise CaseFileFormatError(f"{source}: line {line}: not UTF-8 text (byte 0x{data[e.start]:02x} at offset "
                              f"{e.start}); a test-case file is UTF-8 CSV text") from None


def _csv_rows(reader, source: str):
  """The reader's rows; a CSV parse error becomes CaseFileFormatError naming the file and line."""
  while True:
    try:
      row = next(reader)
    except StopIteration:
      return
    except csv.Error as e:
      raise CaseFileFormatError(f"{source}: line {reader.line_num}: not valid CSV ({e})") from None
    yield row
