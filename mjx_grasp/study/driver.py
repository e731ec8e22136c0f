"""Training and testing of one group: the chunk loop (with its checkpoints, its host work in a thread and the tail
program), the test episodes of every model on every case, and the tables' columns.
"""

from __future__ import annotations

import contextlib
import functools
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mjx_grasp import config as config_lib
from mjx_grasp import results as results_lib
from mjx_grasp.names import TERM_NAMES
from mjx_grasp.results import RunDir, RunMismatchError
from mjx_grasp.study.plan import ITERATION_CAP_FACTOR, Group
from mjx_grasp.study.plan import eval_keys as model_eval_keys
from mjx_grasp.study.programs import Devices, ProgramCache, Programs
from mjx_grasp.study.progress import ChunkProgress, eta_seconds, heartbeat


#: Reward terms whose per-episode means train_episodes.csv holds (the reward terms of every step).
EPISODE_TERMS: tuple[str, ...] = TERM_NAMES
#: Columns of train_episodes.csv: ``mean_<term>`` is the term's mean over the episode's policy steps.
TRAIN_COLUMNS: tuple[str, ...] = (
    "config", "reward", "sensing", "seed", "episode", "env_step", "object_type", "lift_success", "hold_success",
    "return", "length", "nonfinite", "invalid", "end_reason", "hold_slip_mm") + tuple(f"mean_{t}" for t in EPISODE_TERMS)
#: Leading columns of test_results.csv; the per-case outcome columns of ``evaluate.records`` follow.
TEST_KEY_COLUMNS: tuple[str, ...] = ("config", "reward", "sensing", "seed")


def chunk_plan(sac_cfg) -> tuple[int, int, int]:
  """``(iterations per chunk, nominal iterations, hard cap on chunks)`` of a model's training.

  The nominal run is ``ceil(total_env_steps / num_envs)`` iterations (enough if every env step were a policy step);
  chunks continue until every model spent its budget, up to ``sac.max_iterations`` iterations when it is set, else
  :data:`ITERATION_CAP_FACTOR` times the nominal run.
  """
  nominal = math.ceil(sac_cfg.total_env_steps / sac_cfg.num_envs)
  cap_iters = sac_cfg.max_iterations or ITERATION_CAP_FACTOR * nominal
  chunk = sac_cfg.checkpoint_every_iters or cap_iters
  return chunk, nominal, max(1, math.ceil(cap_iters / chunk))


def checkpoint_meta(group: Group, chunk: int, ts_finished: bool, devices: int = 1) -> dict[str, Any]:
  # The state holds the group's models only (no padding); ``devices`` is informational, not checked on resume.
  return {"group": group.name, "configs": list(group.configs), "seeds": list(group.seeds),
          "static_config": config_lib.to_dict(group.cfg), "chunk": chunk, "finished": bool(ts_finished),
          "devices": devices}


def episode_table(rows: list[dict], group: Group, offsets: np.ndarray) -> list[dict]:
  """train.episode_rows of one chunk -> rows of train_episodes.csv (episode numbers continued across chunks)."""
  index = {(c, s): m for m, (c, s) in enumerate(zip(group.model_configs, group.model_seeds))}
  reward_of = dict(zip(group.configs, group.rewards))
  sensing_of = dict(zip(group.configs, group.sensings))
  out = []
  for r in rows:
    m = index[(r["config"], r["seed"])]
    out.append({"config": r["config"], "reward": reward_of[r["config"]], "sensing": sensing_of[r["config"]],
                "seed": r["seed"], "episode": int(offsets[m]) + r["episode"], "env_step": r["env_step"],
                "object_type": r["object"], "lift_success": r["lift_success"], "hold_success": r["hold_success"],
                "return": r["return"], "length": r["length"], "nonfinite": r["nonfinite"], "invalid": r["invalid"],
                "end_reason": r["end_reason"], "hold_slip_mm": r["hold_slip_mm"],
                **{f"mean_{t}": r[f"mean_{t}"] for t in EPISODE_TERMS}})
  return out


