"""Statistics of a sweep: success tables, paired t-tests and smoothed training curves (numpy/scipy only).

Every function here works on a *table*: a ``dict[str, np.ndarray]`` of equally long columns, as read by
:func:`load_table` from the long-format CSV files the sweep writes. Names (configurations, object types, wrist
cases) are taken from the data as plain strings, so arbitrary configuration names work; an *experiment* is a
mapping ``label -> config name`` (e.g. ``{"full": "eps_delta", "normal": "normal", ...}``).

Conventions:
  * Success rates are fractions in [0, 1]; differences between rates are fractions too (the report prints
    percentage points). :data:`PAPER` holds the paper's numbers in percent, as printed in the paper.
  * Rows flagged ``nonfinite`` (the physics state blew up) or ``invalid`` (the object was knocked over on every
    retry) are never scored: they are excluded from success rates
    and t-tests and counted separately.
  * A rate's ``se`` is the standard error across seeds of the per-seed rates (the paper's "+-2 standard errors"
    over 40 models); ``se_grasp`` is the binomial standard error over all grasps, which is what the paper's seaborn
    bootstrap error bars approximate (OI §5.4).

The package in pieces, each importing only those before it: ``tables`` (reading, writing and selecting tables),
``rates`` (success rates with their standard errors, failure counts, end reasons), ``paper`` (a study's experiments,
t-tests and point differences, the paper's as module tables; the statistics of an experiment), ``compare`` (two runs
of one protocol compared), ``curves`` (training curves) and ``summary`` (stats.json; :func:`summarize` takes the
study, default the paper's). The names below are re-exported here.

Every module of this package imports only numpy, scipy and the spec reader (no jax), so results can be analysed
without jax or MuJoCo installed.
"""

from mjx_grasp.stats.tables import (ALL, TEST_READ_COLUMNS, TEST_REQUIRED_COLUMNS, TRAIN_READ_COLUMNS,
                                    TRAIN_REQUIRED_COLUMNS, Table, check_columns, configs_of, flag, load_table,
                                    load_test_results, load_train_episodes, num_rows, ordered, read_columns,
                                    save_table, select, unscored)
from mjx_grasp.stats.rates import end_reasons, failure_counts, lookup, rate_row, success_table
from mjx_grasp.stats.paper import (EXPERIMENTS, PAPER, PAPER_DIFFERENCES, PAPER_TESTS, REWARD_EXPERIMENT,
                                   SENSING_EXPERIMENT, experiment_stats, paired_ttest, rate_difference,
                                   study_differences, study_experiments, study_tests)
from mjx_grasp.stats.compare import compare_runs
from mjx_grasp.stats.curves import mean_and_se, moving_average, training_curve, training_curves
from mjx_grasp.stats.summary import summarize, to_jsonable, write_stats_json

__all__ = [
    "ALL",
    "EXPERIMENTS",
    "PAPER",
    "PAPER_DIFFERENCES",
    "PAPER_TESTS",
    "REWARD_EXPERIMENT",
    "SENSING_EXPERIMENT",
    "TEST_READ_COLUMNS",
    "TEST_REQUIRED_COLUMNS",
    "TRAIN_READ_COLUMNS",
    "TRAIN_REQUIRED_COLUMNS",
    "Table",
    "check_columns",
    "compare_runs",
    "configs_of",
    "end_reasons",
    "experiment_stats",
    "failure_counts",
    "flag",
    "load_table",
    "load_test_results",
    "load_train_episodes",
    "lookup",
    "mean_and_se",
    "moving_average",
    "num_rows",
    "ordered",
    "paired_ttest",
    "rate_difference",
    "rate_row",
    "read_columns",
    "save_table",
    "select",
    "study_differences",
    "study_experiments",
    "study_tests",
    "success_table",
    "summarize",
    "to_jsonable",
    "training_curve",
    "training_curves",
    "unscored",
    "write_stats_json",
]
