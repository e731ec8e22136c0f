"""benchmarks.profile_sweep's attribution of a trace's kernels to the project's name scopes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from benchmarks import profile_sweep as ps
from mjx_grasp import env as env_lib
from mjx_grasp import train as train_lib


def test_scope_of_takes_the_innermost_project_scope():
  assert ps.scope_of("jit(run_chunk)/while/body/vmap(vmap(env.retry_reset))/forward/solve/mul") == "env.retry_reset"
  assert ps.scope_of("jit(f)/env.physics/step/vmap(env.metrics)/dot_general") == "env.metrics"
  assert ps.scope_of("jit(f)/vmap(train.act)/tanh") == "train.act"
  assert ps.scope_of("jit(f)/env.physics_extra/add") == "other"  # a longer name is not the scope
  assert ps.scope_of("jit(f)/while/body/add") == "other"


def test_trace_time_lands_in_its_scopes(tmp_path):
  def f(x):
    with jax.named_scope(env_lib.SCOPE_PHYSICS):
      y = jnp.sin(x) @ x
    with jax.named_scope(train_lib.SCOPE_LEARN):
      z = jnp.tanh(y @ y).sum(0)
    return z

  x = jnp.ones((256, 256))
  compiled = jax.jit(f).lower(x).compile()
  scopes = ps.hlo_scopes(compiled.as_text())
  assert set(scopes.values()) >= {env_lib.SCOPE_PHYSICS, train_lib.SCOPE_LEARN}
  compiled(x).block_until_ready()
  with jax.profiler.trace(str(tmp_path)):
    for _ in range(3):
      compiled(x).block_until_ready()
  prof = ps.read_trace(str(tmp_path), scopes)
  by = prof["kernel_ns_by_scope"]
  assert by.get(env_lib.SCOPE_PHYSICS, 0) > 0 and by.get(train_lib.SCOPE_LEARN, 0) > 0
  assert "unattributed" not in by
  assert 0 < prof["busy_ns"] <= prof["span_ns"]


HLO = """HloModule jit_run_chunk

%fused_learn (p0: f32[8]) -> f32[8] {
  %p0 = f32[8]{0} parameter(0)
  ROOT %tanh.1 = f32[8]{0} tanh(f32[8]{0} %p0), metadata={op_name="jit(f)/while/body/vmap(train.learn)/tanh"}
}

ENTRY %main (x: f32[8]) -> f32[8] {
  %x = f32[8]{0} parameter(0)
  %sine.2 = f32[8]{0} sine(f32[8]{0} %x), metadata={op_name="jit(f)/while/body/vmap(env.physics)/sin"}
  ROOT %loop_tanh_fusion.4 = f32[8]{0} fusion(f32[8]{0} %sine.2), kind=kLoop, calls=%fused_learn
}
"""


def test_kernels_inside_a_command_buffer_take_their_instruction_scope():
  scopes = ps.hlo_scopes(HLO)
  assert scopes["loop_tanh_fusion.4"] == train_lib.SCOPE_LEARN and scopes["sine.2"] == env_lib.SCOPE_PHYSICS
  by_kernel = ps.kernel_scopes(scopes)
  # An event of a command buffer names the buffer; its kernel is named after the instruction ("." written "_").
  assert ps.event_scope("command_buffer_761", "loop_tanh_fusion_4", scopes, by_kernel) == (train_lib.SCOPE_LEARN, True)
  assert ps.event_scope("sine.2", "sine_2", scopes, by_kernel) == (env_lib.SCOPE_PHYSICS, False)
  assert ps.event_scope("command_buffer_761", "sm90_xmma_gemm_f32", scopes, by_kernel) == (None, False)
  # A kernel name that two instructions of different scopes would share is not guessed.
  clash = ps.kernel_scopes({"fusion.1": env_lib.SCOPE_PHYSICS, "fusion_1": train_lib.SCOPE_LEARN})
  assert "fusion_1" not in clash


def test_idle_gaps_are_binned_and_charged_to_the_kernel_that_ends_them():
  # Busy [0, 10) and [5, 20) overlap; then a 30 us gap before a physics kernel, a 2 ms gap before a learner kernel.
  intervals = [(0.0, 10.0), (5.0, 20.0), (30_020.0, 30_100.0), (2_030_100.0, 2_030_200.0)]
  labels = [("other", "a"), ("other", "b"), ("env.physics", "ccd"), ("train.learn", "gemm")]
  gaps = ps.idle_gaps(intervals, labels)
  assert gaps["ns_by_next_scope"] == {"env.physics": 30_000.0, "train.learn": 2_000_000.0}
  counts = {b["up_to_ns"]: b["count"] for b in gaps["bins"]}
  assert counts[50e3] == 1 and counts[5e6] == 1 and sum(counts.values()) == 2
  assert gaps["top_next_kernels"][0] == {"scope": "train.learn", "name": "gemm", "ns": 2_000_000.0, "count": 1}


def test_callback_clock_summary_of_hand_built_calls():
  clock = ps.CallbackClock
  # Inside: 1.0, 1.0 and 0.5 ms; between: 0.5 and 2.0 ms.
  s = clock.summary([(0.0045, 0.0050), (0.0, 0.001), (0.0015, 0.0025)], 1)
  assert s["calls"] == 3 and s["calls_per_iteration"] == 3
  assert s["inside_ms_per_iteration"] == pytest.approx(2.5) and s["inside_ms_median"] == pytest.approx(1.0)
  assert s["between_ms_max"] == pytest.approx(2.0) and s["between_ms_median"] == pytest.approx(1.25)
  assert s["between_over_1ms_per_iteration"] == 1 and s["between_over_1ms_ms_per_iteration"] == pytest.approx(2.0)
  assert clock.summary([(0.0, 0.002)] * 4, 2)["calls_per_iteration"] == 2
  assert clock.summary([], 3) == {"calls": 0, "calls_per_iteration": 0.0}


def test_callback_clock_wraps_warps_callback_once_and_records_only_while_on(monkeypatch):
  warp_ffi = pytest.importorskip("warp._src.jax.ffi")
  seen = []

  class Callable:
    def ffi_callback(self, call_frame, platform):
      seen.append((call_frame, platform))
      return "result"

  monkeypatch.setattr(warp_ffi, "FfiCallable", Callable)
  clock = ps.CallbackClock()
  assert clock.install() and clock.install()  # a second install leaves the one wrapper
  f = Callable()
  assert f.ffi_callback(1, 2) == "result" and clock.events == []
  clock.on = True
  assert f.ffi_callback(3, 4) == "result" and len(clock.events) == 1
  t0, t1 = clock.events[0]
  assert t1 >= t0 and seen == [(1, 2), (3, 4)]
  other = ps.CallbackClock()  # a later clock takes over the one wrapper
  assert other.install()
  other.on = True
  assert f.ffi_callback(5, 6) == "result" and len(other.events) == 1 and len(clock.events) == 1
  assert seen[-1] == (5, 6)
  # The distinct graphs are those the callables that ran while on hold (one per set of buffer addresses).
  f.captures = {"a": 1, "b": 2}
  g = Callable()
  g.captures = {"c": 3}
  assert other.graphs() == 2 and clock.graphs() == 2  # each clock saw f only
  assert g.ffi_callback(7, 8) == "result" and other.graphs() == 3