class TailProgram:
  """The chunk program of a group's last unfinished models (``sac.tail_share``, ``train.tail_size``).

  Near the end of a group's training most models have spent their budget, yet their envs still step with the few
  that have not. Once at most ``size`` models are unfinished at a chunk boundary, the group's next chunks run those
  models (with finished ones up to ``size``, which neither count, store, learn nor log) in this program of
  ``size`` models: gathered from the group's state, stepped, and scattered back. It is compiled in a thread from the
  moment it is made; the first chunk that can use it waits for that compile (so which program runs a chunk depends
  on the models' progress alone, never on timing).

  Args:
    progs: the group's programs built for ``size`` models (their own MuJoCo Warp buffers).
    size: models per call.
    chunk_iters: iterations per chunk.
    ts_like, params_like: the group's TrainState and EnvParams, or ``jax.ShapeDtypeStruct`` trees of them.
  """

  def __init__(self, progs: Programs, size: int, chunk_iters: int, ts_like, params_like):
    import jax

    from mjx_grasp import train

    self.size, self.chunks = size, 0
    self._shared = progs.train_env.scene.warp_data  # None under MJX-JAX
    self._take = jax.jit(train.take_models)
    self._put = jax.jit(train.put_models, donate_argnums=0)
    index = np.zeros(size, np.int32)
    ts_s = jax.eval_shape(train.take_models, ts_like, index, self._shared)
    params_s = jax.eval_shape(train.take_models, params_like, index)
    self._compiled, self.error = None, None

    def compile_() -> None:
      self._compiled = progs.batched.run_chunk.lower(ts_s, chunk_iters, params_s).compile()

    self._thread = start_thread(compile_)

  def wait(self) -> bool:
    """Wait for the compile; False (with ``error`` set) if it failed."""
    if self._thread is not None:
      try:
        self._thread.join()
      except Exception as e:  # noqa: BLE001 -- the group then trains to its end in its own program
        self.error = f"{type(e).__name__}: {e}"
      self._thread = None
    return self._compiled is not None

  def index(self, done: np.ndarray) -> np.ndarray | None:
    """The models of the next tail chunk (the unfinished ones, then finished ones up to ``size``), or None when more
    than ``size`` (or none) are unfinished or the program failed to compile."""
    left = np.flatnonzero(~done)
    if not 0 < len(left) <= self.size or not self.wait():
      return None
    return np.concatenate([left, np.flatnonzero(done)[:self.size - len(left)]]).astype(np.int32)

  def run(self, ts, params, index: np.ndarray):
    """One chunk of the models ``index`` of the group's state ``ts`` (donated): ``(new ts, the chunk's log of the
    ``size`` models in ``index`` order)``."""
    sub = self._take(ts, index, self._shared)
    sub, log = self._compiled(sub, self._take(params, index, None))
    self.chunks += 1
    return self._put(ts, index, sub), log


def tail_program(group: Group, progs: Programs, devices: Devices, ts_like, params_like,
                 cache: ProgramCache | None = None) -> TailProgram | None:
  """The group's :class:`TailProgram` (its compile started; its programs from ``cache``, or new ones), or None where
  none serves: ``sac.tail_share`` off or the group too small for it, several devices or processes, one scene per
  object type, or a tail whose physics would resolve to another implementation than the group's
  (``sim.impl = "auto"``)."""
  import jax

  from mjx_grasp import train

  size = train.tail_size(group.cfg.sac, group.num_models)
  if (not size or size >= group.num_models or devices.mesh is not None or jax.process_count() > 1
      or progs.typed is not None):
    return None
  tail = (ProgramCache() if cache is None else cache).programs(group.cfg, None, num_models=size, num_cases=1)
  if tail.train_env.scene.impl != progs.train_env.scene.impl:
    return None
  return TailProgram(tail, size, chunk_plan(group.cfg.sac)[0], ts_like, params_like)


#: The longest wait for the child that compiles MuJoCo Warp's kernels (then the first step compiles what is left).
WARP_KERNELS_TIMEOUT_S = 1800.0


def start_warp_kernels(progs: Programs, threads: int | None = None):
  """A :class:`warp_kernels.Background` build of the kernels of every MuJoCo Warp scene of ``progs`` (training,
  test, and each object type's), or None when none of them runs on Warp."""
  from mjx_grasp import warp_kernels

  envs = [progs.train_env, progs.env] + [e for e, _ in (progs.typed or ())]
  specs, seen = [], set()
  for env in envs:
    scene = env.scene
    if scene.impl == "warp" and id(scene) not in seen:
      seen.add(id(scene))
      specs.append(warp_kernels.scene_spec(scene))
  return warp_kernels.Background(specs, workers=threads) if specs else None


