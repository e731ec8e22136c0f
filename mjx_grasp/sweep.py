"""The paper's study as one vectorized batch: train every (configuration, seed), test every model, report.

    python -m mjx_grasp.sweep --seeds 40                  # the paper's 7 configurations x 40 seeds, 25,000 steps
    python -m mjx_grasp.sweep --preset smoke              # a CPU-sized run that finishes in minutes
    python -m mjx_grasp.sweep --experiment sensing --seeds 8 --out runs/sensing8
    python -m mjx_grasp.sweep --experiment my_study.toml:grip   # an experiment of your own spec file
    python -m mjx_grasp.sweep --resume --seeds 40         # continue an interrupted run (same options)
    python -m mjx_grasp.sweep --seeds 40 --devices 4      # spread the models over 4 of the visible devices

Configurations: the reward frameworks eps_delta, eps, delta, beta (with full sensing) and the sensing frameworks
normal, binary, none (with the eps_delta reward); ``full`` names the eps_delta models in the sensing experiment.
Configurations that share every static setting but the reward and sensing frameworks (here: all seven) form one
*group*: one compiled program trains all their seeds at once, both frameworks being per-model data. A group of
several sensing frameworks gives every model one padded observation, the blocks of the union of their channels
(70 values for the paper's frameworks), in which the channels of a model's framework hold exactly its own
observation and the others read 0; each model's networks start as those of its unpadded observation, and zero inputs
never move their weights, so a model trains as it would on its own observation (``sensing.Layout``,
``train.make_train``). ``--sensing-groups separate`` trains each sensing framework in a group of its own instead
(unpadded observations). Seed k of every configuration starts from the same key, ``fold_in(PRNGKey(base_seed), k)``,
alone or among any number of seeds.

Studies: the configurations, experiments, statistics and reference numbers come from a spec file, by default the
paper's (experiments/paper.toml). ``--experiment FILE.toml`` runs every experiment of another spec file in that
layout (the union of their configurations) and ``--experiment FILE.toml:NAME`` one of them; stats.json and the
report then compute that study's t-tests and differences, beside its reference numbers where its ``[paper]`` table
gives any. config.json records the study, so ``--resume``, ``--models-from`` and ``mjx_grasp.render`` reproduce the
run without the file (a spec file given to ``--resume`` or ``--models-from`` that is gone is taken from the run).

Each group trains in chunks of ``sac.checkpoint_every_iters`` iterations (one compiled call each) until every model
has spent its budget of policy steps. The chunk's training episodes are written after each chunk, a checkpoint after
a chunk once ``--checkpoint-every`` seconds (default 300) have passed since the last one and after the group's last
chunk; ``--resume`` continues from the last checkpoint and gives the same results as an uninterrupted run (episodes
written after that checkpoint are dropped and trained again). Then every model of the group is tested with its
deterministic policy on every test case, in one batch over models and cases.

Devices: the model axis is partitioned over every visible device (``--devices N``: the first N) with a one-axis
``jax.sharding.Mesh``; each device trains and tests its own block of models and the devices exchange nothing but the
host's reads of results. A group whose model count is not a multiple of the device count is padded with copies of
its last model, which appear in no table, checkpoint or statistic. A model's results do not depend on the device
count beyond float rounding (its key is its own and it never meets another model; only the number of models that
one device vectorizes changes), so a run may be resumed on another number of devices.
Several hosts: start one process per host with ``--distributed`` (``jax.distributed.initialize``); the mesh then spans
every device of every process and only process 0 writes the run directory, which must be shared by all hosts.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from mjx_grasp import config as config_lib
from mjx_grasp import results as results_lib
from mjx_grasp.names import CASE_SETS
from mjx_grasp.results import NotARunError, RunDir, RunExistsError, RunMismatchError
from mjx_grasp.specs import PAPER_STUDY, Study

# The library's names, re-exported: the sweep's callers (benchmarks, tools, tests) reach them here.
from mjx_grasp.study.plan import (  # noqa: F401
    ALIASES,
    CONFIGS,
    DEFAULT_CHECKPOINT_EVERY_S,
    EXPERIMENT_CONFIGS,
    FORMAT,
    Group,
    ITERATION_CAP_FACTOR,
    PAPER_EXPERIMENTS,
    PRESETS,
    Preset,
    SENSING_GROUPINGS,
    SPEC_SUFFIX,
    STATS_EXPERIMENT,
    SweepInterrupted,
    SweepSpec,
    UserError,
    EVAL_STREAM,
    build_config,
    check_study,
    check_test_selection,
    experiment_configs,
    group_key,
    load_study,
    load_test_cases,
    make_groups,
    objects_per_type,
    parse_configs,
    record_defaults,
    resolve_config_name,
    run_config,
    select_test_cases,
    split_experiment,
    study_from_record,
    test_cases_path,
)
from mjx_grasp.study.programs import (  # noqa: F401
    Devices,
    group_params,
    model_keys,
    ProgramCache,
    Programs,
    build_programs,
    select_devices,
    setup_compile_cache,
    training_env,
    TrainingEnv,
    typed_envs,
)
from mjx_grasp.study.progress import (  # noqa: F401
    hms,
    ANALYSIS_S,
    CallEstimate,
    ChunkProgress,
    HEARTBEAT_S,
    RENDER_EXAMPLES,
    RENDER_EXAMPLE_S,
    TEST_RATE_FACTOR,
    heartbeat,
)
from mjx_grasp.study.driver import (  # noqa: F401
    EPISODE_TERMS,
    TEST_KEY_COLUMNS,
    TRAIN_COLUMNS,
    TailProgram,
    WARP_KERNELS_TIMEOUT_S,
    checkpoint_meta,
    device_copy,
    episode_table,
    merge_case_columns,
    start_thread,
    chunk_plan,
    evaluate_group,
    precompile_tests,
    start_warp_kernels,
    tail_program,
    train_group,
)
from mjx_grasp.study.analysis import (  # noqa: F401
    experiments_of,
    write_analysis,
)
from mjx_grasp.study.run import (  # noqa: F401
    check_groups,
    check_models_from,
    check_out_dir,
    link_trained_models,
    prepare_run,
    run_sweep,
)


def _integer_at_least(lo: int, what: str) -> Callable[[str], int]:
  """An argparse type: an integer >= ``lo``, refused as "expected <what>, got ..." otherwise."""

  def parse(text: str) -> int:
    try:
      v = int(text)
    except ValueError:
      raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if v < lo:
      raise argparse.ArgumentTypeError(f"expected {what}, got {v}")
    return v

  return parse


_positive = _integer_at_least(1, "a positive integer")
_nonnegative_int = _integer_at_least(0, "an integer >= 0")


#: Range of ``--base-seed`` (``jax.random.PRNGKey`` takes a signed 64-bit seed).
SEED_RANGE = (-(2 ** 63), 2 ** 63 - 1)


def _seed(text: str) -> int:
  try:
    v = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
  if not SEED_RANGE[0] <= v <= SEED_RANGE[1]:
    raise argparse.ArgumentTypeError(f"expected an integer from -2**63 to 2**63 - 1, got {v}")
  return v


def _nonnegative_seconds(text: str) -> float:
  try:
    v = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0, got {text!r}") from None
  if not v >= 0:  # NaN fails too; inf means only each group's last chunk
    raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0, got {text}")
  return v


class _Parser(argparse.ArgumentParser):
  def error(self, message: str):  # one line and exit code 2, like every other user error
    self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
  """The CLI's argument parser."""
  presets = "\n".join(f"  {k:<6} {p.description}" for k, p in PRESETS.items())
  layout = "\n".join("  " + line.strip() for line in results_lib.describe_layout().splitlines())
  p = _Parser(
      prog="python -m mjx_grasp.sweep",
      description=__doc__,
      formatter_class=argparse.RawDescriptionHelpFormatter,
      epilog=f"presets:\n{presets}\n\nrun directory:\n{layout}\n\nexit codes: 0 done, 2 bad options or run "
             "directory state, 130 interrupted (resume with --resume)")
  p.add_argument("--experiment", default=None, metavar=f"NAME|FILE{SPEC_SUFFIX}[:NAME]",
                 help=f"which experiment to run: one of the paper's ({', '.join(EXPERIMENT_CONFIGS)}; "
                      "experiments/paper.toml; default: all = the 7 distinct configurations; smoke preset: eps_delta "
                      f"and beta), or a spec file in that layout, FILE{SPEC_SUFFIX} (all its experiments) or "
                      f"FILE{SPEC_SUFFIX}:NAME (one of them; docs/usage.md, 'Your own study: a spec file')")
  p.add_argument("--configs", default=None, metavar="A,B,...",
                 help="comma-separated configurations instead of an experiment's, from the study's (the paper's: "
                      f"{', '.join(CONFIGS)}; 'full' = eps_delta); the statistics are its experiments' over them")
  p.add_argument("--seeds", type=_positive, default=None, metavar="N",
                 help="seeds per configuration, ids 0..N-1 (default: 40; smoke preset: 2)")
  p.add_argument("--base-seed", type=_seed, default=0, metavar="S", help="root PRNG seed of every model (default 0)")
  p.add_argument("--steps", type=_positive, default=None, metavar="N",
                 help="policy steps per model, sac.total_env_steps (default 25,000)")
  p.add_argument("--envs-per-model", type=_positive, default=None, metavar="E",
                 help="parallel envs per model, sac.num_envs (default 32)")
  p.add_argument("--cases", default="authors", metavar="SET",
                 help="test cases: 'authors' (default: the authors' 240 cases, packaged), 'generated' (the project's "
                      "generated 240-case set) or a CSV file in the authors' schema")
  p.add_argument("--physics", choices=("auto",) + tuple(config_lib.PHYSICS_PROFILES), default="auto",
                 help="physics profile applied before the preset and --set: 'gpu' (MuJoCo Warp, dt 1/240), 'cpu' "
                      "(MuJoCo C, the reference, dt 1/240), 'jax' (MJX-JAX, dt 1/480, any device) or 'auto' "
                      "(default: 'gpu' where a CUDA GPU and MuJoCo Warp are present, 'cpu' on the CPU, else 'jax'); "
                      "all use the config's contact defaults (elliptic cone, impratio 10), which hold a squeezed "
                      "object (docs/fidelity.md)")
  p.add_argument("--test-objects", type=_positive, default=None, metavar="K",
                 help="test only the first K objects of each type (8 wrist-error cases each; default: all)")
  p.add_argument("--test-cases", type=_positive, default=None, metavar="N",
                 help="test only N cases, evenly spaced over the test set (after --test-objects; default: all)")
  p.add_argument("--out", default=None, metavar="DIR",
                 help="run directory (default runs/<preset>): a new or empty directory, or one holding a run of this "
                      "program (see --resume, --force); a file or another non-empty directory is refused")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="override any config field, e.g. --set sac.learning_rate=3e-4 (repeatable; applied after the "
                      "preset and the options above)")
  p.add_argument("--preset", choices=tuple(PRESETS), default="paper",
                 help="defaults for the options above (default: paper)")
  p.add_argument("--sensing-groups", choices=SENSING_GROUPINGS, default="shared",
                 help="shared (default): configurations of different sensing frameworks train in one group on a "
                      "padded observation; separate: one group per sensing framework, each on its own observation")
  p.add_argument("--checkpoint-every", type=_nonnegative_seconds, default=DEFAULT_CHECKPOINT_EVERY_S,
                 metavar="SECONDS",
                 help="least time between two checkpoints of a group's training (default "
                      f"{DEFAULT_CHECKPOINT_EVERY_S:g}; 0: after every chunk of sac.checkpoint_every_iters "
                      "iterations; a group's last chunk is always checkpointed). An interruption loses at most this "
                      "much training; results do not depend on it")
  p.add_argument("--resume", action="store_true",
                 help="continue the unfinished run in --out from its last checkpoints (give the original options); "
                      "an --out without a run is refused")
  p.add_argument("--force", action="store_true", help="overwrite a run (finished or not) in --out")
  p.add_argument("--models-from", default=None, metavar="RUN",
                 help="test the models of the finished run RUN instead of training: give RUN's options with other "
                      "--cases / --test-objects / --test-cases; its last checkpoints and training episodes are "
                      "linked into --out, and only the tests run")
  p.add_argument("--devices", type=_positive, default=None, metavar="N",
                 help="spread the models over the first N visible devices (default: all; results do not depend "
                      "on N beyond float rounding, so a run may be resumed with another N)")
  p.add_argument("--distributed", action="store_true",
                 help="one process of a run over several hosts: call jax.distributed.initialize() first (its "
                      "settings from the cluster environment or the JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and "
                      "JAX_PROCESS_ID variables); only process 0 writes --out, which every host must share")
  p.add_argument("--compile-cache", default=None, metavar="DIR",
                 help="JAX persistent compilation cache ('off' to disable; default $MJX_GRASP_JAX_CACHE or "
                      "~/.cache/mjx_grasp/jax)")
  p.add_argument("--warp-kernel-threads", type=_nonnegative_int, default=None, metavar="N",
                 help="on a GPU under MuJoCo Warp, compile Warp's kernels in a child process in N threads while "
                      "the training program compiles (default: the machine's cores, at most 16; 0: let the first "
                      "physics step compile them one by one)")
  p.add_argument("--no-render", action="store_true",
                 help="do not render one test success and one failure per object type into report.md")
  p.add_argument("--quiet", action="store_true", help="print only warnings and the final line")
  return p


