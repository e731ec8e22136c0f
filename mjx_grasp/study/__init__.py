"""The study behind ``python -m mjx_grasp.sweep``, one module per stage (each imports only those above it):

- ``plan``: what a run computes (the study and its configurations, presets, ``SweepSpec``, groups, test-case
  selection);
- ``programs``: a group's compiled programs and the devices;
- ``progress``: heartbeats, progress lines and the call's ETA;
- ``driver``: one group trained in chunks and tested;
- ``analysis``: statistics, figures and the report;
- ``run``: a sweep from start to end (``run_sweep``).

``mjx_grasp.sweep`` is the command line over them.
"""