def train_group(run: RunDir, group: Group, progs: Programs, keys, params, *, group_index: int, num_groups: int,
                say: Callable[[str], None], on_chunk: Callable[[ChunkProgress], None] | None = None,
                devices: Devices | None = None, write: bool = True, checkpoint_every_s: float = 0.0,
                background_final: bool = False, call_eta: Callable[[ChunkProgress], float | None] | None = None,
                kernels: Any = None, cache: ProgramCache | None = None):
  """Train (or continue training) every model of a group; write episodes after each chunk, and checkpoints.

  Args:
    run: run directory.
    group: the group.
    progs: its programs (built over ``devices.mesh``).
    keys: (M, 2) model keys.
    params: EnvParams of the M models.
    group_index: 1-based index of the group (progress lines).
    num_groups: groups in the run.
    say: receives progress lines.
    on_chunk: called after each chunk (once its checkpoint, if one was due, is complete).
    devices: where the models run (default: one device).
    write: write episodes and checkpoints (False on the processes other than 0 of a distributed run).
    checkpoint_every_s: write a checkpoint after a chunk only once this many seconds have passed since the last
      one (or since training started in this process); the group's last chunk is always checkpointed. 0: after
      every chunk. With several processes every chunk is checkpointed (the host copy is collective, and the
      processes' clocks need not agree).
    background_final: write the group's last checkpoint in a thread (its host copy included) and return at once,
      so that the evaluation runs meanwhile; ``info["finish"]()`` then waits for that write, re-raises its error
      and calls ``on_chunk`` for the last chunk (``finish(notify=False)``: waits only). It must be called before
      anything that depends on the checkpoint (the group's test results). Ignored with several processes.
    call_eta: gives each chunk's :attr:`ChunkProgress.call_eta` (the whole call's remaining time), or None.
    kernels: a :class:`warp_kernels.Background` build of the group's MuJoCo Warp kernels (:func:`start_warp_kernels`),
      or None. With one, the training program is compiled ahead (``lower().compile()``) while the kernels build,
      and the first chunk starts once both are done.

  Returns:
    ``(train_state, chunks, info)``: the final model-batched TrainState (on the devices, padded to
    ``devices.padded(M)`` models), the number of chunks of the whole run and a dict with ``iterations``,
    ``env_steps``, ``grad_steps``, ``episodes``, ``unfinished_models`` (models that hit the iteration cap),
    ``train_seconds`` and ``env_steps_per_s`` (of this process's chunks, compile excluded where possible), all of
    the group's M models only, and ``tail_models`` and ``tail_chunks`` (the tail program's size, 0 without one,
    and the chunks it ran).
  """
  import jax

  from mjx_grasp import train

  dev = devices or Devices(devices=(jax.devices()[0],))
  m = group.num_models
  sac = group.cfg.sac
  chunk_iters, _, max_chunks = chunk_plan(sac)
  model_budget = train.step_budget(sac)
  budget = model_budget * m
  params_d = dev.put(params, m)
  latest = run.latest_checkpoint(group.name)
  if latest is not None:
    # Checkpoints hold the M models alone, so they restore onto any number of devices (re-padded here).
    like = jax.eval_shape(jax.vmap(progs.fns.init), keys, params)
    try:
      ts, meta = train.load_checkpoint(latest[1], like, expected_meta={
          "group": group.name, "configs": list(group.configs), "seeds": list(group.seeds),
          "static_config": config_lib.to_dict(group.cfg)}, place=dev.placer(m))
    except ValueError as e:
      raise RunMismatchError(f"cannot resume group {group.name}: {e}") from e
    chunk = int(meta["chunk"])
    if write:
      run.remove_stale_episode_parts(group.name, chunk)
    counts = dev.host(_counters(ts), m)
    say(f"[{group_index}/{num_groups} {group.name}] resuming after chunk {chunk} (iteration "
        f"{int(np.max(counts['iteration']))}) from {latest[1]}")
  else:
    ts = progs.batched.init(dev.put(keys, m), params_d)
    chunk = 0
    if write:
      run.remove_stale_episode_parts(group.name, 0)
    counts = dev.host(_counters(ts), m)
  t_start = time.time()
  steady_steps, steady_time, first = 0, 0.0, True
  # The host work of chunk k (its episode table and, when due, its checkpoint) runs in a thread while chunk k+1
  # trains; everything it needs is copied before chunk k+1 is dispatched (the log to the host, the state of a
  # checkpoint on the device or, with several processes, to the host). On a GPU the dispatch itself
  # can hold the calling thread until the chunk is nearly done (the host reads the condition of the chunk's while
  # loop at every iteration), so work queued after it would run while the device waits. ``on_chunk`` still sees
  # chunk k only once its host work (and checkpoint, if one was due) is complete.

  def group_done() -> bool:
    return bool(np.all(counts["env_steps"] >= model_budget)) or chunk >= max_chunks

  tail_prog: TailProgram | None = None

  def dispatch(ts):
    """The next chunk (started; it donates ``ts``), its start time and the models it ran (None: all, in the group's
    program), or None once the group is done."""
    nonlocal tail_prog
    if group_done():
      return None
    index = None if tail_prog is None else tail_prog.index(counts["env_steps"] >= model_budget)
    if tail_prog is not None and tail_prog.error is not None:
      say(f"[{group_index}/{num_groups} {group.name}] note: the tail program failed to compile ({tail_prog.error}); "
          "the group trains to its end in its own program")
      tail_prog = None
    t0 = time.time()
    if index is None:
      if compiled is not None:
        return (*compiled(ts, params_d), t0, None)
      return (*progs.batched.run_chunk(ts, chunk_iters, params_d), t0, None)
    if tail_prog.chunks == 0:
      say(f"[{group_index}/{num_groups} {group.name}] the last {int(np.sum(counts['env_steps'] < model_budget))} "
          f"unfinished model(s) train on in the tail program of {tail_prog.size} models")
    return (*tail_prog.run(ts, params_d, index), t0, index)

  def host_work(chunk: int, log, offsets: np.ndarray, snap: list, meta: dict | None,
                models: np.ndarray | None = None) -> None:
    """Chunk ``chunk``'s episode table (of the group's ``models``, in the log's order; None: all) and, with
    ``meta``, its checkpoint of ``snap[0]`` (a device copy of the state, or its host copy); ``snap`` is emptied
    once the state is on the host, freeing the device copy."""
    seeds, configs = group.model_seeds, group.model_configs
    if models is not None:
      seeds, configs = [seeds[i] for i in models], [configs[i] for i in models]
    rows = episode_table(train.episode_rows(log, seeds, configs, EPISODE_TERMS), group, offsets)
    if write:
      results_lib.write_csv(run.episodes_path(group.name, chunk), rows, TRAIN_COLUMNS)
    if write and meta is not None:
      state = snap.pop()
      # A device copy comes to the host here; a host copy (several processes: a collective, taken before) is one.
      host_ts = dev.host(state, m) if jax.process_count() == 1 else state
      del state
      _write_checkpoint(run, group, chunk, host_ts, meta)

  every_s = checkpoint_every_s if jax.process_count() == 1 else 0.0
  background = background_final and jax.process_count() == 1
  final_write, final_prog = None, None
  last_checkpoint = time.time()
  work = None
  label = f"[{group_index}/{num_groups} {group.name}]"
  compiled = None
  if kernels is not None:
    # MuJoCo Warp's kernels compile in their child process while the training program compiles here; the first
    # chunk (or, for a group with nothing left to train, its tests) starts once both are done: its first physics
    # step would otherwise compile the kernels one by one.
    if not group_done():
      with heartbeat(say, f"{label} compiling the training program"):
        compiled = progs.batched.run_chunk.lower(ts, chunk_iters, params_d).compile()
    with heartbeat(say, f"{label} compiling MuJoCo Warp's kernels in {kernels.workers} threads"):
      report = kernels.wait(timeout=WARP_KERNELS_TIMEOUT_S)
    say(f"{label} " + (report.line() if report is not None else
                       f"note: the parallel build of MuJoCo Warp's kernels failed ({kernels.error}); the first "
                       "step compiles them"))
  starting = "compiling and starting the training program" if first and compiled is None else "starting"
  with heartbeat(say, f"{label} {starting}"):
    pending = dispatch(ts)
  try:
    while pending is not None:
      offsets = counts["episodes"].copy()
      steps0, grads0 = int(np.sum(counts["env_steps"])), int(np.sum(counts["grad_steps"]))
      iters0 = int(np.max(counts["iteration"]))
      ts, log, t0, models = pending
      with heartbeat(say, f"{label} chunk {chunk + 1} running"):
        jax.block_until_ready(ts)
      dt = time.time() - t0
      chunk += 1
      counts = dev.host(_counters(ts), m)
      done_models = counts["env_steps"] >= model_budget
      # The whole state (replay buffers included) is copied only for a checkpoint; the copy must be made before the
      # next chunk is dispatched, which donates the state.
      save = group_done() or every_s <= 0 or time.time() - last_checkpoint >= every_s
      if save:
        last_checkpoint = time.time()
      # The group's last checkpoint may go to a thread (nothing is dispatched after it that could donate the state).
      deferred = save and background and group_done()
      # With one process the checkpoint's state goes to the thread as a copy on the device (made before the next
      # chunk donates the state: milliseconds, where the transfer to the host takes seconds); with several the host
      # copy is collective and is taken here.
      snap = None
      if save and not deferred:
        if jax.process_count() > 1:
          snap = dev.host(ts, m)  # collective: every process takes part, process 0 writes it
        elif write:
          snap = device_copy(ts)
      log = dev.host(log, m) if models is None else train.gather_models(log)
      meta = checkpoint_meta(group, chunk, bool(np.all(done_models)), dev.count) if save else None
      work = start_thread(lambda c=chunk, lg=log, o=offsets, h=[snap], mt=None if deferred else meta, ms=models:
                           host_work(c, lg, o, h, mt, ms))
      del snap, log
      # The tail program is made (and starts compiling) once this process's first chunk ran: the group's own
      # program has compiled by then, and the tail is needed only near the group's end.
      made_tail = first and not group_done()
      if made_tail:
        like = jax.eval_shape(lambda t: t, ts)
      pending = dispatch(ts)
      if made_tail:
        tail_prog = tail_program(group, progs, dev, like, params_d, cache)
      if deferred and write:
        final_write = start_thread(
            lambda ts=ts, chunk=chunk, meta=meta: _write_checkpoint(run, group, chunk, dev.host(ts, m), meta))
      work.join()
      work = None
      env_steps, grad_steps = int(np.sum(counts["env_steps"])), int(np.sum(counts["grad_steps"]))
      d_steps = env_steps - steps0
      # The first chunk of a process includes compilation; rates and ETA use the later ones once there are any.
      if not first:
        steady_steps, steady_time = steady_steps + d_steps, steady_time + dt
      rate = steady_steps / steady_time if steady_time > 0 else d_steps / max(dt, 1e-9)
      prog = ChunkProgress(
          group=group.name, group_index=group_index, num_groups=num_groups, chunk=chunk, max_chunks=max_chunks,
          iteration=int(np.max(counts["iteration"])), env_steps=env_steps, budget=budget, grad_steps=grad_steps,
          episodes=int(np.sum(counts["episodes"])), chunk_env_steps=d_steps, chunk_grad_steps=grad_steps - grads0,
          chunk_seconds=dt, elapsed=time.time() - t_start, eta=eta_seconds(budget - env_steps, rate),
          compiled=first, models_finished=int(np.sum(done_models)), num_models=m, checkpointed=save,
          models_stepped=m if models is None else len(models),
          chunk_env_periods=(int(np.max(counts["iteration"])) - iters0) * (m if models is None else len(models))
          * sac.num_envs)
      if call_eta is not None:
        prog.call_eta = call_eta(prog)
      say(prog.line())
      first = False
      if deferred:
        final_prog = prog
      elif on_chunk is not None:
        on_chunk(prog)
    if tail_prog is not None:
      tail_prog.wait()  # a compile still running (a group that ended before its tail) finishes before the tests run
  except BaseException:
    # An error or interruption in the main thread: let the last chunk's files and the last checkpoint complete first
    # (a run whose first checkpoint is underway is then not taken for one without a checkpoint, run_sweep).
    for thread in (work, final_write):
      if thread is not None:
        with contextlib.suppress(Exception):
          thread.join()
    if progs.train_env.scene.host_physics:
      # The chunk dispatched ahead, and the tail program's compile, end first (model.Scene.host_physics).
      with contextlib.suppress(Exception):
        jax.block_until_ready(pending)
      if tail_prog is not None:
        with contextlib.suppress(Exception):
          tail_prog.wait()
    raise
  done_models = counts["env_steps"] >= model_budget
  unfinished = [f"{c}/seed{s}" for c, s, d in zip(group.model_configs, group.model_seeds, done_models) if not d]
  if unfinished:
    say(f"[{group_index}/{num_groups} {group.name}] WARNING: iteration cap reached ({max_chunks} chunks of "
        f"{chunk_iters} iterations) before {len(unfinished)} model(s) spent their budget: {unfinished[:6]}; their "
        "results use fewer policy steps (raise sac.max_iterations)")
  info = {"chunks": chunk, "iterations": int(np.max(counts["iteration"])),
          "env_steps": int(np.sum(counts["env_steps"])), "grad_steps": int(np.sum(counts["grad_steps"])),
          "episodes": int(np.sum(counts["episodes"])), "unfinished_models": unfinished,
          "train_seconds_this_process": time.time() - t_start,
          "env_steps_per_s": steady_steps / steady_time if steady_time > 0 else None,
          "devices": dev.count, "models_on_devices": dev.padded(m),
          "tail_models": 0 if tail_prog is None else tail_prog.size,
          "tail_chunks": 0 if tail_prog is None else tail_prog.chunks}
  if background:
    def finish(notify: bool = True) -> None:
      """Wait for the last checkpoint (re-raising its error), then report the last chunk to ``on_chunk``."""
      if final_write is not None:
        final_write.join()
      if notify and final_prog is not None and on_chunk is not None:
        on_chunk(final_prog)

    info["finish"] = finish
  return ts, chunk, info


