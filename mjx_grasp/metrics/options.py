"""How the hull metrics and delta_task's pseudoinverse are computed (:class:`HullOptions`) and what "auto" resolves
to on a backend."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

# --------------------------------------------------------------------------------------------------------------
# Exact distance from the origin to the nearest facet of a 3-D convex hull.


#: Methods of :func:`grasp_pinv`.
PINV_METHODS = ("svd", "qr")

# The values the string fields of HullOptions take besides "auto".
_SEARCHES = ("all", "chunked", "wrap")
_SELECTS = ("gather", "matmul")
_REDUCES = ("one_pass", "two_pass")


@dataclasses.dataclass(frozen=True, kw_only=True)
class HullOptions:
  """How the hull metrics (epsilon_f, epsilon_tau) and delta_task's pseudoinverse are computed.

  A frozen, hashable value: the functions that take it (:func:`epsilon_f`, :func:`epsilon_tau`, :func:`delta_task`,
  :func:`grasp_quality`) treat it as a static argument, so each distinct value compiles once. Every choice computes
  the same metrics, to rounding; they differ in speed and memory, and the best one depends on the backend. "auto"
  (and None for ``chunk``) is resolved by :func:`resolve_options` for the backend the call is traced on. All fields
  are keyword-only; a value outside the allowed ones raises ValueError naming the field.

  Attributes:
    search: How the search over candidate facets is laid out. "all": every triple of the hull at once as (3, T)
      arrays, then one argmin; under vmap XLA keeps several (batch, T) intermediates alive, 220 to 300 kB per grasp
      for both hulls at T = 3276 in float32, so the kernel is memory-bound and large batches run out of memory.
      "chunked": a lax.scan over blocks of ``chunk`` triples; each step computes its block's candidates completely
      and folds them into a running best value and triple per hull, so only O(chunk) is live per grasp: 4 to 12 kB
      for both hulls. "wrap": one candidate pair of planes per point PAIR instead of one plane per triple, found by
      gift-wrapping around the pair's line: C(N, 2) = 378 pairs instead of 3276 triples, in blocks of
      ``wrap_chunk`` pairs (see _search_wrap). "auto": "wrap" on every backend. It agrees with the triple searches
      to rounding and was the fastest measured (benchmarks/metrics.py, epsilon_f + epsilon_tau): 2.5 to 3.3 times
      the chunked triple search on a 2-core CPU (batches of 1024 and 4096), and on an H100 8.5 times at batch
      65,536 and 30 times at 1,048,576 (9.3M and 13.1M grasps/s), with 23 to 40 kB of temporaries per grasp against
      7 to 11 kB. "all" and "chunked" take the first minimum of the same candidate values, so they pick the same
      triple and agree bit for bit, up to the compiler fusing (and so rounding) differently; "wrap" finds the same
      nearest facet through a different triple of its points, so it agrees with them to rounding.
    select: How the triple differences of the triple searches ("all", "chunked") are formed: "gather" (index the
      points), "matmul" (multiply by constant +-1 selection matrices) or "auto": matmul on CPU, where XLA emits
      gathers element by element and they dominate the run time; gather elsewhere, where it fuses into the consumer
      and avoids writing the differences to memory. Both give the same differences (the products are by 0 and
      +-1), so results agree to rounding. The wrap search forms no triples and ignores it.
    chunk: Triples per step of the chunked search: a positive int, or None for 64 on CPU (the fastest of 32 to 256
      there) and 256 elsewhere (fewer, larger steps for a GPU). The last block is padded with triples whose
      difference vectors are exactly 0: they are degenerate and never win. Only the chunked search reads it.
    wrap_chunk: Pairs per block of the wrap search: None for all pairs in one block (on every backend; the fastest
      on CPU: XLA fuses the whole search into one pass that writes only the pair frames and one candidate per pair),
      or a positive int for blocks of that many pairs, searched one after the other (unrolled, not a lax.scan, which
      XLA:CPU ran 3 times slower) and folded into a running first minimum. The last block is padded with pairs of a
      point with itself: degenerate, they never win. Only the wrap search reads it.
    reduce: How a block's first minimum is found in the chunked and wrap searches: "one_pass" (one variadic
      reduction over (value, key) pairs, so a GPU can fuse the candidates into it and never store them),
      "two_pass" (min of the values, then min of the keys where a value equals it: plain reductions, which XLA:CPU
      vectorizes, unlike variadic ones; 3 times faster there) or "auto": two_pass on CPU, one_pass elsewhere. Same
      results.
    pinv: How delta_task's grasp-matrix pseudoinverse is computed (:func:`grasp_pinv`): "svd", "qr" or "auto": the
      SVD on CPU, the QR route elsewhere. benchmarks/pinv.py: at the sweep's batch (125,440 grasp matrices of 7
      contacts) the QR route ran 1.12x as fast as the SVD on an H100 (25.6 ms against 28.8 ms), and on a 2-core CPU
      (batch 20,000) 0.70x as fast (118.3 ms against 82.8 ms; docs/performance.md). Same results to rounding.

  Example:
    >>> HullOptions(search="chunked", chunk=128)
    HullOptions(search='chunked', select='auto', chunk=128, wrap_chunk=None, reduce='auto', pinv='auto')
    >>> resolve_options(HullOptions(search="chunked"), backend="cpu").chunk
    64
  """

  search: str = "auto"
  select: str = "auto"
  chunk: int | None = None
  wrap_chunk: int | None = None
  reduce: str = "auto"
  pinv: str = "auto"

  def __post_init__(self) -> None:
    for name, choices in (("search", _SEARCHES), ("select", _SELECTS), ("reduce", _REDUCES), ("pinv", PINV_METHODS)):
      value = getattr(self, name)
      allowed = ("auto",) + choices
      if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"HullOptions.{name} must be one of {allowed}, got {value!r}")
    for name in ("chunk", "wrap_chunk"):
      value = getattr(self, name)
      if value is None:
        continue
      if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)) or value < 1:
        raise ValueError(f"HullOptions.{name} must be a positive int or None, got {value!r}")
      object.__setattr__(self, name, int(value))  # numpy ints hash and compare as the int

  def replace(self, **changes: Any) -> "HullOptions":
    """Returns a copy with the given fields replaced (validated again)."""
    return dataclasses.replace(self, **changes)


def resolve_options(options: HullOptions | None = None, backend: str | None = None) -> HullOptions:
  """The options with "auto" (and ``chunk=None``) replaced by the choice for ``backend``.

  The one place that decides what "auto" means (see :class:`HullOptions` for the measurements behind it):

  ========== ============ ============================
  field      on "cpu"     elsewhere ("gpu", "tpu", ...)
  ========== ============ ============================
  search     "wrap"       "wrap"
  select     "matmul"     "gather"
  chunk      64           256
  reduce     "two_pass"   "one_pass"
  pinv       "svd"        "qr"
  ========== ============ ============================

  ``wrap_chunk`` is kept as given (None: all pairs in one block, on every backend). Explicit values are kept.

  Args:
    options: the options to resolve; None for the defaults, ``HullOptions()``.
    backend: a JAX platform name such as "cpu" or "gpu"; None for ``jax.default_backend()`` (what the metric
      functions use, when they are traced).

  Returns:
    A :class:`HullOptions` without "auto"; resolving it again, for any backend, returns it unchanged.

  Example:
    >>> resolve_options(None, backend="gpu")
    HullOptions(search='wrap', select='gather', chunk=256, wrap_chunk=None, reduce='one_pass', pinv='qr')
  """
  if options is None:
    options = HullOptions()
  elif not isinstance(options, HullOptions):
    raise TypeError(f"options must be a HullOptions or None, got {type(options).__name__}: {options!r}")
  if backend is None:
    backend = jax.default_backend()
  if backend == "cpu":
    auto = {"search": "wrap", "select": "matmul", "chunk": 64, "reduce": "two_pass", "pinv": "svd"}
  else:
    auto = {"search": "wrap", "select": "gather", "chunk": 256, "reduce": "one_pass", "pinv": "qr"}
  unset = lambda name: getattr(options, name) is None if name == "chunk" else getattr(options, name) == "auto"
  return dataclasses.replace(options, **{name: value for name, value in auto.items() if unset(name)})
