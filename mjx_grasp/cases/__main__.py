"""``python -m mjx_grasp.cases``: see :mod:`mjx_grasp.cases.cli`."""

import sys

from mjx_grasp.cases.cli import main

sys.exit(main())