class _Thread(threading.Thread):
  """A thread whose ``join`` re-raises the exception its target raised."""

  def __init__(self, target: Callable[[], None]):
    super().__init__(daemon=True)
    self._target_fn, self._error = target, None

  def run(self) -> None:
    try:
      self._target_fn()
    except BaseException as e:  # noqa: BLE001 -- handed to the joining thread
      self._error = e

  def join(self, timeout: float | None = None) -> None:
    super().join(timeout)
    if self._error is not None:
      raise self._error


def start_thread(target: Callable[[], None]) -> _Thread:
  t = _Thread(target)
  t.start()
  return t


def device_copy(tree):
  """A copy of ``tree``'s arrays in new device buffers (a later call that donates ``tree`` leaves it intact)."""
  return _copy_jit()(tree)


@functools.lru_cache(maxsize=1)
def _copy_jit():
  import jax
  import jax.numpy as jnp

  return jax.jit(lambda t: jax.tree_util.tree_map(jnp.copy, t))


def _write_checkpoint(run: RunDir, group: Group, chunk: int, host_ts, meta: dict) -> None:
  """Write chunk ``chunk``'s checkpoint of the host copy ``host_ts`` and prune the older ones."""
  from mjx_grasp import train

  train.save_checkpoint(run.checkpoint_path(group.name, chunk), host_ts, meta)
  run.prune_checkpoints(group.name)


