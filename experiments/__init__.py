"""The paper's experiments as data (``paper.toml``), installed as the package ``mjx_grasp.experiments``; read by
:mod:`mjx_grasp.specs`."""
