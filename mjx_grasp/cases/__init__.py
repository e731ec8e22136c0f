"""Grasp cases: the training sampler and the 240-case test set (SPEC §6, OI §3.3-3.4, §1.9).

A case is an object (type, size, mass) and a wrist error (x, y, z, roll, pitch, yaw) applied in the TCP frame.

* Training (OI §3.3): :func:`sample_training_case` draws one case from a key; pure JAX, fixed shapes, so the rollout
  can ``vmap`` it over envs and call it inside ``jit``.
* Knock-over regeneration (OI §3.1 step 7): :func:`sample_wrist_error_with_norms` draws a wrist error with given
  translation and rotation L2 norms, as the original ``get_vector_with_length`` does; pure JAX.
* Test (OI §3.4): :func:`generate_test_set` builds 30 objects x cases A..H with numpy and a fixed seed;
  :func:`load_test_cases` reads the authors' CSV schema and validates it; :class:`TestSet` converts to a batched
  :class:`~mjx_grasp.types.GraspCase`.

The package in pieces, each importing only those before it: ``ranges`` (CaseRanges, the case norms, the
vertical-clearance geometry), ``sampling`` (the jax sampler and wrist-error draw), ``test_sets`` (TestSet, its
generation and validation, the CSV columns), ``loading`` (reading test-case files, named test sets) and ``cli``.
The names below are re-exported here.

CSV schema (one row per case; angles in radians; lengths in metres; mass in kg)::

  object_type,trans_l2_error,rot_l2_error,wrist_x,wrist_y,wrist_z,wrist_roll,wrist_pitch,wrist_yaw,
  dimension_1,dimension_2,dimension_3,mass,inertia_scaling_factor

``dimension_1..3`` are sphere (r, 0, 0), cylinder (r, length, 0) or box (x, y, z); unused dimensions are 0.

CLI::

  python -m mjx_grasp.cases --out FILE [--seed N]   # write a generated test set
  python -m mjx_grasp.cases --check FILE            # validate a test-case file
"""

from __future__ import annotations

from mjx_grasp.names import CASE_SETS
from mjx_grasp.cases.ranges import (CASE_ROT_NORMS, CASE_TRANS_NORMS, DEFAULT_RANGES, HEIGHT_COEF, CaseRanges,
                                    clearance_ok, max_wrist_y, object_height)
from mjx_grasp.cases.sampling import (NORM_CANDIDATES, TRAIN_CANDIDATES, sample_training_case,
                                      sample_wrist_error_with_norms)
from mjx_grasp.cases.test_sets import (CSV_COLUMNS, INERTIA_SCALING_FACTOR, NORM_TOL, OBJECTS_PER_TYPE, RANGE_TOL,
                                       TEST_SET_TYPE_ORDER, CaseFileError, CaseFileFormatError, TestSet,
                                       generate_test_set, validate, validate_case)
from mjx_grasp.cases.loading import load_test_cases, load_test_set, test_set_path
from mjx_grasp.cases.cli import check_output_path, main

__all__ = [
    "CASE_ROT_NORMS",
    "CASE_SETS",
    "CASE_TRANS_NORMS",
    "CSV_COLUMNS",
    "CaseFileError",
    "CaseFileFormatError",
    "CaseRanges",
    "DEFAULT_RANGES",
    "HEIGHT_COEF",
    "INERTIA_SCALING_FACTOR",
    "NORM_CANDIDATES",
    "NORM_TOL",
    "OBJECTS_PER_TYPE",
    "RANGE_TOL",
    "TEST_SET_TYPE_ORDER",
    "TRAIN_CANDIDATES",
    "TestSet",
    "check_output_path",
    "clearance_ok",
    "generate_test_set",
    "load_test_cases",
    "load_test_set",
    "main",
    "max_wrist_y",
    "object_height",
    "sample_training_case",
    "sample_wrist_error_with_norms",
    "test_set_path",
    "validate",
    "validate_case",
]
