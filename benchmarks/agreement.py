"""Each implementation against MuJoCo C: the scripted grasp (close until contact, optional squeeze, lift 15 cm, hold)
on the test cases under MuJoCo C (``sim.impl=c``, the reference) and under each named implementation.

    python -m benchmarks.agreement --out DIR [--impls warp,jax] [--cases PATH] [--squeeze paper,max]
        [--timestep 1/240] [--rows N | --rows I,J,K] [--seed 0]
    python -m benchmarks.agreement --out DIR --policy RUN[:CONFIG[:SEED]] [--impls warp] [--rows ...]

With ``--policy`` the episodes are a trained model's test episodes instead of the scripted grasp: the model (by
default the run's first configuration and seed) from its group's newest checkpoint, on the run's own test cases
with the run's reset keys and physics settings, only ``sim.impl`` changed (``--squeeze``, ``--cases``,
``--timestep`` and ``--seed`` do not apply; the squeeze column reads "policy").

Every run has the same physics settings: the timestep given and ``SimConfig``'s defaults for everything else (contact
physics, solver), only ``sim.impl`` differs; the same reset keys (``--seed``), so a knocked-over grasp is retried with
the same new wrist error everywhere. Squeezes as in ``benchmarks.contact_physics`` (``env.close_tighten``): "paper"
(stop at first touch), "0.3" and "max" (3.55 rad). ``c`` may be named in ``--impls`` too: MuJoCo C run again, against
itself (it must agree in full).

Per implementation, squeeze and object type (and over all cases), against MuJoCo C, over the cases where neither
episode ended non-finite:
- hold-outcome agreement: % of cases with the same hold_success, and % with the same end reason;
- from each episode's final state (the end of its hold, or of the period in which it ended; an episode that ends
  earlier in one implementation is compared at its own end): the object's position difference (mm, median and 90th
  percentile; also the median over the cases with the same end reason), and the grip force, the sum of the pads'
  normal forces on the object from the scene's contact sensors as the env reads them
  (``evaluate.final_physics``): its relative difference (median, 90th percentile) over the cases where MuJoCo C's
  grip is at least ``FORCE_FLOOR_N``;
- the contacts of the touching pads as the contact sensors report them (``found`` per sensor, at most its slots;
  MuJoCo's own contact arrays differ between implementations and are not read): % of cases with the same touching
  pads, % with also the same count on every touching pad, and the mean count per touching pad of each.

Writes ``DIR/agreement.json`` (device info, settings, each run's wall time, the comparisons) and
``DIR/agreement_cases.csv`` (one row per case, implementation and squeeze, MuJoCo C's included), and prints a table.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.common import choice_list, device_info, write_json
from benchmarks.contact_physics import SQUEEZES
from mjx_grasp.assets import paper_test_cases_path

REFERENCE = "c"
IMPLS = ("warp", "jax", "c")
#: The least grip force of MuJoCo C (N) at which a relative force difference is taken.
FORCE_FLOOR_N = 0.1
NOTE = ("MuJoCo C (sim.impl=c) is the reference. 'warp' is MuJoCo Warp on whatever device jax runs on (info.platform; "
        "float32 kernels); under MJX-JAX the cylinder is a 16-sided prism (docs/fidelity.md row 7), a primitive "
        "cylinder under MuJoCo C and Warp. Final states: an episode is frozen at the end of the period in which it "
        "ends, so two implementations whose episodes end differently are compared at different times. Contact "
        "counts are the pads' contact-sensor counts (found, at most the sensor's slots), the contacts the env "
        "reads; MuJoCo's contact arrays (ncon, contact) are not uniform across implementations and are not used.")


def select_rows(n_all: int, text: str | None) -> np.ndarray:
  """The case rows of ``--rows``: None or "" every row; "N" N rows spread evenly over the set; "I,J,K" those rows."""
  if not text:
    return np.arange(n_all)
  try:
    items = [int(x) for x in text.split(",") if x.strip()]
  except ValueError:
    raise SystemExit(f"--rows {text}: a count N or comma-separated row indices") from None
  if len(items) == 1 and "," not in text:
    if not 1 <= items[0] <= n_all:
      raise SystemExit(f"--rows {text}: the count must be in 1..{n_all}")
    return np.unique(np.linspace(0, n_all - 1, items[0]).round().astype(int))
  if not items or min(items) < 0 or max(items) >= n_all:
    raise SystemExit(f"--rows {text}: row indices must be in 0..{n_all - 1}")
  return np.asarray(items)


def run_one(impl: str, squeeze: str, cases, timestep: str, seed: int) -> dict:
  """The scripted episodes of ``cases`` under ``impl`` with ``squeeze``: rows, final physics, wall time (compile
  included) and the resolved SimConfig (without impl)."""
  import dataclasses

  from mjx_grasp import scripted

  cfg = scripted.scripted_config([f"sim.impl={impl}", f"sim.timestep={timestep}",
                                  f"env.close_tighten={SQUEEZES[squeeze]}"])
  t0 = time.perf_counter()
  env = scripted.make_env(cfg, int(np.shape(cases.mass)[0]))
  rows, final = scripted.run_scripted(cfg, cases, seed=seed, progress=False, env=env, final=True)
  sim = {k: v for k, v in dataclasses.asdict(cfg.sim).items() if k != "impl"}
  return {"impl": impl, "resolved_impl": env.scene.impl, "squeeze": squeeze, "rows": rows, "final": final,
          "wall_s": time.perf_counter() - t0, "sim": sim}


def load_policy(text: str):
  """``RUN[:CONFIG[:SEED]]`` -> (the run opened, its model's deterministic policy); the first configuration and
  seed of the run by default."""
  from mjx_grasp.render import record, runs

  run_dir, config, seed = (text.split(":") + ["", ""])[:3]
  info = runs.open_run(run_dir)
  model = record.load_model(info, config or info.configs[0], int(seed) if seed else info.seeds[0],
                            say=lambda line: print(line, flush=True))
  return info, model


def run_policy(impl: str, info, model, pick: np.ndarray) -> dict:
  """A trained model's test episodes of the run's cases ``pick`` under ``impl`` (the run's settings otherwise, the
  run's reset keys): as :func:`run_one` returns."""
  import dataclasses

  import jax

  from mjx_grasp import config as config_lib
  from mjx_grasp import evaluate
  from mjx_grasp.env import GraspEnv
  from mjx_grasp.study.plan import eval_keys

  cfg = config_lib.apply_overrides(model.cfg, [f"sim.impl={impl}"])
  t0 = time.perf_counter()
  env = GraspEnv.create(cfg, worlds=len(pick))
  params = env.make_params(model.reward, model.sensing)
  keys = eval_keys(model.key, info.num_cases)[pick]
  cases = jax.tree_util.tree_map(lambda x: x[pick], info.cases)
  state = evaluate.run_keyed(env, cases, keys, policy_params=model.policy_params, env_params=params,
                             fns=evaluate.make_batched(env, model.policy_fn, over_models=False), progress=False)
  sim = {k: v for k, v in dataclasses.asdict(cfg.sim).items() if k != "impl"}
  return {"impl": impl, "resolved_impl": env.scene.impl, "squeeze": "policy", "rows": evaluate.records(state),
          "final": evaluate.final_physics(env, state), "wall_s": time.perf_counter() - t0, "sim": sim}


def _pct(x) -> float | None:
  x = np.asarray(x)
  return round(100.0 * float(x.mean()), 1) if x.size else None


def _q(x, q: float, scale: float = 1.0) -> float | None:
  x = np.asarray(x, float)
  x = x[np.isfinite(x)]
  return round(scale * float(np.percentile(x, q)), 3) if x.size else None


def grip(final: dict) -> np.ndarray:
  """(N,) total normal force of the pads on the object, N."""
  return final["pad_force"].sum(axis=1)


def per_case(run: dict, ref: dict) -> dict[str, np.ndarray]:
  """Per-case differences of ``run`` from ``ref``: position (mm), grip force (relative, NaN under the floor), same
  hold outcome, end reason, touching pads and contact counts."""
  r, f, rr, rf = run["rows"], run["final"], ref["rows"], ref["final"]
  g, g_ref = grip(f), grip(rf)
  rel = np.where(g_ref >= FORCE_FLOOR_N, np.abs(g - g_ref) / np.maximum(g_ref, FORCE_FLOOR_N), np.nan)
  same_pads = np.all(f["pad_active"] == rf["pad_active"], axis=1)
  touching = f["pad_active"] | rf["pad_active"]
  same_counts = same_pads & np.all(np.where(touching, f["pad_contacts"] == rf["pad_contacts"], True), axis=1)
  return {"valid": (r["nonfinite"] == 0) & (rr["nonfinite"] == 0),
          "same_hold": r["hold_success"] == rr["hold_success"], "same_end": r["end_reason"] == rr["end_reason"],
          "pos_mm": 1000.0 * np.linalg.norm(f["object_pos"] - rf["object_pos"], axis=1), "force_rel": rel,
          "any_touch": np.any(touching, axis=1), "same_pads": same_pads, "same_counts": same_counts}


def _per_touching_pad(final: dict, sel: np.ndarray) -> float | None:
  act = final["pad_active"][sel]
  return round(float(final["pad_contacts"][sel][act].mean()), 2) if act.any() else None


def compare(run: dict, ref: dict, sel: np.ndarray) -> dict:
  """The comparison of ``run`` with ``ref`` over the cases ``sel`` (see the module docstring)."""
  d = per_case(run, ref)
  v = sel & d["valid"]
  forced = v & np.isfinite(d["force_rel"])
  touch = v & d["any_touch"]
  same_end = v & d["same_end"]
  r, rr = run["rows"], ref["rows"]
  return {
      "n": int(sel.sum()), "n_compared": int(v.sum()), "n_nonfinite": int((sel & ~d["valid"]).sum()),
      "held": int(r["hold_success"][v].sum()), "held_ref": int(rr["hold_success"][v].sum()),
      "hold_agreement_pct": _pct(d["same_hold"][v]), "end_reason_agreement_pct": _pct(d["same_end"][v]),
      "pos_diff_mm_median": _q(d["pos_mm"][v], 50), "pos_diff_mm_p90": _q(d["pos_mm"][v], 90),
      "pos_diff_mm_median_same_end": _q(d["pos_mm"][same_end], 50),
      "n_force": int(forced.sum()), "grip_force_rel_diff_pct_median": _q(d["force_rel"][forced], 50, 100.0),
      "grip_force_rel_diff_pct_p90": _q(d["force_rel"][forced], 90, 100.0),
      "grip_force_n_median": _q(grip(run["final"])[forced], 50),
      "grip_force_n_median_ref": _q(grip(ref["final"])[forced], 50),
      "n_touching": int(touch.sum()), "same_touching_pads_pct": _pct(d["same_pads"][touch]),
      "same_contact_counts_pct": _pct(d["same_counts"][touch]),
      "contacts_per_touching_pad": _per_touching_pad(run["final"], touch),
      "contacts_per_touching_pad_ref": _per_touching_pad(ref["final"], touch),
  }


def groups(rows: dict) -> dict[str, np.ndarray]:
  """Each object type present, then "all"."""
  from mjx_grasp.types import OBJECT_TYPES

  out = {t: rows["object_type"] == t for t in OBJECT_TYPES if np.any(rows["object_type"] == t)}
  out["all"] = np.ones(len(rows["object_type"]), bool)
  return out


def case_rows(run: dict, ref: dict | None) -> list[dict]:
  """The CSV rows of one run (``ref`` None: the reference run itself, no differences)."""
  r, f = run["rows"], run["final"]
  d = per_case(run, ref) if ref is not None else None
  g = grip(f)
  out = []
  for i in range(len(r["case_id"])):
    row = {"case_id": int(r["case_id"][i]), "object_type": r["object_type"][i], "wrist_case": r["wrist_case"][i],
           "impl": run["impl"], "squeeze": run["squeeze"], "end_reason": r["end_reason"][i],
           "hold_success": int(r["hold_success"][i]), "lift_success": int(r["lift_success"][i]),
           "episode_length": int(r["episode_length"][i]), "nonfinite": int(r["nonfinite"][i]),
           "knocked_retries": int(r["knocked_retries"][i])}
    row.update({f"object_{a}_mm": round(1000.0 * float(f["object_pos"][i, k]), 3) for k, a in enumerate("xyz")})
    row.update(grip_force_n=round(float(g[i]), 4), touching_pads=int(f["pad_active"][i].sum()),
               pad_contacts=" ".join(str(int(c)) for c in f["pad_contacts"][i]))
    if d is not None:
      row.update(pos_diff_mm=round(float(d["pos_mm"][i]), 3), grip_force_rel_diff_pct=(
          round(100.0 * float(d["force_rel"][i]), 2) if np.isfinite(d["force_rel"][i]) else ""),
                 same_hold=int(d["same_hold"][i]), same_end_reason=int(d["same_end"][i]))
    out.append(row)
  return out


def write_cases_csv(path: Path, rows: list[dict]) -> None:
  keys = list(dict.fromkeys(k for r in rows for k in r))
  with open(path, "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=keys, restval="")
    w.writeheader()
    w.writerows(rows)


def table(comparisons: list[dict]) -> str:
  fmt = lambda x, spec: "-" if x is None else format(x, spec)
  lines = [f"{'impl':6s} {'squeeze':7s} {'type':8s} {'n':>4s} {'hold agree %':>12s} {'end agree %':>11s} "
           f"{'pos diff mm (median)':>20s} {'force diff % (median)':>21s}"]
  for c in comparisons:
    for name, s in c["groups"].items():
      lines.append(f"{c['impl']:6s} {c['squeeze']:7s} {name:8s} {s['n_compared']:4d} "
                   f"{fmt(s['hold_agreement_pct'], '12.1f')} {fmt(s['end_reason_agreement_pct'], '11.1f')} "
                   f"{fmt(s['pos_diff_mm_median'], '20.2f')} {fmt(s['grip_force_rel_diff_pct_median'], '21.1f')}")
  return "\n".join(lines)


def _summary(run: dict) -> dict:
  r = run["rows"]
  return {"impl": run["impl"], "resolved_impl": run["resolved_impl"], "squeeze": run["squeeze"],
          "wall_s": round(run["wall_s"], 1), "held": int(r["hold_success"].sum()),
          "nonfinite": int(r["nonfinite"].sum()), "overflow": int(r["overflow"].sum()),
          "invalid": int(r["invalid"].sum()), "knocked_retried": int((r["knocked_retries"] > 0).sum())}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True, help="output directory")
  p.add_argument("--impls", default="warp,jax", help="implementations compared with MuJoCo C: warp, jax, c")
  p.add_argument("--cases", default=None, help="test-case CSV (default: the authors' 240 cases, package data)")
  p.add_argument("--squeeze", default="paper,max", help=f"squeezes, of {tuple(SQUEEZES)}")
  p.add_argument("--timestep", default="1/240", help="physics timestep of every run (a fraction is allowed)")
  p.add_argument("--rows", default=None, help="a subset: N rows spread over the set, or row indices I,J,K")
  p.add_argument("--seed", type=int, default=0, help="reset keys of every run")
  p.add_argument("--policy", default=None, metavar="RUN[:CONFIG[:SEED]]",
                 help="a trained model's test episodes of a sweep run instead of the scripted grasp")
  a = p.parse_args(argv)
  impls = choice_list("--impls", a.impls, IMPLS)
  squeezes = choice_list("--squeeze", a.squeeze, SQUEEZES) if a.policy is None else ["policy"]
  if not impls or not squeezes:
    raise SystemExit("--impls and --squeeze need at least one entry each")
  import jax

  from mjx_grasp import scripted

  say = lambda s: print(s, flush=True)
  if a.policy is None:
    cases_path = a.cases or paper_test_cases_path()
    all_cases = scripted.load_cases(str(cases_path))
    pick = select_rows(int(np.shape(all_cases.mass)[0]), a.rows)
    cases = jax.tree_util.tree_map(lambda x: x[pick], all_cases)
    episodes = lambda impl, sq: run_one(impl, sq, cases, a.timestep, a.seed)
    source = str(a.cases) if a.cases else "authors' 240 cases (package data)"
  else:
    run_info, model = load_policy(a.policy)
    pick = select_rows(run_info.num_cases, a.rows)
    episodes = lambda impl, sq: run_policy(impl, run_info, model, pick)
    source = f"the test cases of {run_info.run.path} ({(run_info.record.get('cases') or {}).get('source', '')})"
  info = device_info()
  say(f"agreement with MuJoCo C: {len(pick)} cases, impls {impls}, squeezes {squeezes}, "
      f"dt {a.timestep if a.policy is None else 'of the run'}, {info['platform']} {info['device']}")
  payload = {"info": info, "note": NOTE,
             "settings": {"cases": source, "n_cases": int(len(pick)), "rows": a.rows,
                          "timestep": a.timestep if a.policy is None else None,
                          "seed": a.seed if a.policy is None else None, "policy": a.policy,
                          "reference": REFERENCE, "impls": impls,
                          "squeezes": {s: SQUEEZES.get(s) for s in squeezes}, "force_floor_n": FORCE_FLOOR_N},
             "runs": [], "comparisons": []}
  csv_rows = []
  for sq in squeezes:
    ref = episodes(REFERENCE, sq)
    payload["settings"].setdefault("sim", ref["sim"])
    payload["runs"].append(_summary(ref))
    csv_rows += case_rows(ref, None)
    say(f"  {REFERENCE} {sq}: held {payload['runs'][-1]['held']}/{len(pick)} ({ref['wall_s']:.0f} s)")
    for impl in impls:
      run = episodes(impl, sq)
      if run["sim"] != ref["sim"]:
        raise RuntimeError(f"{impl}: physics settings differ from MuJoCo C's: {run['sim']} vs {ref['sim']}")
      payload["runs"].append(_summary(run))
      csv_rows += case_rows(run, ref)
      comp = {"impl": impl, "squeeze": sq, "reference": REFERENCE,
              "groups": {g: compare(run, ref, sel) for g, sel in groups(ref["rows"]).items()}}
      payload["comparisons"].append(comp)
      say(f"  {impl} {sq}: held {payload['runs'][-1]['held']}/{len(pick)}, hold outcome as C's in "
          f"{comp['groups']['all']['hold_agreement_pct']}% ({run['wall_s']:.0f} s)")
      write_json(a.out, "agreement.json", payload)  # after every run: a stopped benchmark keeps what it measured
      write_cases_csv(Path(a.out) / "agreement_cases.csv", csv_rows)
  path = write_json(a.out, "agreement.json", payload)
  write_cases_csv(Path(a.out) / "agreement_cases.csv", csv_rows)
  say(table(payload["comparisons"]))
  say(f"wrote {path} and {Path(a.out) / 'agreement_cases.csv'}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