def _out_dir(args: argparse.Namespace) -> str:
  return args.out or os.path.join("runs", args.preset)


def _recorded_study(args: argparse.Namespace) -> Study | None:
  """The study recorded by the run that ``--resume`` continues or ``--models-from`` tests (None: neither, or a run
  that records none)."""
  if getattr(args, "models_from", None) is not None:
    run = RunDir(args.models_from)
  elif getattr(args, "resume", False):
    run = RunDir(_out_dir(args))
  else:
    return None
  try:
    record = run.read_config() if run.exists() else {}
  except (OSError, ValueError):
    return None
  return study_from_record(record) if "study" in record else None


def study_of(args: argparse.Namespace) -> tuple[Study, str]:
  """``(study, experiment name or 'all')`` of ``--experiment`` (absent: the paper's, ``all``); a spec file that is
  gone is taken from the run that ``--resume`` continues or ``--models-from`` tests, where it is recorded.

  Raises:
    UserError: no such file (and no run recording a study), a malformed one, or a framework the library lacks.
  """
  path, name = split_experiment(args.experiment or "all")
  if path is None:
    return PAPER_STUDY, name
  if not os.path.isfile(path):
    recorded = _recorded_study(args)
    if recorded is not None:
      return recorded, name
  return load_study(path), name


