"""CUDA graphs of Warp launches with and without memory allocations inside the capture: the time per graph launch
when one graph is replayed and when many distinct graphs run in turn.

    python -m benchmarks.graph_alloc --out DIR [--graphs 80] [--arrays 8] [--size 1433600] [--launches 40]
                                     [--launches-per-round 80] [--rounds 5]

MuJoCo Warp allocates its solver's workspace inside every step, so each step captured by Warp's JAX callable (one
graph per call site: 80 of them in the sweep's training iteration) holds allocation and free nodes. This measures,
with Warp alone (no MJX, no JAX), what such nodes cost per launch: each graph's body allocates ``--arrays`` arrays of
``--size`` floats (the default: 8,960 worlds x 160 constraint rows), runs ``--launches`` small kernels over them and
drops them inside the capture, or uses arrays allocated once outside (``alloc_in_graph`` false). Each round launches
``--launches-per-round`` graphs: the same graph again and again (``graphs=1``) or ``--graphs`` distinct graphs in
turn, then synchronizes. Writes DIR/graph_alloc.json and prints ms per launch for the four combinations.
"""

from __future__ import annotations

import argparse
import time

from benchmarks.common import write_json


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--out", required=True)
  p.add_argument("--graphs", type=int, default=80)
  p.add_argument("--arrays", type=int, default=8)
  p.add_argument("--size", type=int, default=8960 * 160)
  p.add_argument("--launches", type=int, default=40)
  p.add_argument("--launches-per-round", type=int, default=80)
  p.add_argument("--rounds", type=int, default=5)
  a = p.parse_args(argv)
  if min(a.graphs, a.arrays, a.size, a.launches, a.launches_per_round, a.rounds) < 1:
    p.error("every count must be >= 1")

  import warp as wp

  wp.init()
  device = wp.get_device("cuda:0") if wp.is_cuda_available() else None
  if device is None:
    raise SystemExit("benchmarks.graph_alloc needs a CUDA device (CUDA graphs)")

  @wp.kernel
  def axpy(x: wp.array(dtype=float), y: wp.array(dtype=float)):
    i = wp.tid()
    y[i] = y[i] * 0.999 + 0.5 * x[i]

  x = wp.ones(a.size, dtype=float, device=device)
  fixed = [wp.zeros(a.size, dtype=float, device=device) for _ in range(a.arrays)]

  def body(alloc: bool) -> None:
    arrays = [wp.empty(a.size, dtype=float, device=device) for _ in range(a.arrays)] if alloc else fixed
    for j in range(a.launches):
      wp.launch(axpy, dim=a.size, inputs=[x, arrays[j % a.arrays]], device=device)
    del arrays

  def capture(alloc: bool):
    with wp.ScopedCapture(device=device, force_module_load=False) as cap:
      body(alloc)
    return cap.graph

  body(False)  # load the module outside any capture
  wp.synchronize_device(device)
  rows = []
  for alloc in (False, True):
    for n_graphs in (1, a.graphs):
      t0 = time.perf_counter()
      graphs = [capture(alloc) for _ in range(n_graphs)]
      capture_s = time.perf_counter() - t0
      for g in graphs:  # warm every graph once
        wp.capture_launch(g)
      wp.synchronize_device(device)
      walls = []
      for _ in range(a.rounds):
        t0 = time.perf_counter()
        for k in range(a.launches_per_round):
          wp.capture_launch(graphs[k % n_graphs])
        wp.synchronize_device(device)
        walls.append(time.perf_counter() - t0)
      ms = min(walls) / a.launches_per_round * 1e3
      rows.append({"alloc_in_graph": alloc, "graphs": n_graphs, "ms_per_launch": ms,
                   "round_s": walls, "capture_s": capture_s})
      print(f"alloc in graph {alloc!s:5}, {n_graphs:3d} graph(s): {ms:.3f} ms per launch "
            f"(capture {capture_s:.2f} s)", flush=True)
      del graphs
  by = {(r["alloc_in_graph"], r["graphs"]): r["ms_per_launch"] for r in rows}
  out = {"device": str(device), "name": device.name, "warp": wp.config.version, "args": vars(a), "rows": rows,
         "alloc_cost_ms_many_graphs": by[(True, a.graphs)] - by[(False, a.graphs)],
         "alloc_cost_ms_one_graph": by[(True, 1)] - by[(False, 1)]}
  write_json(a.out, "graph_alloc.json", out)
  print(f"allocation nodes cost {out['alloc_cost_ms_many_graphs']:.3f} ms per launch with {a.graphs} graphs in turn, "
        f"{out['alloc_cost_ms_one_graph']:.3f} ms with one graph replayed", flush=True)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
