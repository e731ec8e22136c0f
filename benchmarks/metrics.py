"""Throughput of the exact hull metrics (epsilon_f + epsilon_tau) versus batch size, and the scipy/qhull peer.

    python -m benchmarks.metrics --out DIR [--batch 1024 8192 65536] [--repeats 5] [--qhull-grasps 2000]
                                 [--select gather matmul] [--search all chunked wrap] [--chunk 64 256]
                                 [--wrap-chunk 0 126] [--reduce one_pass two_pass] [--x64]

For 7 contacts x 4 cone edges (28 primitives: 3276 candidate facets per hull for the triple searches, 378 point pairs
for the wrap search) it measures, on JAX's default device:
compile time (apart), then the median and best wall time of ``--repeats`` calls of jit(vmap(eps_f + eps_tau)) and of
the full ``grasp_quality``, each ended by block_until_ready; grasps/s = batch / time. The peer is
scipy.spatial.ConvexHull (qhull, float64, single-threaded; the process is pinned to one core while it runs) on both
hulls of the same grasps, one grasp at a time. It also reports the largest difference from qhull on those grasps,
the compiled memory per grasp (XLA's memory analysis where the backend gives one, else an estimate from the array
sizes), the device, versions and date. Writes DIR/metrics.json and prints a table.

Every combination of ``--select`` (how candidate facets are formed) and search formulation is timed in the same run:
``all`` (every triple at once) and ``chunked`` (a scan over blocks of triples) once for each ``--chunk`` and
``--reduce``, ``wrap`` (one pair of candidate planes per point pair) once for each ``--wrap-chunk`` and ``--reduce``
(it forms no triples, so ``--select`` does not apply and it runs once); each is passed to the metrics as a
``mjx_grasp.metrics.HullOptions`` (fields select, search, chunk, wrap_chunk and reduce). Each row records its
formulation and the largest difference of its own epsilons from qhull on the grasps the two share.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import write_json
from mjx_grasp import metrics as M

NUM_CONTACTS = 7
NUM_EDGES = 4


def random_grasps(batch: int, seed: int = 0) -> dict[str, np.ndarray]:
  """Grasp-like contact sets: 7 contacts on spheres of 2-10 cm about a centre, normals roughly inward."""
  rng = np.random.default_rng(seed)
  center = rng.uniform(-0.1, 0.1, (batch, 3))
  d = rng.normal(size=(batch, NUM_CONTACTS, 3))
  d /= np.linalg.norm(d, axis=-1, keepdims=True)
  pos = center[:, None] + rng.uniform(0.02, 0.1, (batch, 1, 1)) * d
  nrm = -d + 0.4 * rng.normal(size=d.shape)
  forces = 3.0 * nrm + rng.normal(size=d.shape)
  mask = np.ones((batch, NUM_CONTACTS), bool)
  wrench = np.zeros((batch, 1, 6))
  wrench[:, 0, 2] = rng.uniform(0.05, 1.0, batch) * M.STANDARD_GRAVITY
  return dict(positions=pos, normals=nrm, forces=forces, mask=mask, center=center, wrenches=wrench)


def _epsilons(pos, nrm, mask, center, options: M.HullOptions | None = None):
  return (M.epsilon_f(nrm, mask, num_edges=NUM_EDGES, options=options),
          M.epsilon_tau(pos, nrm, mask, center, num_edges=NUM_EDGES, options=options))


def _quality(pos, nrm, frc, mask, center, wrenches, options: M.HullOptions | None = None):
  return M.grasp_quality(pos, nrm, frc, mask, center, wrenches, num_edges=NUM_EDGES, options=options)


def _device_arrays(g: dict, dtype) -> dict:
  return {k: jnp.asarray(v if v.dtype == bool else v.astype(dtype)) for k, v in g.items()}


def _memory(compiled, batch: int) -> dict:
  try:
    ma = compiled.memory_analysis()
  except Exception:  # noqa: BLE001 - not every backend implements it
    ma = None
  if ma is None or not hasattr(ma, "temp_size_in_bytes"):
    return {}
  return {"temp_bytes_per_grasp": ma.temp_size_in_bytes / batch,
          "argument_bytes_per_grasp": ma.argument_size_in_bytes / batch,
          "output_bytes_per_grasp": ma.output_size_in_bytes / batch}


def _estimated_bytes_per_grasp(itemsize: int, matmul: bool, chunk: int = 0, wrap: bool = False) -> float:
  """Arrays alive per hull: triple differences (2 x 3 x K, only when formed by matmul), u (3 x K), max/min/cand.

  K is the number of triples searched at once: all T of them, or ``chunk`` for the chunked search. For the wrap
  search: the pair points (2 x 3 x P, all pairs) and per block of K pairs the frames and offsets (9 x K) and the
  candidates.
  """
  if wrap:
    p = M.hull_primitive_count(NUM_CONTACTS, NUM_EDGES)["pairs"]
    k = min(chunk, p) if chunk else p
    return 2 * (6 * p + 10 * k) * itemsize
  t = M.hull_primitive_count(NUM_CONTACTS, NUM_EDGES)["triples"]
  t = min(chunk, t) if chunk else t
  per_hull = (6 * t if matmul else 0) + 3 * t + 3 * t
  return 2 * per_hull * itemsize


def _search_variants(searches: list[str], chunks: list[int | None], wrap_chunks: list[int | None],
                     reduces: list[str]) -> list[dict]:
  """The HullOptions of each requested search formulation, with its label; duplicates (after resolving "auto" for
  the default backend) dropped. A chunk size goes to the search that reads it (chunk: "chunked", wrap_chunk: "wrap";
  both to "auto")."""
  out, seen = [], set()
  for search in searches:
    for chunk in chunks if search in ("chunked", "auto") else [None]:
      for wrap_chunk in wrap_chunks if search in ("wrap", "auto") else [None]:
        for reduce in reduces if search != "all" else ["auto"]:
          options = M.HullOptions(search=search, chunk=chunk, wrap_chunk=wrap_chunk, reduce=reduce)
          r = M.resolve_options(options)
          kind = r.search
          block = {"all": None, "chunked": r.chunk, "wrap": r.wrap_chunk}[kind]
          key = (kind, block, None if kind == "all" else r.reduce)
          if key in seen:
            continue
          seen.add(key)
          if kind == "all":
            label = "all"
          else:
            label = f"{kind}/{block or 'all'}/{r.reduce}"
          out.append({"options": options, "search": kind, "chunk": block,
                      "reduce": None if kind == "all" else r.reduce, "formulation": label})
  return out


def time_fn(fn, args, repeats: int) -> dict:
  t0 = time.perf_counter()
  compiled = jax.jit(fn).lower(*args).compile()
  compile_s = time.perf_counter() - t0
  out = jax.block_until_ready(compiled(*args))  # first run: allocation, transfers
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    times.append(time.perf_counter() - t0)
  return {"compile_s": compile_s, "median_s": statistics.median(times), "best_s": min(times), "times_s": times,
          "compiled": compiled, "out": out}


def qhull_peer(g: dict, n: int) -> dict:
  """Both hulls per grasp with scipy's qhull on one core; also returns the epsilons for the accuracy check."""
  from scipy.spatial import ConvexHull, QhullError

  def eps(points):
    try:
      hull = ConvexHull(points)
    except QhullError:
      return 0.0
    off = hull.equations[:, 3]
    return float(-off.max()) if np.all(off < 0) else 0.0

  # The primitives come from the library (float64) so the timing is of the hull alone, as in the original code.
  with jax.enable_x64(True):
    edges = np.asarray(jax.jit(jax.vmap(lambda nn: M.friction_cone_edges(nn, num_edges=NUM_EDGES)))(
        jnp.asarray(g["normals"][:n])))
  tau = np.cross((g["positions"][:n] - g["center"][:n, None])[:, :, None], edges)
  f_pts, t_pts = edges.reshape(n, -1, 3), tau.reshape(n, -1, 3)
  pinned = None
  if hasattr(os, "sched_getaffinity"):
    pinned = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(pinned)})
  try:
    t0 = time.perf_counter()
    out = np.array([(eps(f_pts[b]), eps(t_pts[b])) for b in range(n)])
    wall = time.perf_counter() - t0
  finally:
    if pinned is not None:
      os.sched_setaffinity(0, pinned)
  return {"grasps": n, "wall_s": wall, "grasps_per_s": n / wall, "us_per_grasp": 1e6 * wall / n, "epsilons": out}


