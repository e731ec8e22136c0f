"""MuJoCo Warp's per-step scratch arrays served from one pool, so the CUDA graphs Warp captures under JAX hold no
memory nodes (``sim.warp_scratch = "pool"``).

Under JAX, Warp's FFI (``GraphMode.WARP``) captures one CUDA graph per call site and set of buffer addresses, and
a MuJoCo Warp step allocates its workspace inside that capture (``wp.empty``, ``wp.zeros``, ``wp.full``: 65 arrays
per step of the grasp scene, most of them the solver's). Each graph then carries its own allocation and free nodes,
and a training iteration launches dozens of such graphs in turn.

The pool serves those requests from arrays allocated outside any capture: the n-th request of a given kind, shape,
dtype and device within one step gets the same pool array every time. A captured step that asks for an array the
pool lacks allocates it as before (a memory node) and counts a miss; after that call the pool allocates what was
missing, and the graph captured with the memory nodes is retired (kept alive, never launched again), so the call
site's next call captures a graph served from the pool. Scratch is not kept across steps (each request was a fresh
array), and every graph runs on the call's stream in order, so graphs may share the pool's arrays. "zeros" and
"full" requests are zeroed or filled in the graph, as the original allocation was.

Only the FFI calls in ``GraphMode.WARP`` that capture are served; uncaptured calls (the CPU, ``GraphMode.NONE``)
and every allocation outside them are untouched. This module touches Warp's private FFI class
(``warp._src.jax.ffi.FfiCallable``); it is installed once per process (``configure``), before the scenes' FFI
targets are registered, and stays for the process, like Warp's kernel cache.
"""

from __future__ import annotations

import collections
import contextlib
import threading
from typing import Any

_NAMES = ("empty", "zeros", "full", "empty_like", "zeros_like", "clone")


