"""A sweep from start to end: the run directory's lifecycle (prepare, resume, link trained models), every group
trained and tested, the tables written, the analysis.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_grasp import config as config_lib
from mjx_grasp import results as results_lib
from mjx_grasp.config import Config
from mjx_grasp.results import NotARunError, RunDir, RunExistsError
from mjx_grasp.schedule import Schedule
from mjx_grasp.study.analysis import write_analysis
from mjx_grasp.study.driver import (TEST_KEY_COLUMNS, TRAIN_COLUMNS, evaluate_group, precompile_tests, start_thread,
                                    start_warp_kernels, train_group)
from mjx_grasp.study.plan import (DEFAULT_CHECKPOINT_EVERY_S, FORMAT, Group, SweepInterrupted, SweepSpec, UserError,
                                  build_config, load_test_cases, make_groups, record_defaults, run_config)
from mjx_grasp.study.programs import Devices, ProgramCache, group_params, model_keys, select_devices
from mjx_grasp.study.progress import CallEstimate, ChunkProgress, hms


def prepare_run(out: str | os.PathLike, record: Mapping[str, Any], *, resume: bool, force: bool,
                say: Callable[[str], None], write: bool = True) -> tuple[RunDir, bool]:
  """Check the run directory against the options; returns ``(run_dir, already_finished)``.

  With ``write`` False the same checks are made and the same answer given, but nothing is cleared, created or
  written (the processes other than 0 of a distributed run).

  Raises:
    RunExistsError: a run is there and neither ``resume`` nor ``force`` allows touching it.
    RunMismatchError: ``resume`` of a run with different settings.
    NotARunError: ``out`` is a file or a directory that holds something else than a run, or ``resume`` finds no
      run there (:func:`check_out_dir`).
  """
  run = RunDir(out)
  check_out_dir(out, resume=resume)
  if not write:
    say = lambda line: None
  if run.is_finished():
    if force:
      say(f"overwriting the finished run in {run.path} (--force)")
      if write:
        run.clear()
    elif resume:
      run.check_compatible(record, record_defaults())
      return run, True
    else:
      raise RunExistsError(f"{run.path} holds a finished run; choose another --out or pass --force to overwrite it")
  elif run.exists():
    if force:
      say(f"discarding the unfinished run in {run.path} (--force)")
      if write:
        run.clear()
    elif resume:
      run.check_compatible(record, record_defaults())
      say(f"resuming the run in {run.path}")
    else:
      raise RunExistsError(f"{run.path} holds an unfinished run; pass --resume to continue it (with the same "
                           "options) or --force to start over")
  if write:
    run.path.mkdir(parents=True, exist_ok=True)
    if not run.exists():
      run.write_config(record)
  return run, False


def check_out_dir(out: str | os.PathLike, *, resume: bool) -> None:
  """Refuse an ``--out`` that cannot take this run, before anything is written: a file, a non-empty directory that
  holds no run of this project (neither ``--force`` nor ``--resume`` touches it), or, with ``resume``, a place with
  no run to resume.

  Raises:
    NotARunError: the reason, in one line.
  """
  run = RunDir(out)
  reason = run.not_a_run(FORMAT)
  if reason is not None:
    raise NotARunError(f"--out {out}: {reason}; choose another --out")
  if resume and not run.exists():
    raise NotARunError(f"--resume: nothing to resume at {run.path} (it holds no run: no {results_lib.CONFIG_JSON}); "
                       "leave --resume out to start a new run there")


def check_models_from(models_from: str | os.PathLike, out: str | os.PathLike,
                      record: Mapping[str, Any]) -> RunDir:
  """The finished run ``models_from`` whose models a run of settings ``record`` may test instead of training.

  Its settings (config.json) must equal ``record``'s in every field but the test cases (and the volatile ones:
  versions, times, command, devices), so that its models are exactly the ones this run would train.

  Raises:
    UserError: ``models_from`` is ``out`` itself, holds no finished run, or one of other settings (the message
      names the differing fields with both values).
  """
  source = RunDir(models_from)
  if Path(models_from).absolute() == Path(out).absolute():
    raise UserError(f"--models-from {models_from}: that is --out itself; give the run whose models to test")
  if not source.exists():
    raise UserError(f"--models-from {models_from}: holds no run (no {results_lib.CONFIG_JSON})")
  if not source.is_finished():
    raise UserError(f"--models-from {models_from}: its run is not finished (finish it with --resume first)")
  ignore = set(results_lib.VOLATILE_KEYS) | {"cases", "models_from"}
  diffs = results_lib.differing_fields({**record_defaults(), **source.read_config()}, record, ignore=ignore)
  if diffs:
    raise UserError(f"--models-from {models_from}: its run trained other models; "
                    f"{results_lib.describe_differences(diffs)}. Give the options of that run (its command is in {source.config_path}) and "
                    "change only --cases, --test-objects or --test-cases")
  for name in record["groups"]:
    if source.latest_checkpoint(name) is None:
      raise UserError(f"--models-from {models_from}: group {name} has no checkpoint to test")
  return source


def _link_or_copy(src: str, dst: str) -> None:
  try:
    os.link(src, dst)
  except OSError:  # another file system, or one without hard links
    shutil.copy2(src, dst)


def link_trained_models(source: RunDir, run: RunDir, groups: Sequence[Group]) -> int:
  """Link (hard links, else copies) each group's last checkpoint and its training episodes from ``source`` into
  ``run``, for groups that have no checkpoint there yet; returns how many groups were linked. The group then
  resumes from a finished checkpoint: it does not train, and its models are tested."""
  linked = 0
  for g in groups:
    if run.latest_checkpoint(g.name) is not None:
      continue
    chunk, path = source.latest_checkpoint(g.name)
    dst = run.checkpoint_path(g.name, chunk)
    tmp = dst.with_name(dst.name + ".tmp-link")
    if tmp.exists():
      shutil.rmtree(tmp)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    for part in source.episode_parts(g.name, chunk):
      target = run.path / part.relative_to(source.path)
      target.parent.mkdir(parents=True, exist_ok=True)
      if not target.exists():
        _link_or_copy(str(part), str(target))
    shutil.copytree(path, tmp, copy_function=_link_or_copy)
    os.replace(tmp, dst)  # the checkpoint appears complete or not at all
    linked += 1
  return linked


def check_groups(groups: Sequence[Group]) -> None:
  """The checks that building a group's programs would make, made before the run directory is written.

  Raises:
    ValueError: a SAC setting outside its range, contact physics that the resolved implementation cannot honour,
      MuJoCo Warp asked for but not installed, or a sensing framework outside the group's observation.
  """
  from mjx_grasp import model as model_lib
  from mjx_grasp import sensing
  from mjx_grasp import train

  for group in groups:
    train.validate(group.cfg.sac)
    impl = model_lib.resolve_impl(group.cfg.sim)
    config_lib.check_contact_physics(group.cfg.sim, impl)
    if impl == "warp" and not model_lib.warp_available():
      raise ValueError(f"sim.impl={group.cfg.sim.impl!r} needs MuJoCo Warp, which is not installed: pip install "
                       "'mjx_grasp[warp]' (and a CUDA GPU for speed), or use sim.impl=jax")
    for name, s in zip(group.configs, group.sensings):
      try:
        sensing.check_observable(group.cfg.env.sensing, s)
      except ValueError as e:
        raise ValueError(f"configuration {name} in group {group.name}: {e}") from e


def _barrier(name: str) -> None:
  """Wait for every process of a distributed run (no-op with one process)."""
  import jax

  if jax.process_count() > 1:
    from jax.experimental import multihost_utils

    multihost_utils.sync_global_devices(name)


def run_sweep(spec: SweepSpec, out: str | os.PathLike, *, resume: bool = False, force: bool = False,
              command: Sequence[str] | None = None, say: Callable[[str], None] = print,
              on_chunk: Callable[[ChunkProgress], None] | None = None,
              stop_after_chunks: int | None = None, devices: Devices | int | None = None,
              checkpoint_every_s: float = DEFAULT_CHECKPOINT_EVERY_S,
              models_from: str | os.PathLike | None = None, after_s: float = 0.0,
              warp_kernel_threads: int | None = None, cache: ProgramCache | None = None) -> RunDir:
  """Run (or resume) a sweep and write every artifact into ``out``.

  Args:
    spec: what to run.
    out: run directory.
    resume: continue the unfinished run in ``out`` (its settings must equal ``spec``'s).
    force: delete a run in ``out`` (finished or not) and start over.
    command: the command line, recorded in config.json.
    say: receives progress lines.
    on_chunk: called after each training chunk (``ChunkProgress.checkpointed`` says whether it was checkpointed).
    stop_after_chunks: raise :class:`SweepInterrupted` after this many chunks (all groups together) have been
      checkpointed in this call, as an interruption would (for tests of resume).
    devices: a :class:`Devices`, or the number of visible devices to use (default: all; see
      :func:`select_devices`). Only process 0 of a distributed run writes files and reports progress; the others
      return once the last group is tested.
    checkpoint_every_s: the least time between two checkpoints of a group (each group's last chunk is always
      checkpointed; 0: after every chunk). Each checkpoint copies every model's state and replay buffer to the
      host and writes it (over 5 GB for the paper's 280 models); an interruption loses at most this much training.
      Results do not depend on it.
    models_from: a finished run whose trained models this run tests instead of training its own (see
      :func:`check_models_from`): its settings must equal ``spec``'s but for the test cases. Its last checkpoints
      and training episodes are linked into ``out``, so the new run's training curves and statistics are those of
      the same models, and only the tests run.
    after_s: estimated seconds of the caller's work after this call (rendering), counted in the progress lines'
      whole-call ETA.
    warp_kernel_threads: on a GPU under MuJoCo Warp, the first group's Warp kernels compile in a child process in
      this many threads (:mod:`mjx_grasp.warp_kernels`) while its training program compiles here; None: the
      machine's cores (at most ``warp_kernels.MAX_WORKERS``); 0: none, the first step compiles them one by one.
    cache: the compiled programs to use and keep (a caller that runs several sweeps with the same settings in one
      process passes the same cache to each, so none compiles twice); None: new ones for this call.

  Returns:
    The run directory.

  Every check that can fail on the options (configuration values, case file, the group's physics, ``out``) is made
  before ``out`` is written; a run this call starts that fails or is interrupted before its first checkpoint is
  removed again (nothing to resume), so the same or a corrected command starts it afresh.

  Raises:
    UserError, ValueError: bad configuration values or case file.
    RunExistsError, RunMismatchError, NotARunError: see :func:`prepare_run`.
  """
  if resume and force:
    raise UserError("--resume and --force exclude each other")
  if warp_kernel_threads is not None and (isinstance(warp_kernel_threads, bool) or not isinstance(
      warp_kernel_threads, (int, np.integer)) or warp_kernel_threads < 0):
    raise UserError(f"warp_kernel_threads must be None or an integer >= 0, got {warp_kernel_threads!r}")
  check_out_dir(out, resume=resume)
  import jax

  dev = devices if isinstance(devices, Devices) else select_devices(devices)
  writer = jax.process_index() == 0
  if not writer:
    say = lambda line: None
  try:
    cfgs = {name: build_config(name, spec.overrides, spec.study) for name in spec.configs}
    groups = make_groups(cfgs, spec.seeds, spec.shared_sensing)
    cases, cases_info = load_test_cases(spec)
    check_groups(groups)
  except UserError:
    raise
  except ValueError as e:  # a bad override value or case file: the user's, reported before any work starts
    raise UserError(str(e)) from e
  record = run_config(spec, cfgs, groups, cases_info, command, dev.describe())
  source = None
  if models_from is not None:
    source = check_models_from(models_from, out, record)
    stored = source.read_config()
    record["models_from"] = {"path": str(Path(models_from).absolute()), "created": stored["created"],
                             "cases": stored["cases"]}
  if jax.process_count() > 1:
    # Every process checks the directory before process 0 changes it, then all read the state it left.
    prepare_run(out, record, resume=resume, force=force, say=say, write=False)
    _barrier("mjx_grasp.sweep.checked")
  out_existed, had_run = Path(out).exists(), RunDir(out).exists() and not force
  run, finished = prepare_run(out, record, resume=resume, force=force, say=say, write=writer)
  _barrier("mjx_grasp.sweep.prepared")
  if finished:
    say(f"{run.path} is already finished; nothing to do")
    return run
  if source is not None and writer:
    linked = link_trained_models(source, run, groups)
    if linked:
      say(f"testing the models trained in {source.path} ({linked} group(s) linked; no training)")
  _barrier("mjx_grasp.sweep.linked")
  try:
    return _sweep_groups(run, spec, cfgs, groups, cases, cases_info, dev, writer, say=say, on_chunk=on_chunk,
                         stop_after_chunks=stop_after_chunks, checkpoint_every_s=checkpoint_every_s,
                         after_s=after_s, warp_kernel_threads=warp_kernel_threads,
                         cache=ProgramCache() if cache is None else cache)
  except BaseException:
    # A run this call started that stopped before its first checkpoint leaves nothing to resume: its config.json
    # (and any episode file) goes, so that the same command, or a corrected one, starts it again.
    if writer and not had_run:
      with contextlib.suppress(OSError):
        run.discard_unstarted(remove_dir=not out_existed)
    raise


def _sweep_groups(run: RunDir, spec: SweepSpec, cfgs: Mapping[str, Config], groups: Sequence[Group], cases,
                  cases_info: Mapping[str, Any], dev: Devices, writer: bool, *, say: Callable[[str], None],
                  on_chunk: Callable[[ChunkProgress], None] | None, stop_after_chunks: int | None,
                  checkpoint_every_s: float, after_s: float = 0.0,
                  warp_kernel_threads: int | None = None, cache: ProgramCache) -> RunDir:
  """Train, test and analyse every group of a prepared run directory (the body of :func:`run_sweep`)."""
  import jax

  from mjx_grasp.model import cpu_lapack_warning
  t0 = time.time()
  say(f"sweep: {len(spec.configs)} configuration(s) x {len(spec.seeds)} seed(s) in {len(groups)} group(s), "
      f"{cfgs[spec.configs[0]].sac.total_env_steps:,} steps per model, {cases_info['n_cases']} test cases, "
      f"{dev.count} {dev.devices[0].platform} device(s) -> {run.path}")
  if cases_info.get("note"):
    say(f"note: {cases_info['note']}")

  chunks_done = 0
  from mjx_grasp import train

  n_cases = int(cases_info["n_cases"])
  estimate = CallEstimate(
      test_periods={g.name: g.num_models * n_cases * Schedule.of(g.cfg).max_periods for g in groups},
      budgets={g.name: g.num_models * train.step_budget(g.cfg.sac) for g in groups}, after_s=after_s)
  groups_done: list[str] = []

  def counting(prog: ChunkProgress) -> None:
    nonlocal chunks_done
    chunks_done += int(prog.checkpointed)
    if on_chunk is not None:
      on_chunk(prog)
    if prog.checkpointed and stop_after_chunks is not None and chunks_done >= stop_after_chunks:
      raise SweepInterrupted(f"stopped after {chunks_done} chunk(s) as asked")

  group_info: dict[str, Any] = {}
  kernels_started = False  # MuJoCo Warp's kernels are built once per process: every group steps the same scene
  for gi, group in enumerate(groups, start=1):
    test_path = run.group_test_path(group.name)
    latest = run.latest_checkpoint(group.name)
    if test_path.is_file() and latest is not None:
      say(f"[{gi}/{len(groups)} {group.name}] already trained and tested; skipped")
      group_info[group.name] = {"chunks": latest[0], "skipped": True}
      continue
    per_device, n_cases = dev.padded(group.num_models) // dev.count, int(np.shape(cases.mass)[0])
    progs = cache.programs(group.cfg, dev.mesh, num_models=per_device, num_cases=n_cases)
    kernels = None
    if not kernels_started and warp_kernel_threads != 0 and dev.mesh is None and jax.default_backend() == "gpu":
      kernels = start_warp_kernels(progs, warp_kernel_threads)
      kernels_started = kernels is not None
    keys = model_keys(spec.base_seed, group.model_seeds)
    params = group_params(group)
    pad = dev.padded(group.num_models) - group.num_models
    say(f"[{gi}/{len(groups)} {group.name}] {group.num_models} models ({len(group.configs)} configuration(s) x "
        f"{len(group.seeds)} seeds), obs size {progs.env.observation_size}"
        + (f" (padded for {'+'.join(group.cfg.env.sensing.layout_frameworks)})"
           if group.cfg.env.sensing.layout_frameworks else "")
        + f", physics {progs.impls}"
        + (f", on {dev.count} devices" if dev.count > 1 else "")
        + (f" (+{pad} padding copies of the last model, never reported)" if pad else ""))
    # Off the GPU every scene of the group has the same implementation (``sim.impl`` resolves without the batch).
    for what, batch in (("training", per_device * group.cfg.sac.num_envs), ("testing", per_device * n_cases)):
      warning = cpu_lapack_warning(batch, progs.env.scene.impl, jax.default_backend(), jax.lib.__version__)
      if warning:
        say(f"[{gi}/{len(groups)} {group.name}] {what}: {warning}")
    info = _train_and_test(run, group, gi, len(groups), progs, keys, params, cases, dev, writer, test_path, say=say,
                           on_chunk=counting, checkpoint_every_s=checkpoint_every_s,
                           call_eta=lambda prog: estimate.remaining(prog, groups_done), kernels=kernels,
                           cache=cache)
    group_info[group.name] = info
    groups_done.append(group.name)

  _barrier("mjx_grasp.sweep.tested")
  if not writer:
    return run

  return _write_run_results(run, spec, groups, group_info, cases_info, dev, t0, say)


def _write_run_results(run: RunDir, spec: SweepSpec, groups: Sequence[Group], group_info: Mapping[str, Any],
                       cases_info: Mapping[str, Any], dev: Devices, t0: float, say: Callable[[str], None]) -> RunDir:
  """The whole run's tables (from every group's files, in group order), its statistics, figures and report, and
  its DONE mark (the end of :func:`_sweep_groups`, in the writing process)."""
  import jax

  # Tables of the whole run, in group order (finished groups' rows come from their files).
  test_parts = [run.group_test_path(g.name) for g in groups]
  header, _ = results_lib.read_csv(test_parts[0])
  n_test = results_lib.concat_csv(run.test_results_path, test_parts, header)
  episode_parts = []
  for g in groups:
    latest = run.latest_checkpoint(g.name)
    episode_parts += run.episode_parts(g.name, latest[0] if latest else 0)
  n_train = results_lib.concat_csv(run.train_episodes_path, episode_parts, TRAIN_COLUMNS)
  say(f"wrote {n_test:,} test results and {n_train:,} training episodes")

  stored = run.read_config()
  config_info = {
      "preset": spec.preset, "study": spec.study.source, "configs": ", ".join(spec.configs),
      "n_seeds": len(spec.seeds),
      "total_env_steps": stored["total_env_steps"], "envs_per_model": stored["envs_per_model"],
      "test cases": f"{cases_info['n_cases']} ({cases_info['source']})",
      "device": f"{stored['versions'].get('device_kind')} ({stored['versions'].get('backend')})",
      "devices used by this call": f"{dev.count} ({jax.process_count()} process(es))",
      "versions": {k: stored["versions"].get(k) for k in ("jax", "mujoco", "brax", "python")},
      "git revision": stored["git"].get("revision") or "unknown",
      "wall time of this call": hms(time.time() - t0),
  }
  if stored.get("models_from"):
    config_info["models"] = (f"trained in {stored['models_from']['path']} (created {stored['models_from']['created']}) "
                             "and tested here; the training episodes are that run's")
  for name, info in group_info.items():
    if info.get("unfinished_models"):
      config_info[f"{name}: models that hit the iteration cap"] = ", ".join(info["unfinished_models"])
    if info.get("env_steps_per_s"):
      config_info[f"{name}: training env steps/s (all models)"] = f"{info['env_steps_per_s']:,.0f}"
    if info.get("physics"):
      config_info[f"{name}: physics"] = info["physics"]
  for g in groups:
    config_info[f"{g.name}: contact physics"] = config_lib.describe_physics(g.cfg.sim)
  write_analysis(run, spec, config_info, say)
  run.mark_finished({"groups": group_info, "test_rows": n_test, "train_episodes": n_train,
                    "devices": dev.describe()})
  say(f"results written in {hms(time.time() - t0)}: {run.report_path}")
  return run


def _train_and_test(run: RunDir, group: Group, gi: int, num_groups: int, progs, keys, params, cases, dev: Devices,
                    writer: bool, test_path, *, say: Callable[[str], None],
                    on_chunk: Callable[[ChunkProgress], None], checkpoint_every_s: float,
                    call_eta: Callable[[ChunkProgress], Any], kernels, cache: ProgramCache) -> dict[str, Any]:
  """Train one group to its end (resuming from its last checkpoint), test its models while its last checkpoint is
  written, and write its test results (in the writing process); returns the group's info for DONE."""
  # The test programs compile in a thread while the group trains (first while its training chunk compiles).
  tests_ahead: dict[str, Any] = {}
  ahead = start_thread(lambda p=progs, k=keys, q=params: tests_ahead.update(
      fns=precompile_tests(p, k, q, cases, dev, cache)))
  try:
    ts, chunks, info = train_group(run, group, progs, keys, params, group_index=gi, num_groups=num_groups,
                                   say=say, on_chunk=on_chunk, devices=dev, write=writer,
                                   checkpoint_every_s=checkpoint_every_s, background_final=True,
                                   call_eta=call_eta, kernels=kernels,
                                   cache=cache)
  except BaseException:
    with contextlib.suppress(Exception):
      ahead.join()
    raise
  finish = info.pop("finish", None)
  try:
    try:
      ahead.join()
    except Exception as e:  # noqa: BLE001 -- the test programs then compile at their first call, as without it
      say(f"[{gi}/{num_groups} {group.name}] note: compiling the test programs ahead failed "
          f"({type(e).__name__}: {e}); they compile now")
    test_fns = tests_ahead.get("fns")
    # The group's last checkpoint is written while its models are tested.
    cols = evaluate_group(group, progs, ts, keys, params, cases, say, devices=dev, fns=test_fns)
  except BaseException:
    if finish is not None:
      finish(notify=False)  # an interrupted evaluation still leaves the finished training resumable
    raise
  if finish is not None:
    finish()
  del ts
  if writer:
    order = list(TEST_KEY_COLUMNS) + [c for c in cols if c not in TEST_KEY_COLUMNS]
    results_lib.write_columns(test_path, cols, order)
  info["physics"] = progs.impls
  info["tests_compiled_ahead"] = test_fns is not None and test_fns.fallbacks == 0
  return info