def device_info() -> dict:
  from importlib import metadata

  dev = jax.devices()[0]
  try:
    jaxlib_version = metadata.version("jaxlib")
  except metadata.PackageNotFoundError:
    jaxlib_version = None
  return {"platform": dev.platform, "device": getattr(dev, "device_kind", str(dev)),
          "num_devices": jax.device_count(), "jax": jax.__version__, "jaxlib": jaxlib_version, "numpy": np.__version__,
          "python": platform.python_version(), "cpu_count": os.cpu_count(),
          "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
          "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}


def main(argv: list[str] | None = None) -> dict:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--out", required=True, help="output directory (metrics.json is written there)")
  parser.add_argument("--batch", type=int, nargs="+", default=None,
                      help="batch sizes (default: 64 256 1024 on CPU, 1024 8192 65536 131072 elsewhere)")
  parser.add_argument("--repeats", type=int, default=5, help="timed calls per batch size (after one warm-up)")
  parser.add_argument("--qhull-grasps", type=int, default=2000, help="grasps for the qhull peer")
  parser.add_argument("--select", nargs="+", default=["gather", "matmul"], choices=["auto", "gather", "matmul"],
                      help="how candidate facets are formed (mjx_grasp.metrics.HullOptions.select)")
  parser.add_argument("--search", nargs="+", default=["all", "chunked", "wrap"],
                      choices=["auto", "all", "chunked", "wrap"],
                      help="search formulations (mjx_grasp.metrics.HullOptions.search); each one is timed")
  parser.add_argument("--chunk", type=int, nargs="+", default=[None],
                      help="triples per step of the chunked search (default: HullOptions' per backend)")
  parser.add_argument("--wrap-chunk", type=int, nargs="+", default=[None],
                      help="pairs per block of the wrap search, 0 for all in one (the default)")
  parser.add_argument("--reduce", nargs="+", default=["auto"], choices=["auto", "one_pass", "two_pass"],
                      help="how the chunked and wrap searches reduce a block (mjx_grasp.metrics.HullOptions.reduce)")
  parser.add_argument("--no-quality", action="store_true", help="skip the full grasp_quality timing")
  parser.add_argument("--x64", action="store_true", help="run JAX in float64")
  args = parser.parse_args(argv)

  if args.x64:
    jax.config.update("jax_enable_x64", True)
  dtype = np.float64 if args.x64 else np.float32
  backend = jax.default_backend()
  batches = args.batch or ([64, 256, 1024] if backend == "cpu" else [1024, 8192, 65536, 131072])
  n_data = max(max(batches), args.qhull_grasps)
  g = random_grasps(n_data)
  print(f"device: {jax.devices()[0]} ({backend}), jax {jax.__version__}, dtype {np.dtype(dtype).name}", flush=True)

  peer = qhull_peer(g, args.qhull_grasps)
  print(f"qhull (1 core): {peer['grasps_per_s']:.0f} grasps/s ({peer['us_per_grasp']:.0f} us per grasp, 2 hulls)",
        flush=True)

  # Accuracy on the device, in the benchmark's dtype, against the qhull values of the same grasps.
  n = args.qhull_grasps
  d = _device_arrays({k: v[:n] for k, v in g.items()}, dtype)
  ef, et = (np.asarray(x, np.float64) for x in jax.jit(jax.vmap(_epsilons))(
      d["positions"], d["normals"], d["mask"], d["center"]))
  accuracy = {"grasps": n, "max_abs_diff_epsilon_f": float(np.max(np.abs(ef - peer["epsilons"][:, 0]))),
              "max_abs_diff_epsilon_tau": float(np.max(np.abs(et - peer["epsilons"][:, 1]))),
              "fraction_positive_epsilon_f": float(np.mean(peer["epsilons"][:, 0] > 0)),
              "fraction_positive_epsilon_tau": float(np.mean(peer["epsilons"][:, 1] > 0))}
  print(f"max |jax - qhull|: epsilon_f {accuracy['max_abs_diff_epsilon_f']:.2e}, "
        f"epsilon_tau {accuracy['max_abs_diff_epsilon_tau']:.2e}", flush=True)

  results = []
  auto = M.resolve_options()
  wrap_chunks = [None if c == 0 else c for c in args.wrap_chunk]
  variants = _search_variants(args.search, args.chunk, wrap_chunks, args.reduce)
  # The wrap search forms no triples: one row for it, under the first --select.
  runs = [(s, v) for s in args.select for v in variants if v["search"] != "wrap" or s == args.select[0]]
  for select, v in runs:
    options = v["options"].replace(select=select)
    matmul = M.resolve_options(options).select == "matmul"
    wrap = v["search"] == "wrap"
    form = {"select": None if wrap else select, "uses_matmul": None if wrap else matmul, "search": v["search"],
            "chunk": v["chunk"], "reduce": v["reduce"], "formulation": v["formulation"]}
    name = f"{'-' if wrap else select:6s} {v['formulation']:20s}"
    for batch in batches:
      d = _device_arrays({k: v[:batch] for k, v in g.items()}, dtype)
      eps_args = (d["positions"], d["normals"], d["mask"], d["center"])
      try:
        r = time_fn(jax.vmap(functools.partial(_epsilons, options=options)), eps_args, args.repeats)
      except Exception as err:  # noqa: BLE001 - e.g. out of device memory: record it and go on
        results.append({**form, "batch": batch, "metric": "epsilon_f+epsilon_tau", "error": repr(err)})
        print(f"  {name} batch {batch:7d}: failed: {err!r}"[:300], flush=True)
        continue
      shared = min(batch, n)
      own_diff = {f"max_abs_diff_vs_qhull_{k}": float(np.max(np.abs(np.asarray(x[:shared], np.float64)
                                                                   - peer["epsilons"][:shared, q])))
                  for q, (k, x) in enumerate(zip(("epsilon_f", "epsilon_tau"), r["out"]))}
      row = {**form, "batch": batch, "metric": "epsilon_f+epsilon_tau",
             "compile_s": r["compile_s"], "median_s": r["median_s"], "best_s": r["best_s"],
             "grasps_per_s": batch / r["median_s"], "speedup_vs_qhull_1core": batch / r["median_s"]
             / peer["grasps_per_s"], **_memory(r["compiled"], batch),
             "estimated_bytes_per_grasp": _estimated_bytes_per_grasp(np.dtype(dtype).itemsize, matmul,
                                                                     v["chunk"] or 0, wrap),
             "qhull_grasps_compared": shared, **own_diff}
      results.append(row)
      print(f"  {name} batch {batch:7d}: {row['grasps_per_s']:12.0f} grasps/s  "
            f"x{row['speedup_vs_qhull_1core']:8.1f} vs qhull  compile {r['compile_s']:.1f} s  "
            f"temp {row.get('temp_bytes_per_grasp', float('nan')) / 1e3:.1f} kB/grasp  "
            f"|d qhull| {max(own_diff.values()):.1e}", flush=True)
      if not args.no_quality:
        q_args = (d["positions"], d["normals"], d["forces"], d["mask"], d["center"], d["wrenches"])
        try:
          rq = time_fn(jax.vmap(functools.partial(_quality, options=options)), q_args, args.repeats)
        except Exception as err:  # noqa: BLE001
          results.append({**form, "batch": batch, "metric": "grasp_quality", "error": repr(err)})
          print(f"  {name} batch {batch:7d}: grasp_quality failed: {err!r}"[:300], flush=True)
          continue
        results.append({**form, "batch": batch, "metric": "grasp_quality",
                        "compile_s": rq["compile_s"], "median_s": rq["median_s"], "best_s": rq["best_s"],
                        "grasps_per_s": batch / rq["median_s"], **_memory(rq["compiled"], batch)})
        print(f"  {name} batch {batch:7d}: {batch / rq['median_s']:12.0f} grasps/s  (full grasp_quality)",
              flush=True)

  payload = {"benchmark": "metrics", "device_info": device_info(), "dtype": np.dtype(dtype).name,
             "contacts": NUM_CONTACTS, "edges": NUM_EDGES, **M.hull_primitive_count(NUM_CONTACTS, NUM_EDGES),
             "repeats": args.repeats, "auto_select_uses_matmul": auto.select == "matmul",
             "default_options": dataclasses.asdict(auto), "accuracy": accuracy,
             "qhull_peer": {k: v for k, v in peer.items() if k != "epsilons"}, "results": results}
  path = write_json(args.out, "metrics.json", payload)
  print(f"wrote {path}")
  return payload


if __name__ == "__main__":
  main()
