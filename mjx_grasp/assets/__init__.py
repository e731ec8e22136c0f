"""Package data: the scene MJCF, the measured implementation table and the authors' 240 test cases.

``paper_test_cases.csv`` holds the 240 test cases of Koenig et al. (IROS 2022), as released in the authors' public
repository ``axkoenig/grasp_refinement`` (commit 12f7aa7, ``agent/src/controller/test_cases/test_cases.csv``), in that
file's schema; the paper's test results were measured on them.
"""

import importlib.resources
from pathlib import Path

PAPER_TEST_CASES = "paper_test_cases.csv"


def paper_test_cases_path() -> Path:
  """Path of the packaged copy of the authors' 240 test cases."""
  return Path(str(importlib.resources.files(__name__).joinpath(PAPER_TEST_CASES)))
