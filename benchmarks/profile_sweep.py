"""Where a training iteration of the sweep spends its device time: a profile of steady iterations, in one run.

    python -m benchmarks.profile_sweep --out DIR [--sweep-args "--seeds 40 --set sim.impl=warp"] [--iters 10]
                                       [--warmup 4] [--set KEY=VALUE ...] [--variant no_learn ...]
                                       [--no-trace] [--callback-times]

1. Builds the sweep's programs for its first group (by default the paper preset's 7 configurations x 40 seeds: 280
   models, 8,960 envs, exactly as ``mjx_grasp.sweep`` trains them) and compiles its training chunk of ``--iters`` iterations
   once (``jit(...).lower(...).compile()``, so the optimized HLO that labels the profile is the one that runs).
2. Runs ``--warmup`` chunks (so episodes and reset phases reach their steady mix), then times ``--repeats`` chunks
   without the profiler: seconds per iteration, env periods/s.
3. Runs one more chunk under ``jax.profiler.trace`` and reads the trace back (``jax.profiler.ProfileData``): every
   device kernel's time is attributed to the innermost of the project's name scopes on the HLO instruction that
   launched it (``env.physics``, ``env.sensing``, ``env.metrics``, ``env.retry_reset``, ``rollout.reset``,
   ``train.act``, ``train.replay``, ``train.learn``; instructions outside them are ``other``). Also reported: the
   device's busy time (union of kernel intervals) against the traced wall time, so idle gaps (launch latency, host
   synchronisation) show as ``idle``, and kernels per iteration by part.
4. ``--variant NAME`` (repeatable) times the same chunk under other settings in the same run, each with its own
   compile: ``no_learn`` (``sac.grad_steps_per_iter=0``: the learner's share), ``resets_cap`` (at most 4 resets per
   model and iteration, ``sac.resets_per_step=4``: the share of computing a reset for every env in every
   iteration), or any ``KEY=VALUE[;KEY=VALUE]`` of config overrides. Every variant is config overrides: the
   chunk's programs are built from the config alone.

5. ``--callback-times`` times MuJoCo Warp's host side in one extra untraced chunk: every call of
   Warp's JAX FFI callback (one per physics step under ``sim.impl=warp``) is timed on the host (its entry and exit),
   so the JSON says how long the host spends inside the callbacks per iteration and how long it waits between them.

Writes DIR/profile_sweep.json (the raw trace under DIR/trace, the optimized HLO in DIR/hlo.txt.gz) and prints a table. Times are device kernel time per
iteration; they sum to the busy time, and busy plus idle is the wall time of the traced chunk.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import re
import shlex
import time
from pathlib import Path

import jax
import numpy as np

from benchmarks.common import device_info, write_json
from mjx_grasp import env as env_lib
from mjx_grasp import rollout
from mjx_grasp import sweep as sweep_lib
from mjx_grasp.study import driver
from mjx_grasp import train as train_lib

#: The project's name scopes, innermost match wins (an ``env.metrics`` op inside ``env.physics`` is metrics).
SCOPES = (env_lib.SCOPE_PHYSICS, env_lib.SCOPE_SENSING, env_lib.SCOPE_METRICS, env_lib.SCOPE_RETRY,
          rollout.SCOPE_RESET, train_lib.SCOPE_ACT, train_lib.SCOPE_REPLAY, train_lib.SCOPE_LEARN)

_SCOPE_RE = re.compile("|".join(re.escape(x) + r"(?![\w.])" for x in SCOPES))

VARIANTS = {"no_learn": ("sac.grad_steps_per_iter=0",), "resets_cap": ("sac.resets_per_step=4",)}

_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_COMP = re.compile(r"^\s*(?:ENTRY\s+)?%?([\w.\-]+)\s*\(.*\)\s*->.*\{\s*$")
_OP_NAME = re.compile(r"metadata=\{[^}]*op_name=\"([^\"]*)\"")
_CALLS = re.compile(r"(?:calls|body|to_apply)=%?([\w.\-]+)")


def hlo_scopes(hlo_text: str) -> dict[str, str]:
  """HLO instruction name -> the innermost project scope of its metadata's op_name ('other' when none).

  Instructions that passes created without metadata take the scope of the computation they call (a fusion: the
  most common scope inside it), else that of the nearest instruction before them in their computation that has
  one (HLO text lists a computation's instructions in dependency order).
  """
  comps: dict[str, list[tuple[str, str | None, str | None]]] = {}
  current = None
  for line in hlo_text.splitlines():
    c = _COMP.match(line)
    if c and "=" not in line.split("(")[0]:
      current = comps.setdefault(c.group(1), [])
      continue
    m = _INSTR.match(line)
    if m and current is not None:
      op = _OP_NAME.search(m.group(2))
      calls = _CALLS.search(m.group(2))
      current.append((m.group(1), scope_of(op.group(1)) if op else None, calls.group(1) if calls else None))
  comp_scope = {}
  for name, instrs in comps.items():
    counts = collections.Counter(sc for _, sc, _ in instrs if sc is not None)
    comp_scope[name] = counts.most_common(1)[0][0] if counts else None
  out = {}
  for instrs in comps.values():
    last = None
    pending = []
    for name, sc, calls in instrs:
      if sc is None and calls is not None:
        sc = comp_scope.get(calls)
      if sc is None:
        if last is None:
          pending.append(name)
        else:
          out[name] = last
        continue
      out[name] = last = sc
      for p_name in pending:
        out[p_name] = sc
      pending = []
    for p_name in pending:
      out[p_name] = "other"
  return out


def kernel_scopes(scopes_of: dict[str, str]) -> dict[str, str]:
  """Kernel name -> scope, for kernels whose trace events name no instruction of their own.

  Inside an XLA command buffer (a CUDA graph of several instructions) a kernel's event names the command buffer
  (``hlo_op`` ``command_buffer_761``), not its instruction; the kernel itself is named after its instruction, with
  the characters a symbol cannot hold (``.`` and ``-``) written as ``_`` (``loop_add_fusion.4`` runs as
  ``loop_add_fusion_4``). Names that two instructions of different scopes would share are left out.
  """
  out: dict[str, str | None] = {}
  for name, scope in scopes_of.items():
    k = re.sub(r"[.\-]", "_", name)
    out[k] = scope if out.get(k, scope) == scope else None
  return {k: v for k, v in out.items() if v is not None}


def event_scope(hlo_op: str | None, kernel: str, scopes_of: dict[str, str], by_kernel: dict[str, str]
                ) -> tuple[str | None, bool]:
  """(scope of a kernel event or None, whether it was found through the kernel's name): its instruction's scope,
  else (an instruction the HLO does not list, such as a command buffer) the scope of the instruction its kernel is
  named after."""
  if hlo_op is not None and str(hlo_op) in scopes_of:
    return scopes_of[str(hlo_op)], False
  scope = by_kernel.get(kernel)
  return scope, scope is not None


def scope_of(op_name: str) -> str:
  """The innermost project scope in an op_name path (components may wrap it, as in ``vmap(vmap(env.physics))``)."""
  for part in reversed(op_name.split("/")):
    found = _SCOPE_RE.findall(part)
    if found:
      return found[-1]
  return "other"


def _stat(ev, names):
  for k, v in ev.stats:
    if k in names:
      return v
  return None


def _union_ns(intervals: list[tuple[float, float]]) -> float:
  busy, end = 0.0, -np.inf
  for s, e in sorted(intervals):
    if e <= end:
      continue
    busy += e - max(s, end)
    end = e
  return busy


def read_trace(trace_dir: str, scopes_of: dict[str, str]) -> dict:
  """Device time by scope (and by kernel name) of the one trace under ``trace_dir``."""
  paths = sorted(glob.glob(f"{trace_dir}/**/*.xplane.pb", recursive=True))
  if not paths:
    raise RuntimeError(f"no trace under {trace_dir}")
  data = jax.profiler.ProfileData.from_file(paths[-1])
  by_scope, count_scope = collections.Counter(), collections.Counter()
  by_kernel, count_kernel = collections.Counter(), collections.Counter()
  by_scope_kernel, count_scope_kernel = collections.Counter(), collections.Counter()
  intervals, unmatched, samples, labels = [], collections.Counter(), [], []
  by_kernel_name = kernel_scopes(scopes_of)
  via_kernel_ns = 0.0
  # Device kernels on an accelerator; on a CPU the thunks on the host's threads (hlo_op set), loops and calls apart
  # (their events enclose their bodies').
  device = [p for p in data.planes if p.name.startswith("/device:")]
  host_only = not device
  planes = []
  for plane in device or [p for p in data.planes if p.name == "/host:CPU"]:
    planes.append(plane.name)
    for line in plane.lines:
      lname = line.name or ""
      # Aggregate lines ("XLA Ops", "XLA Modules", "Steps") repeat the kernels' time; count the streams only.
      if lname in ("XLA Ops", "XLA Modules", "Steps", "Framework Ops", "Framework Name Scope", "Source code",
                   "Launch Stats", "XLA TraceMe"):
        continue
      for ev in line.events:
        dur = float(ev.duration_ns)
        if dur <= 0:
          continue
        hlo_op = _stat(ev, ("hlo_op",))
        if host_only and (hlo_op is None or re.match(r"(while|conditional|call)\b", str(hlo_op))):
          continue
        scope, via_kernel = event_scope(hlo_op, ev.name, scopes_of, by_kernel_name)
        via_kernel_ns += dur if via_kernel else 0.0
        if scope is None:
          unmatched[str(hlo_op)] += dur
          scope = "unattributed"
        if len(samples) < 20:
          samples.append({"line": lname, "name": ev.name, "dur_ns": dur, "stats": {k: str(v) for k, v in ev.stats}})
        by_scope[scope] += dur
        count_scope[scope] += 1
        by_kernel[ev.name] += dur
        count_kernel[ev.name] += 1
        by_scope_kernel[(scope, ev.name)] += dur
        count_scope_kernel[(scope, ev.name)] += 1
        intervals.append((float(ev.start_ns), float(ev.start_ns) + dur))
        labels.append((scope, ev.name))
  if not intervals:
    raise RuntimeError(f"the trace {paths[-1]} holds no device events (planes: {[p.name for p in data.planes]})")
  span = max(e for _, e in intervals) - min(s for s, _ in intervals)
  return {"trace": paths[-1], "planes": planes, "host_only": host_only, "span_ns": span, "busy_ns": _union_ns(intervals),
          "kernel_ns_by_scope": dict(by_scope), "kernels_by_scope": dict(count_scope),
          "top_kernels": [{"name": k, "ns": v, "count": count_kernel[k]} for k, v in by_kernel.most_common(40)],
          "top_kernels_by_scope": {
              sc: [{"name": k, "ns": v, "count": count_scope_kernel[(sc, k)]}
                   for (s2, k), v in by_scope_kernel.most_common() if s2 == sc][:12]
              for sc in by_scope},
          "unmatched_hlo_ops": [{"hlo_op": k, "ns": v} for k, v in unmatched.most_common(20)],
          "attributed_by_kernel_name_ns": via_kernel_ns,
          "gaps": idle_gaps(intervals, labels),
          "host_events": host_events(data),
          "event_samples": samples}


#: Upper edges (ns) of the idle-gap histogram's bins.
GAP_BINS_NS = (2e3, 10e3, 50e3, 200e3, 1e6, 5e6, np.inf)


def idle_gaps(intervals: list[tuple[float, float]], labels: list[tuple[str, str]]) -> dict:
  """Where the device waits: every gap between busy stretches (the union of kernel intervals), binned by length and
  attributed to the kernel that ends it (its scope and name: what the device waited to start)."""
  order = np.argsort([s for s, _ in intervals], kind="stable")
  by_scope, by_kernel, count_kernel = collections.Counter(), collections.Counter(), collections.Counter()
  bins_ns, bins_n = [0.0] * len(GAP_BINS_NS), [0] * len(GAP_BINS_NS)
  end = None
  for i in order:
    s, e = intervals[i]
    if end is not None and s > end:
      gap = s - end
      scope, name = labels[i]
      by_scope[scope] += gap
      by_kernel[(scope, name)] += gap
      count_kernel[(scope, name)] += 1
      b = next(j for j, edge in enumerate(GAP_BINS_NS) if gap <= edge)
      bins_ns[b] += gap
      bins_n[b] += 1
    end = e if end is None else max(end, e)
  return {"ns_by_next_scope": dict(by_scope),
          "bins": [{"up_to_ns": None if not np.isfinite(edge) else edge, "count": n, "ns": t}
                   for edge, n, t in zip(GAP_BINS_NS, bins_n, bins_ns)],
          "top_next_kernels": [{"scope": sc, "name": k, "ns": v, "count": count_kernel[(sc, k)]}
                               for (sc, k), v in by_kernel.most_common(25)]}


def host_events(data, top: int = 30) -> list[dict]:
  """The host threads' trace events (XLA's thunks, the Python callbacks of MuJoCo Warp's calls), total time by name
  and thread line, the longest first."""
  total, count = collections.Counter(), collections.Counter()
  for plane in data.planes:
    if not plane.name.startswith("/host:"):
      continue
    for line in plane.lines:
      for ev in line.events:
        key = (line.name or "", ev.name)
        total[key] += float(ev.duration_ns)
        count[key] += 1
  return [{"line": ln, "name": nm, "ns": v, "count": count[(ln, nm)]} for (ln, nm), v in total.most_common(top)]


class Chunk:
  """The compiled training chunk (``iters`` iterations) of a sweep's first group, and a state to run it on.

  Args:
    sweep_argv: ``mjx_grasp.sweep`` options; the group, its models' keys and parameters are the sweep's own.
    overrides: more ``KEY=VALUE`` config overrides, applied after the sweep's.
    iters: iterations per chunk.
  """

  def __init__(self, sweep_argv, overrides, iters):
    spec = sweep_lib.spec_from_args(sweep_lib.build_parser().parse_args(list(sweep_argv)))
    overrides = (*spec.overrides, *overrides)
    cfgs = {n: sweep_lib.build_config(n, overrides, spec.study) for n in spec.configs}
    self.group = g = sweep_lib.make_groups(cfgs, spec.seeds, spec.shared_sensing)[0]
    progs = sweep_lib.ProgramCache().programs(g.cfg, None, num_models=g.num_models, num_cases=None)
    # MuJoCo Warp's kernels build in a child process while the chunk compiles, as the sweep does.
    kernels = driver.start_warp_kernels(progs)
    self.keys = sweep_lib.model_keys(spec.base_seed, g.model_seeds)
    self.params = sweep_lib.group_params(g)
    self.iters = iters
    self.num_envs = g.num_models * g.cfg.sac.num_envs
    self.physics_steps_per_period = progs.env.schedule.ticks_per_step * progs.env.substeps
    t0 = time.perf_counter()
    self.state = jax.block_until_ready(progs.batched.init(self.keys, self.params))
    self.init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    self.compiled = progs.batched.run_chunk.lower(self.state, iters, self.params).compile()
    self.compile_s = time.perf_counter() - t0
    self.kernels = None
    if kernels is not None:
      report = kernels.wait()
      self.kernels = report.line() if report is not None else f"the kernel build failed: {kernels.error}"

  def run(self):
    """One chunk; returns (seconds, iterations run, policy steps)."""
    steps0 = int(np.sum(np.asarray(self.state.env_steps)))
    t0 = time.perf_counter()
    self.state, log = self.compiled(self.state, self.params)
    jax.block_until_ready(self.state)
    wall = time.perf_counter() - t0
    ran = int(np.sum(np.any(np.asarray(log.active), axis=(0, 2))))
    if ran < self.iters:
      raise SystemExit(f"the models spent their budget after {ran} of a chunk's {self.iters} iterations, so the "
                       "chunks measured are not steady; use fewer --warmup/--repeats/--iters, or more --steps in "
                       "--sweep-args")
    return wall, ran, int(np.sum(np.asarray(self.state.env_steps))) - steps0


class CallbackClock:
  """Host timestamps of Warp's JAX FFI callbacks (``warp._src.jax.ffi.FfiCallable.ffi_callback``, through which
  MuJoCo Warp's ``step`` runs under JAX): installed before any callable exists (Warp binds the method when it
  registers a callable), recording only while ``on``."""

  def __init__(self):
    self.on = False
    self.events: list[tuple[float, float]] = []
    self.callables: dict[int, object] = {}  # the Warp callables that ran while on, by id

  def graphs(self) -> int:
    """CUDA graphs held by the callables that ran while on: Warp's callable captures one per distinct set of
    buffer addresses (``FfiCallable.captures``), so this counts the distinct graphs the chunk launches in turn."""
    return sum(len(getattr(c, "captures", None) or ()) for c in self.callables.values())

  def install(self) -> bool:
    """Wrap the callback; False where Warp (or that class) is missing."""
    try:
      from warp._src.jax import ffi as warp_ffi  # pylint: disable=import-outside-toplevel
    except ImportError:
      return False
    cls = getattr(warp_ffi, "FfiCallable", None)
    if cls is None:
      return False
    if hasattr(cls.ffi_callback, "clock"):  # wrapped already: record into this clock from now on
      cls.ffi_callback.clock = self
      return True
    inner = cls.ffi_callback

    def clocked(self_, call_frame, platform):
      clock = clocked.clock
      if not clock.on:
        return inner(self_, call_frame, platform)
      clock.callables.setdefault(id(self_), self_)
      t0 = time.perf_counter()
      try:
        return inner(self_, call_frame, platform)
      finally:
        clock.events.append((t0, time.perf_counter()))

    clocked.clock = self
    cls.ffi_callback = clocked
    return True

  @staticmethod
  def summary(events: list[tuple[float, float]], iterations: int) -> dict:
    """Calls per iteration, host ms inside the callbacks (per call: mean, median, p90; per iteration: total) and the
    host's time between one callback's exit and the next one's entry (median, p90, max; and per iteration the count
    and sum of those over 1 ms)."""
    n = max(iterations, 1)
    if not events:
      return {"calls": 0, "calls_per_iteration": 0.0}
    ev = np.asarray(sorted(events), np.float64)
    inside = (ev[:, 1] - ev[:, 0]) * 1e3
    between = (ev[1:, 0] - ev[:-1, 1]) * 1e3 if len(ev) > 1 else np.zeros(0)
    long = between[between > 1.0]
    pct = lambda x, q: float(np.percentile(x, q)) if len(x) else 0.0
    return {"calls": int(len(ev)), "calls_per_iteration": len(ev) / n,
            "inside_ms_mean": float(inside.mean()), "inside_ms_median": pct(inside, 50),
            "inside_ms_p90": pct(inside, 90), "inside_ms_per_iteration": float(inside.sum()) / n,
            "between_ms_median": pct(between, 50), "between_ms_p90": pct(between, 90),
            "between_ms_max": float(between.max()) if len(between) else 0.0,
            "between_over_1ms_per_iteration": len(long) / n, "between_over_1ms_ms_per_iteration": float(long.sum()) / n}


def timed_chunks(chunk: Chunk, warmup: int, repeats: int, say) -> dict:
  for i in range(warmup):
    wall, ran, _ = chunk.run()
    say(f"  warm-up chunk {i + 1}/{warmup}: {wall:.2f} s for {ran} iterations")
  walls, iters, steps = [], 0, 0
  for _ in range(repeats):
    wall, ran, s = chunk.run()
    walls.append(wall / max(ran, 1))
    iters += ran
    steps += s
  per_iter = float(np.median(walls))
  return {"s_per_iteration": per_iter, "s_per_iteration_all": walls,
          "env_periods_per_s": chunk.num_envs / per_iter,
          "physics_steps_per_s": chunk.num_envs * chunk.physics_steps_per_period / per_iter,
          "acting_fraction": steps / max(iters * chunk.num_envs, 1),
          "compile_s": chunk.compile_s}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True)
  p.add_argument("--sweep-args", default="--seeds 40",
                 help="mjx_grasp.sweep options that choose the group (its first group is profiled)")
  p.add_argument("--iters", type=int, default=10, help="iterations per chunk (timed and traced)")
  p.add_argument("--warmup", type=int, default=4, help="chunks run before timing")
  p.add_argument("--repeats", type=int, default=2, help="timed chunks")
  p.add_argument("--set", action="append", default=[], help="KEY=VALUE config overrides, e.g. sim.impl=warp")
  p.add_argument("--no-trace", action="store_true", help="time the chunks only (no profile)")
  p.add_argument("--callback-times", action="store_true",
                 help="also time MuJoCo Warp's JAX FFI callbacks on the host in one more untraced chunk")
  p.add_argument("--variant", action="append", default=[],
                 help=f"also time: {', '.join(VARIANTS)}, or 'KEY=VALUE[;KEY=VALUE]' overrides (repeatable)")
  args = p.parse_args(argv)
  for v in args.variant:
    if v not in VARIANTS and not all("=" in part for part in v.split(";") if part):
      p.error(f"--variant {v!r}: not one of {', '.join(VARIANTS)}, nor KEY=VALUE[;KEY=VALUE] config overrides")
  sweep_argv = shlex.split(args.sweep_args)
  info = device_info()
  print(info, flush=True)
  say = lambda s: print(s, flush=True)
  out = {"info": info, "sweep_args": args.sweep_args, "iters": args.iters, "overrides": args.set}
  clock = CallbackClock()
  if args.callback_times and not clock.install():
    p.error("--callback-times needs MuJoCo Warp (warp-lang)")

  chunk = Chunk(sweep_argv, args.set, args.iters)
  out.update(models=chunk.group.num_models, envs=chunk.num_envs, init_s=chunk.init_s,
             physics_steps_per_period=chunk.physics_steps_per_period)
  out.update(kernels=chunk.kernels)
  say(f"{chunk.group.num_models} models, {chunk.num_envs} envs; compile {chunk.compile_s:.1f} s"
      + (f"; {chunk.kernels}" if chunk.kernels else ""))
  out["timing"] = timed_chunks(chunk, args.warmup, args.repeats, say)
  t = out["timing"]
  say(f"steady: {t['s_per_iteration'] * 1e3:.1f} ms per iteration, {t['env_periods_per_s']:,.0f} env periods/s, "
      f"acting fraction {t['acting_fraction']:.2f}")
  write_json(args.out, "profile_sweep.json", out)
  if args.callback_times:
    clock.events.clear()
    clock.on = True
    wall, ran, _ = chunk.run()
    clock.on = False
    cb = out["callbacks"] = {"wall_s": wall, "iterations": ran, "graphs": clock.graphs(),
                             **CallbackClock.summary(clock.events, ran)}
    write_json(args.out, "profile_sweep.json", out)
    if cb["calls"]:
      say(f"Warp callbacks: {cb['calls_per_iteration']:.0f} per iteration, {cb['inside_ms_median']:.3f} ms each "
          f"(median; p90 {cb['inside_ms_p90']:.3f}), {cb['inside_ms_per_iteration']:.1f} ms per iteration inside; "
          f"between calls median {cb['between_ms_median']:.3f} ms, p90 {cb['between_ms_p90']:.3f}, "
          f"{cb['between_over_1ms_per_iteration']:.0f} gaps over 1 ms per iteration "
          f"({cb['between_over_1ms_ms_per_iteration']:.1f} ms); {cb['graphs']} distinct CUDA graphs; "
          f"chunk {wall / max(ran, 1) * 1e3:.1f} ms per iteration")
    else:
      say("Warp callbacks: none ran (the physics is not MuJoCo Warp)")

  if args.no_trace:
    return _variants(args, sweep_argv, out, t, say)
  hlo_text = chunk.compiled.as_text()
  with gzip.open(Path(args.out) / "hlo.txt.gz", "wt") as f:
    f.write(hlo_text)
  scopes_of = hlo_scopes(hlo_text)
  trace_dir = str(Path(args.out) / "trace")
  with jax.profiler.trace(trace_dir):
    wall, ran, _ = chunk.run()
  prof = read_trace(trace_dir, scopes_of)
  prof.update(traced_wall_s=wall, traced_iterations=ran, hlo_instructions=len(scopes_of))
  out["profile"] = prof
  write_json(args.out, "profile_sweep.json", out)

  n = max(ran, 1)
  rows = sorted(prof["kernel_ns_by_scope"].items(), key=lambda kv: -kv[1])
  span = prof["span_ns"]
  say(f"\ntraced chunk: {wall:.2f} s wall for {ran} iterations ({wall / n * 1e3:.1f} ms each under the profiler); "
      f"device span {span / n / 1e6:.1f} ms, busy {prof['busy_ns'] / n / 1e6:.1f} ms per iteration")
  say("| part | device ms per iteration | share of span | kernels per iteration |\n|---|---|---|---|")
  for k, v in rows:
    say(f"| {k} | {v / n / 1e6:.2f} | {v / span:.1%} | {prof['kernels_by_scope'][k] / n:,.0f} |")
  say(f"| idle (span - busy) | {(span - prof['busy_ns']) / n / 1e6:.2f} | {(span - prof['busy_ns']) / span:.1%} | |")
  say("top kernels: " + "; ".join(f"{k['name'][:60]} {k['ns'] / n / 1e6:.2f} ms x{k['count'] / n:.0f}"
                                  for k in prof["top_kernels"][:12]))
  gaps = prof["gaps"]
  say("idle gaps by length: " + "; ".join(
      f"{'<= %g us' % (b['up_to_ns'] / 1e3) if b['up_to_ns'] else 'longer'}: {b['count'] / n:,.0f} per iteration, "
      f"{b['ns'] / n / 1e6:.2f} ms" for b in gaps["bins"]))
  say("idle before (scope): " + "; ".join(f"{k} {v / n / 1e6:.2f} ms" for k, v in
                                          sorted(gaps["ns_by_next_scope"].items(), key=lambda kv: -kv[1])))
  say("idle before (kernel): " + "; ".join(f"{g['scope']}:{g['name'][:50]} {g['ns'] / n / 1e6:.2f} ms "
                                           f"x{g['count'] / n:.0f}" for g in gaps["top_next_kernels"][:10]))
  say("host events: " + "; ".join(f"{h['line'][:30]}:{h['name'][:50]} {h['ns'] / n / 1e6:.2f} ms x{h['count'] / n:.0f}"
                                  for h in prof["host_events"][:15]))

  return _variants(args, sweep_argv, out, t, say)


def _variants(args, sweep_argv, out, t, say) -> int:
  """Time each ``--variant`` in the same process (each with its own compile)."""
  out["variants"] = {}
  for v in args.variant:
    overrides = list(VARIANTS.get(v, tuple(s for s in v.split(";") if s)))
    c = Chunk(sweep_argv, args.set + overrides, args.iters)
    out["variants"][v] = {"overrides": overrides, **timed_chunks(c, args.warmup, args.repeats, say)}
    r = out["variants"][v]
    say(f"variant {v} ({'; '.join(r['overrides'])}): {r['s_per_iteration'] * 1e3:.1f} ms per iteration "
        f"(full: {t['s_per_iteration'] * 1e3:.1f}), compile {r['compile_s']:.1f} s")
    write_json(args.out, "profile_sweep.json", out)
    del c
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
