"""``python -m mjx_grasp.render``: the command line of :mod:`mjx_grasp.render.cli`."""

from __future__ import annotations

import sys

from mjx_grasp.render.cli import main

if __name__ == "__main__":
  sys.exit(main())
