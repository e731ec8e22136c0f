"""The pool that serves MuJoCo Warp's per-step scratch arrays (``sim.warp_scratch = "pool"``), on Warp's CPU device:
what it serves, what it fills, and that nothing outside a serving call is touched."""

import numpy as np
import pytest

wp = pytest.importorskip("warp")

from mjx_grasp import _warp_scratch  # noqa: E402
from mjx_grasp import config as config_lib  # noqa: E402


@pytest.fixture
def pool():
  p = _warp_scratch.ScratchPool()
  p.install()
  yield p
  p.uninstall()


def _requests(src):
  return (wp.zeros(5, dtype=wp.float32, device="cpu"), wp.empty((2, 3), dtype=wp.vec3, device="cpu"),
          wp.full(4, 7.0, dtype=wp.float32, device="cpu"), wp.clone(src), wp.zeros_like(src),
          wp.zeros(5, dtype=wp.float32, device="cpu"))


def test_pool_serves_a_steps_requests_from_the_arrays_it_filled(pool):
  src = wp.array(np.arange(6, dtype=np.float32), device="cpu")
  with pool.serving() as missed:
    first = _requests(src)
  assert missed() and pool.misses == 6 and pool.served == 0 and not pool.arrays  # nothing held yet: all allocated
  assert pool.fill() == 6  # the two zeros(5) requests of one step are two arrays
  for a in (a for arr in pool.arrays.values() for a in arr if a.dtype == wp.float32):
    a.fill_(-1.0)  # garbage where zeros, a fill or a copy must land
  with pool.serving() as missed:
    second = _requests(src)
  assert not missed() and pool.served == 6 and pool.misses == 6
  held = {id(a) for arr in pool.arrays.values() for a in arr}
  assert all(id(a) in held for a in second) and len({id(a) for a in second}) == 6
  assert not any(a is b for a, b in zip(first, second))
  zeros, vecs, full, clone, zeros_like, zeros2 = second
  np.testing.assert_array_equal(zeros.numpy(), 0.0)
  np.testing.assert_array_equal(zeros2.numpy(), 0.0)
  np.testing.assert_array_equal(full.numpy(), 7.0)
  np.testing.assert_array_equal(clone.numpy(), np.arange(6))
  np.testing.assert_array_equal(zeros_like.numpy(), 0.0)
  assert vecs.shape == (2, 3) and vecs.dtype == wp.vec3
  with pool.serving():
    third = _requests(src)
  assert [id(a) for a in third] == [id(a) for a in second]  # the same arrays, in the same order, every step
  assert pool.stats()["arrays"] == 6 and pool.stats()["bytes"] == sum(a.capacity for a in second)


def test_pool_leaves_requests_outside_a_serving_call_and_other_shapes_alone(pool):
  src = wp.array(np.arange(6, dtype=np.float32), device="cpu")
  with pool.serving():
    _requests(src)
  pool.fill()
  outside = wp.zeros(5, dtype=wp.float32, device="cpu")
  held = {id(a) for arr in pool.arrays.values() for a in arr}
  assert id(outside) not in held and pool.served == 0
  with pool.serving() as missed:
    other = wp.zeros(7, dtype=wp.float32, device="cpu")  # a shape the pool has not seen: allocated, counted
    grad = wp.zeros(5, dtype=wp.float32, device="cpu", requires_grad=True)  # gradient arrays are never pooled
  assert missed() and id(other) not in held and id(grad) not in held and grad.requires_grad


def test_warp_scratch_is_a_checked_choice():
  assert config_lib.default_config().sim.warp_scratch in config_lib.WARP_SCRATCHES
  with pytest.raises(ValueError, match="sim.warp_scratch"):
    config_lib.apply_overrides(config_lib.default_config(), ["sim.warp_scratch=heap"])


class _FakeCallable:
  """What the pool's FFI hook reads of Warp's ``FfiCallable``: the graph mode and the graph cache; its callback
  "captures" a step of two requests under a key of its buffers."""

  def __init__(self, mode):
    self.graph_mode, self.captures, self.steps = mode, {}, []

  def callback(self, call_frame, platform):
    if call_frame in self.captures:  # a graph for these buffers: launched, nothing allocated
      return "launched"
    self.steps.append((wp.zeros(3, dtype=wp.float32, device="cpu"), wp.empty(2, dtype=wp.int32, device="cpu")))
    self.captures[call_frame] = f"graph {len(self.steps)}"
    return "captured"


def test_a_call_that_missed_fills_the_pool_and_retires_its_graph(pool):
  from warp._src.jax.ffi import JaxCallableGraphMode

  fake = _FakeCallable(JaxCallableGraphMode.WARP)
  hook = pool.wrap_callback(_FakeCallable.callback)
  pool.enabled = True
  assert hook(fake, "buffers A", "cuda") == "captured"
  assert pool.misses == 2 and pool.stats()["arrays"] == 2 and fake.captures == {}  # retired: captured again next
  assert pool.retired == ["graph 1"]
  assert hook(fake, "buffers A", "cuda") == "captured" and pool.served == 2 and fake.captures == {"buffers A": "graph 2"}
  assert hook(fake, "buffers B", "cuda") == "captured" and pool.served == 4  # another call site: the same arrays
  assert [id(a) for a in fake.steps[1]] == [id(a) for a in fake.steps[2]]
  assert hook(fake, "buffers A", "cuda") == "launched" and pool.stats()["retired_graphs"] == 1
  pool.enabled = False  # switched off: Warp's own allocations, nothing retired
  hook(fake, "buffers C", "cuda")
  assert pool.served == 4 and "buffers C" in fake.captures
  other = _FakeCallable(JaxCallableGraphMode.NONE)  # uncaptured calls are never served
  pool.enabled = True
  hook(other, "buffers A", "cpu")
  assert pool.served == 4 and pool.misses == 2
