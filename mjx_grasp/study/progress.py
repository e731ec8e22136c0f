"""Progress of a long call: a heartbeat for blocks that print nothing of their own, one chunk's progress line, and
the whole call's remaining time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
import time
from collections.abc import Callable, Sequence


def hms(seconds: float) -> str:
  """``seconds`` as H:MM:SS ("?" for a negative or non-finite number)."""
  if not math.isfinite(seconds) or seconds < 0:
    return "?"
  s = int(round(seconds))
  return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def eta_seconds(remaining: float, rate: float) -> float:
  """Seconds until ``remaining`` units are done at ``rate`` units per second; infinite (printed "?") while nothing
  has been measured to go (``rate`` 0, e.g. chunks of reset phases only), never a huge finite number."""
  return remaining / rate if rate > 0 and math.isfinite(rate) else math.inf


#: Seconds between two progress lines of a call that would otherwise print nothing (compilation, a long chunk).
HEARTBEAT_S = 30.0


@contextlib.contextmanager
def heartbeat(say: Callable[[str], None], label: str, every_s: float = HEARTBEAT_S):
  """Say ``label`` with the time elapsed every ``every_s`` seconds while the block runs: compiling a program and a
  long device call print nothing of their own."""
  stop, t0 = threading.Event(), time.time()

  def beat():
    while not stop.wait(every_s):
      say(f"{label}: {hms(time.time() - t0)} so far")

  thread = threading.Thread(target=beat, daemon=True)
  thread.start()
  try:
    yield
  finally:
    stop.set()
    thread.join()


@dataclasses.dataclass
class ChunkProgress:
  """What one chunk of a group's training did (handed to the progress callback).

  Attributes:
    group: group name.
    group_index: 1-based index of the group among the run's groups.
    num_groups: groups in the run.
    chunk: 1-based chunk index.
    max_chunks: the hard cap on chunks.
    iteration: iterations completed.
    env_steps: policy steps of all models so far.
    budget: policy-step budget of all models.
    grad_steps: gradient steps of all models so far.
    episodes: finished training episodes of all models so far.
    chunk_env_steps: policy steps of this chunk (all models).
    chunk_grad_steps: gradient steps of this chunk (all models).
    chunk_seconds: wall time of this chunk (compilation included for the first chunk of a process).
    elapsed: wall time of the group's training in this process.
    eta: estimated seconds until the group's models have spent their budgets.
    compiled: the chunk included compilation.
    models_finished: models that spent their budget.
    num_models: models in the group.
    checkpointed: a checkpoint of the group after this chunk was written (and is complete).
    models_stepped: models whose envs the chunk stepped: ``num_models``, or the tail program's size
      (:class:`TailProgram`) when it ran the chunk.
    chunk_env_periods: env periods the chunk simulated (its iterations x the envs it stepped; policy steps and
      reset phases alike).
    call_eta: estimated seconds until the whole call is done (training and testing of every group, analysis and,
      where the call renders, rendering; see :class:`CallEstimate`), or None.
  """

  group: str
  group_index: int
  num_groups: int
  chunk: int
  max_chunks: int
  iteration: int
  env_steps: int
  budget: int
  grad_steps: int
  episodes: int
  chunk_env_steps: int
  chunk_grad_steps: int
  chunk_seconds: float
  elapsed: float
  eta: float
  compiled: bool
  models_finished: int
  num_models: int
  checkpointed: bool = True
  models_stepped: int = 0
  chunk_env_periods: int = 0
  call_eta: float | None = None

  def __post_init__(self):
    if not self.models_stepped:
      self.models_stepped = self.num_models

  def line(self) -> str:
    """One progress line."""
    env_rate = self.chunk_env_steps / max(self.chunk_seconds, 1e-9)
    grad_rate = self.chunk_grad_steps / max(self.chunk_seconds, 1e-9)
    pct = 100.0 * self.env_steps / max(self.budget, 1)
    note = " (first chunk of this process: includes any compilation)" if self.compiled else ""
    if self.models_stepped != self.num_models:
      note += f" (tail program of {self.models_stepped} models)"
    return (f"[{self.group_index}/{self.num_groups} {self.group}] chunk {self.chunk} (cap {self.max_chunks}), "
            f"iter {self.iteration}: env steps {self.env_steps:,}/{self.budget:,} ({pct:.0f}%), "
            f"{env_rate:,.0f} env steps/s, {grad_rate:,.0f} grad steps/s{note}, "
            f"{self.episodes:,} episodes, {self.models_finished}/{self.num_models} models done, "
            f"elapsed {hms(self.elapsed)}, ETA {hms(self.eta)}" + (", checkpointed" if self.checkpointed else "")
            + (f"; whole call ETA ~{hms(self.call_eta)}" if self.call_eta is not None else ""))


#: Estimated seconds to render one example episode for report.md (simulation, frames and encoding): about what the
#: smoke run's six examples took on a 2-core CPU (5.7 min); a machine with more cores takes less.
RENDER_EXAMPLE_S = 60.0
#: Example episodes the report renders (a success and a failure per object type).
RENDER_EXAMPLES = 6
#: Estimated seconds of the analysis after the last test (tables, statistics, figures, report).
ANALYSIS_S = 30.0
#: How much faster the tests step env periods than training does (no learner; one batch of every model and case):
#: 3.5x in the full protocol on an H100 (Run 5: 82k against 23k periods/s) and 2.7x in the smoke run on a 2-core CPU
#: (compilation included).
TEST_RATE_FACTOR = 3.0


@dataclasses.dataclass
class CallEstimate:
  """The whole call's remaining time, from the training rate measured so far (what :attr:`ChunkProgress.call_eta`
  shows).

  Testing is estimated at :data:`TEST_RATE_FACTOR` times the training's env-period rate (every test episode runs
  ``Schedule.max_periods`` periods), later groups' training at the current group's policy-step rate, analysis and
  rendering by the constants :data:`ANALYSIS_S` and :data:`RENDER_EXAMPLE_S`.

  Attributes:
    test_periods: env periods of every group's tests, ``{group: models x cases x max_periods}``.
    budgets: policy-step budget of every group (all its models), ``{group: steps}``.
    after_s: seconds of work after the sweep (rendering), estimated by the caller.
  """

  test_periods: dict[str, int]
  budgets: dict[str, int]
  after_s: float = 0.0
  _periods: int = 0
  _steps: int = 0
  _seconds: float = 0.0

  def remaining(self, prog: ChunkProgress, groups_done: Sequence[str]) -> float | None:
    """Seconds left after chunk ``prog`` of the current group (``groups_done``: groups trained and tested); None
    until a chunk without compilation has run."""
    if not prog.compiled and prog.chunk_env_periods:
      self._periods += prog.chunk_env_periods
      self._steps += prog.chunk_env_steps
      self._seconds += prog.chunk_seconds
    if self._seconds <= 0 or self._periods <= 0:
      return None
    period_rate = TEST_RATE_FACTOR * self._periods / self._seconds  # of the tests
    step_rate = max(self._steps, 1) / self._seconds
    left = prog.eta + self.test_periods.get(prog.group, 0) / period_rate
    for g in self.budgets:
      if g != prog.group and g not in groups_done:
        left += self.budgets[g] / step_rate + self.test_periods.get(g, 0) / period_rate
    return left + ANALYSIS_S + self.after_s