def spec_from_args(args: argparse.Namespace) -> SweepSpec:
  """The SweepSpec of parsed arguments (preset defaults filled in).

  Raises:
    UserError: an unknown configuration or experiment name, or a bad spec file (see :func:`study_of`).
  """
  preset = PRESETS[args.preset]
  study, experiment = study_of(args)
  if args.configs is not None:
    configs, experiments = parse_configs(args.configs, study), tuple(study.experiments)
  elif args.experiment is None and preset.configs is not None:
    configs, experiments = preset.configs, tuple(study.experiments)
  else:
    configs, experiments = experiment_configs(study, experiment)
  seeds = args.seeds if args.seeds is not None else preset.seeds
  steps = args.steps if args.steps is not None else preset.steps
  envs = args.envs_per_model if args.envs_per_model is not None else preset.envs_per_model
  physics = getattr(args, "physics", "auto")
  physics = config_lib.auto_physics_profile() if physics == "auto" else physics
  overrides = (*config_lib.PHYSICS_PROFILES[physics], *preset.overrides, f"sac.total_env_steps={steps}",
               f"sac.num_envs={envs}", *args.set)
  test_objects = args.test_objects if args.test_objects is not None else preset.test_objects
  test_cases = args.test_cases if args.test_cases is not None else preset.test_cases
  return SweepSpec(configs=tuple(configs), seeds=tuple(range(seeds)), base_seed=args.base_seed,
                   overrides=tuple(overrides), cases=args.cases, test_objects=test_objects, test_cases=test_cases,
                   experiments=tuple(experiments), preset=args.preset, sensing_groups=args.sensing_groups,
                   study=study)