def _counters(ts) -> dict[str, Any]:
  """The per-model counters of a (model-batched) TrainState that the host loop reads."""
  return {"env_steps": ts.env_steps, "grad_steps": ts.grad_steps, "episodes": ts.episodes,
          "iteration": ts.iteration}


def evaluate_group(group: Group, progs: Programs, ts, keys, params, cases, say: Callable[[str], None],
                   devices: Devices | None = None, fns=None) -> dict[str, np.ndarray]:
  """Test every model of a group on every case with its deterministic policy (one batch over models and cases).

  Args:
    group: the group.
    progs: its programs (built over ``devices.mesh``).
    ts: the trained state as ``train_group`` returns it (on the devices, padded).
    keys: (M, 2) model keys.
    params: EnvParams of the M models.
    cases: (N,) test cases, shared by every model (replicated on every device).
    say: receives progress lines.
    devices: where the models run (default: one device).
    fns: the test programs (``precompile_tests``; default: ``progs.eval_fns``, compiled at their first call).

  Returns:
    Columns of the group's test results: :data:`TEST_KEY_COLUMNS` then those of ``evaluate.records``, one row per
    (model, case), model-major; padding models are dropped.
  """
  import jax

  from mjx_grasp import evaluate

  dev = devices or Devices(devices=(jax.devices()[0],))
  m = group.num_models
  n_cases = int(np.shape(cases.mass)[0])
  eval_keys = _eval_keys(keys, n_cases)
  t0 = time.time()
  if progs.typed is None:
    with heartbeat(say, f"  testing {m} models x {n_cases} cases (the first period compiles)"):
      state = evaluate.run_keyed(progs.env, dev.replicate(cases), dev.put(eval_keys, m),
                                 policy_params=ts.policy_params, env_params=dev.put(params, m),
                                 fns=fns or progs.eval_fns, progress=say)
    out = dev.host(evaluate.outcomes(state), m)  # padding dropped
  else:
    # Each object type's cases on its own scene, with the keys they have in the batch of all cases.
    types = np.asarray(cases.object_type)
    parts = []
    for t, (env_t, fns_t) in enumerate(progs.typed):
      rows = np.flatnonzero(types == t)
      if rows.size == 0:
        continue
      with heartbeat(say, f"  testing {m} models x {rows.size} cases of object type {t}"):
        state = evaluate.run_keyed(env_t, dev.replicate(jax.tree_util.tree_map(lambda x: x[rows], cases)),
                                   dev.put(eval_keys[:, rows], m), policy_params=ts.policy_params,
                                   env_params=dev.put(params, m), fns=fns_t, progress=say)
      parts.append((rows, dev.host(evaluate.outcomes(state), m)))
    out = merge_case_columns(parts, n_cases)
  rec = evaluate.records(out)
  say(f"  tested {m} models x {n_cases} cases in {time.time() - t0:.0f} s")
  rep = lambda values: np.repeat(np.asarray(values), n_cases)
  cols = {"config": rep(group.model_configs), "reward": rep(group.model_rewards),
          "sensing": rep(group.model_sensings), "seed": rep(group.model_seeds)}
  cols.update(rec)
  return cols


