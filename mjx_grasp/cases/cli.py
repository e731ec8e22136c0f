"""The command line of :mod:`mjx_grasp.cases`::

  python -m mjx_grasp.cases --out FILE [--seed N]   # write a generated test set
  python -m mjx_grasp.cases --check FILE            # validate a test-case file
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from mjx_grasp.cases.loading import load_test_cases
from mjx_grasp.cases.test_sets import CaseFileError, CaseFileFormatError, TestSet, generate_test_set
from mjx_grasp.types import OBJECT_TYPES

#: The description of ``--help``: the first line of the package's docstring.
DESCRIPTION = "Grasp cases: the training sampler and the 240-case test set (SPEC §6, OI §3.3-3.4, §1.9)."


def _summary(test_set: TestSet) -> str:
  counts = {t: int(np.sum(test_set.object_type == t)) for t in OBJECT_TYPES}
  cases = len(np.unique(test_set.wrist_case))
  return (f"{len(test_set)} cases ({', '.join(f'{n} {t}' for t, n in counts.items())}; "
          f"{cases} wrist-error cases)")


def check_output_path(path: str | os.PathLike) -> str | None:
  """Why ``path`` cannot be written as an output file, or None.

  Checked before any work: the path must not be an existing directory, and its parent must exist, be a directory
  and be writable (an existing file must be writable too).
  """
  path = Path(path)
  parent = path.parent
  if path.is_dir():
    return "is a directory; give a file name"
  if not parent.exists():
    return f"directory {str(parent)!r} does not exist"
  if not parent.is_dir():
    return f"{str(parent)!r} is not a directory"
  if not os.access(parent, os.W_OK | os.X_OK):
    return f"directory {str(parent)!r} is not writable"
  if path.exists() and not os.access(path, os.W_OK):
    return "file exists and is not writable"
  return None


def main(argv: Sequence[str] | None = None) -> int:
  """``python -m mjx_grasp.cases --out FILE [--seed N]`` or ``--check FILE``; returns the exit status.

  Exit status: 0 when done or the file passes; 1 when ``--check``'s file is a test-case CSV with a bad row; 2 on a
  bad argument (``--out`` that cannot be written, ``--check`` of a file that is no readable test-case CSV).
  """
  parser = argparse.ArgumentParser(prog="python -m mjx_grasp.cases", description=DESCRIPTION)
  action = parser.add_mutually_exclusive_group(required=True)
  action.add_argument("--out", type=Path, help="write a generated test set to this CSV file")
  action.add_argument("--check", type=Path, help="validate this test-case CSV file")
  parser.add_argument("--seed", type=int, default=2022, help="seed of the generated set (default 2022)")
  args = parser.parse_args(argv)
  if args.out is not None:
    problem = check_output_path(args.out)
    if problem is not None:
      print(f"error: --out {args.out}: {problem}", file=sys.stderr)
      return 2
    test_set = generate_test_set(seed=args.seed)
    try:
      test_set.save_csv(args.out)
    except OSError as e:
      print(f"error: --out {args.out}: cannot write ({e.strerror or e})", file=sys.stderr)
      return 2
    print(f"wrote {_summary(test_set)}, seed {args.seed}, to {args.out}")
    return 0
  try:
    test_set = load_test_cases(args.check)
  except CaseFileFormatError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  except CaseFileError as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  print(f"{args.check}: OK, {_summary(test_set)}")
  return 0