def _init_distributed() -> None:
  """``jax.distributed.initialize()`` before any other use of jax (one process per host).

  On a cluster that jax detects (SLURM, Open MPI, Kubernetes, TPU pods) it needs no arguments; elsewhere set
  ``JAX_COORDINATOR_ADDRESS`` (host:port of process 0), ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID`` on every host.
  """
  import jax

  kwargs: dict[str, Any] = {}
  for name, key, kind in (("JAX_COORDINATOR_ADDRESS", "coordinator_address", str),
                          ("JAX_NUM_PROCESSES", "num_processes", int), ("JAX_PROCESS_ID", "process_id", int)):
    if os.environ.get(name):
      try:
        kwargs[key] = kind(os.environ[name])
      except ValueError:
        raise UserError(f"--distributed: {name}={os.environ[name]!r} is not a valid {key}") from None
  jax.distributed.initialize(**kwargs)


def jax_process_index() -> int:
  import jax

  return jax.process_index()


def render_examples(run: RunDir, say: Callable[[str], None], cache: ProgramCache | None = None) -> None:
  """One rendered success and one failure per object type into report.md, after the sweep (``mjx_grasp.render``).

  Rendering is a step after the sweep and never fails it: without an OpenGL backend the report keeps no renders and
  a warning says why.
  """
  from mjx_grasp import render  # the render package builds on this one; imported only for this last step

  if not run.is_finished():
    return
  try:
    render.render_report_examples(run.path, say=say, cache=cache)
  except (render.RenderUnavailable, UserError) as e:
    say(f"WARNING: report.md has no rendered episodes: {e}")
  except Exception as e:  # noqa: BLE001 - the sweep's results are written; a rendering fault must not hide them
    say(f"WARNING: rendering the report's example episodes failed ({type(e).__name__}: {e}); report.md keeps "
        f"everything else; retry with: python -m mjx_grasp.render --run {run.path} --report-examples")