def _eval_keys(keys, n_cases: int):
  """(M, n_cases, 2) test keys. A model's test keys derive from its own key, so its results do not depend on the
  other models in the batch."""
  import jax

  return jax.vmap(lambda k: model_eval_keys(k, n_cases))(keys)


def precompile_tests(progs: Programs, keys, params, cases, devices: Devices | None = None,
                     cache: ProgramCache | None = None):
  """The group's test programs compiled ahead of time for its shapes (``evaluate.Precompiled``; kept in ``cache``
  for later runs with the same shapes), or None where the test runs otherwise (several devices, or one scene per
  object type). Thread-safe: the sweep calls it in a thread while the group trains, so that the evaluation does not
  wait for its compile."""
  import jax

  from mjx_grasp import evaluate

  if (devices is not None and devices.mesh is not None) or progs.typed is not None:
    return None
  n_cases = int(np.shape(cases.mass)[0])
  keys_s = jax.eval_shape(lambda k: _eval_keys(k, n_cases), keys)
  policy_s = jax.eval_shape(jax.vmap(progs.fns.init), keys, params).policy_params
  # Like the jitted programs, a compile serves every later run with the same shapes that shares the cache.
  args = (keys_s, cases, policy_s, params)
  key = (id(progs.eval_fns), str(jax.tree_util.tree_structure(args)),
         tuple(map(str, jax.tree_util.tree_leaves(jax.eval_shape(lambda a: a, args)))))
  build = lambda: evaluate.Precompiled(progs.eval_fns, keys_s, cases, policy_s, params)
  return build() if cache is None else cache.get(("tests", *key), build)


def merge_case_columns(parts: Sequence[tuple[np.ndarray, Any]], n_cases: int) -> Any:
  """One (M, n_cases, ...) tree from trees of (M, len(rows), ...) holding the cases ``rows`` (which partition all)."""
  import jax

  def merge(*xs):
    first = np.asarray(xs[0])
    full = np.zeros(first.shape[:1] + (n_cases,) + first.shape[2:], first.dtype)
    for (rows, _), x in zip(parts, xs):
      full[:, rows] = np.asarray(x)
    return full

  return jax.tree_util.tree_map(merge, *[tree for _, tree in parts])