class ScratchPool:
  """The pool and its counters (``stats``)."""

  def __init__(self):
    self.arrays: dict[tuple, list] = collections.defaultdict(list)
    self.wanted: dict[tuple, tuple] = {}  # key -> (count, shape, dtype, device) of what served calls missed
    self.served = 0
    self.misses = 0
    self.retired: list = []  # graphs captured with memory nodes, kept alive
    self.enabled = False  # False: installed, but every call runs as Warp alone would
    self._counts: dict[tuple, int] | None = None  # per-key request counts within the serving call, else None
    self._thread: int | None = None  # the thread of the serving call (only its requests are served)
    self._orig: dict[str, Any] = {}
    self._lock = threading.RLock()

  # -- the allocation hooks --------------------------------------------------------------------------------------
  def _serve(self, kind: str, key: tuple, make, value=None, src=None):
    """The pool's array for the next request of ``key`` in the serving call (zeroed, filled with ``value`` or a
    copy of ``src`` as ``kind`` asks), or, on a miss, ``make()``'s fresh array with the miss counted."""
    import warp as wp

    counts = self._counts
    n = counts.get(key, 0)
    counts[key] = n + 1
    have = self.arrays.get(key)
    if have is not None and n < len(have):
      arr = have[n]
      if kind == "zeros":
        arr.zero_()
      elif kind == "full":
        arr.fill_(value)
      elif kind == "clone":
        wp.copy(arr, src)
      self.served += 1
      return arr
    arr = make()
    self.misses += 1
    count = self.wanted.get(key, (0,))[0]
    self.wanted[key] = (max(count, n + 1), tuple(arr.shape), arr.dtype, str(arr.device))
    return arr

  def _hook(self, name: str):
    import warp as wp

    orig = self._orig[name]

    def key_of(kind, shape, dtype, device, kwargs):
      shape = (int(shape),) if isinstance(shape, int) else tuple(int(s) for s in (shape or ()))
      rest = tuple(sorted((k, v) for k, v in kwargs.items() if k in ("requires_grad", "pinned") and v))
      return kind, shape, dtype, str(wp.get_device(device)), rest

    def alloc(*args, **kwargs):
      if (self._counts is None or self._thread != threading.get_ident() or kwargs.get("requires_grad")
          or kwargs.get("pinned")):
        return orig(*args, **kwargs)
      make = lambda: orig(*args, **kwargs)  # noqa: E731
      if name in ("empty", "zeros"):
        shape = kwargs.get("shape", args[0] if args else None)
        dtype = kwargs.get("dtype", args[1] if len(args) > 1 else float)
        return self._serve(name, key_of(name, shape, dtype, kwargs.get("device"), kwargs), make)
      if name == "full":
        shape = kwargs.get("shape", args[0] if args else None)
        value = kwargs.get("value", args[1] if len(args) > 1 else 0)
        dtype = kwargs.get("dtype", args[2] if len(args) > 2 else None)
        dtype = ("value", type(value).__name__) if dtype is None else dtype
        return self._serve(name, key_of(name, shape, dtype, kwargs.get("device"), kwargs), make, value=value)
      src = kwargs.get("src", args[0] if args else None)  # empty_like, zeros_like, clone
      device = kwargs.get("device", args[1] if len(args) > 1 else None)
      if src is None or not getattr(src, "is_contiguous", False):
        return orig(*args, **kwargs)
      kind = {"empty_like": "empty", "zeros_like": "zeros", "clone": "clone"}[name]
      key = key_of(kind, src.shape, src.dtype, src.device if device is None else device, kwargs)
      return self._serve(kind, key, make, src=src)

    return alloc

  @contextlib.contextmanager
  def serving(self):
    """Within it, this thread's allocation requests are served from the pool (one step's worth: the n-th request of
    a key gets the key's n-th array); yields a function that tells whether any request missed."""
    with self._lock:
      misses = self.misses
      self._counts, self._thread = {}, threading.get_ident()
      try:
        yield lambda: self.misses != misses
      finally:
        self._counts = self._thread = None

  def fill(self) -> int:
    """Allocate every array a served call missed, outside any capture; returns how many."""
    import warp as wp

    added, devices = 0, set()
    for key, (count, shape, dtype, device) in self.wanted.items():
      have = self.arrays[key]
      while len(have) < count:
        have.append(self._orig["empty"](shape=shape, dtype=dtype, device=device))
        added += 1
        devices.add(device)
    self.wanted.clear()
    for device in devices:  # the pool's arrays exist before any stream uses them
      wp.synchronize_device(device)
    return added

  # -- the FFI hook ----------------------------------------------------------------------------------------------
  def wrap_callback(self, orig_callback):
    """Warp's ``FfiCallable.ffi_callback`` with the pool: a call of a ``GraphMode.WARP`` callable is served while
    the pool is enabled; if it missed, the pool is filled and the graphs the call captured are retired."""
    pool = self

    def ffi_callback(callable_self, call_frame, platform):
      from warp._src.jax.ffi import JaxCallableGraphMode

      if not pool.enabled or callable_self.graph_mode != JaxCallableGraphMode.WARP:
        return orig_callback(callable_self, call_frame, platform)
      before = set(callable_self.captures)
      with pool.serving() as missed:
        result = orig_callback(callable_self, call_frame, platform)
      if missed():
        pool.fill()
        for key in set(callable_self.captures) - before:  # captured with memory nodes: retire it
          pool.retired.append(callable_self.captures.pop(key))
      return result

    return ffi_callback

  def install(self) -> None:
    import warp as wp
    from warp._src.jax import ffi as warp_ffi

    with self._lock:
      if self._orig:
        return
      for name in _NAMES:
        self._orig[name] = getattr(wp, name)
        setattr(wp, name, self._hook(name))
      self._orig["ffi_callback"] = warp_ffi.FfiCallable.ffi_callback
      warp_ffi.FfiCallable.ffi_callback = self.wrap_callback(self._orig["ffi_callback"])

  def uninstall(self) -> None:
    """Restore what ``install`` replaced (the pool's arrays stay)."""
    import warp as wp
    from warp._src.jax import ffi as warp_ffi

    with self._lock:
      for name in _NAMES:
        if name in self._orig:
          setattr(wp, name, self._orig.pop(name))
      if "ffi_callback" in self._orig:
        warp_ffi.FfiCallable.ffi_callback = self._orig.pop("ffi_callback")

  @property
  def installed(self) -> bool:
    return bool(self._orig)

  def stats(self) -> dict[str, int]:
    """Arrays held, requests served from them, requests missed (each allocated in its graph, then added), graphs
    retired, and the pool's bytes."""
    held = [a for have in self.arrays.values() for a in have]
    return {"arrays": len(held), "bytes": int(sum(a.capacity for a in held)), "served": self.served,
            "misses": self.misses, "retired_graphs": len(self.retired)}


#: The process's pool: Warp's allocation functions and FFI class are process-wide, so is what serves them.
POOL = ScratchPool()


def configure(pool: bool) -> ScratchPool:
  """Serve captured MuJoCo Warp steps from the process's pool (``pool``) or let each graph allocate its own scratch;
  returns the pool. The first call installs the hooks (before any scene's FFI target is registered: ``model.build``
  calls it for every Warp scene). The setting is the process's, as Warp's graph cache is: when it changes, every
  graph Warp's FFI captured is dropped (``warp.clear_jax_callable_graph_cache``; one in flight is freed when it
  completes), so each call site captures again under the new setting."""
  import warp as wp

  POOL.install()
  if POOL.enabled != pool:
    POOL.enabled = pool
    wp.clear_jax_callable_graph_cache()
  return POOL