def main(argv: Sequence[str] | None = None, *, stop_after_chunks: int | None = None,
         on_chunk: Callable[[ChunkProgress], None] | None = None, cache: ProgramCache | None = None) -> int:
  """Command-line entry point; returns the exit code.

  Args:
    argv: arguments (default ``sys.argv[1:]``).
    stop_after_chunks: see :func:`run_sweep` (tests only; the run stops as if interrupted, exit code 130).
    on_chunk: see :func:`run_sweep`.
    cache: see :func:`run_sweep` (a caller running several sweeps in one process; the rendering uses it too).
  """
  call_t0 = time.time()
  argv = list(sys.argv[1:] if argv is None else argv)
  parser = build_parser()
  args = parser.parse_args(argv)
  def say(line: str) -> None:
    if not args.quiet or "WARNING" in line or line.startswith(("done in", "results written in")):
      print(line, flush=True)

  out = _out_dir(args)
  try:
    if args.distributed:
      _init_distributed()
    if args.resume and args.force:
      raise UserError("--resume and --force exclude each other")
    check_out_dir(out, resume=args.resume)
    spec = spec_from_args(args)
    experiment_file = split_experiment(args.experiment or "all")[0]
    if experiment_file is not None and not os.path.isfile(experiment_file):
      say(f"--experiment {experiment_file}: no such file; the study recorded in the run is used")
    if args.cases not in CASE_SETS and not os.path.isfile(args.cases):
      raise UserError(f"--cases {args.cases}: no such file (allowed: {', '.join(CASE_SETS)} or a CSV file)")
    if args.test_objects is not None or args.test_cases is not None:
      _check_test_options(args)
    setup_compile_cache(args.compile_cache)
    devices = select_devices(args.devices)
    cache = ProgramCache() if cache is None else cache  # the sweep's programs, reused by the rendering
    run = run_sweep(spec, out, resume=args.resume, force=args.force,
                    command=["python", "-m", "mjx_grasp.sweep", *argv], say=say, on_chunk=on_chunk,
                    stop_after_chunks=stop_after_chunks, devices=devices,
                    checkpoint_every_s=args.checkpoint_every, models_from=args.models_from,
                    after_s=0.0 if args.no_render else RENDER_EXAMPLES * RENDER_EXAMPLE_S,
                    warp_kernel_threads=args.warp_kernel_threads, cache=cache)
    if not args.no_render and jax_process_index() == 0:
      say(f"rendering one success and one failure per object type into report.md (about "
          f"{hms(RENDER_EXAMPLES * RENDER_EXAMPLE_S)} on a 2-core CPU; --no-render skips it)")
      render_examples(run, say, cache)
    say(f"done in {hms(time.time() - call_t0)}: {run.report_path}")
  except (UserError, RunExistsError, RunMismatchError, NotARunError) as e:
    print(f"{parser.prog}: error: {e}", file=sys.stderr)
    return 2
  except KeyboardInterrupt as e:
    print(f"{parser.prog}: {interrupted_message(out, str(e) or 'Ctrl-C')}", file=sys.stderr)
    return 130
  return 0


def _check_test_options(args: argparse.Namespace) -> None:
  """Refuse ``--test-objects`` / ``--test-cases`` beyond what the ``--cases`` set holds (see
  :func:`check_test_selection`); a bad case file is reported as one line."""
  from mjx_grasp import cases as cases_lib

  try:
    test_set = cases_lib.load_test_set(args.cases)
  except ValueError as e:
    raise UserError(str(e)) from e
  check_test_selection(test_set, args.test_objects, args.test_cases, name=f"--cases {args.cases}")


def interrupted_message(out: str | os.PathLike, reason: str) -> str:
  """What an interruption left in ``out``, and how to go on: the checkpoints a resume continues from, or that there
  is nothing to resume."""
  run = RunDir(out)
  try:
    finished, counts = run.is_finished(), run.checkpoint_counts() if run.exists() else {}
  except OSError:
    finished, counts = False, {}
  if finished:
    return f"interrupted ({reason}) after the run in {run.path} finished; nothing to resume"
  if not counts:
    return (f"interrupted ({reason}) before the first checkpoint; nothing to resume in {run.path} (run the same "
            "command again to start over)")
  groups = ", ".join(f"{g}: {n}" for g, n in counts.items())
  where = run.path / results_lib.CHECKPOINTS_DIR
  return (f"interrupted ({reason}); {sum(counts.values())} checkpoint(s) in {where} ({groups}): continue with the "
          "same options and --resume")


if __name__ == "__main__":
  sys.exit(main())
