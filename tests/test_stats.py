"""Tests of mjx_grasp.stats on synthetic tables with known success probabilities (numpy/scipy oracles)."""

from __future__ import annotations

import gzip
import json
import math

import numpy as np
import pytest
import scipy.stats

from mjx_grasp import stats

OBJECTS = ("box", "cylinder", "sphere")
CASES = tuple("ABCDEFGH")
N_CASES = 240
SEEDS = (0, 1, 2)
# Hold-success probability per config and object type; beta is clearly worse so one-sided tests have a direction.
P_HOLD = {
    "eps_delta": (0.95, 0.9, 0.6),
    "eps": (0.9, 0.85, 0.5),
    "delta": (0.9, 0.9, 0.55),
    "beta": (0.5, 0.4, 0.1),
    "normal": (0.95, 0.92, 0.6),
    "binary": (0.9, 0.88, 0.55),
    "none": (0.85, 0.8, 0.5),
}


def make_results(seed: int = 0, p_nonfinite: float = 0.02, configs=tuple(P_HOLD)) -> dict[str, np.ndarray]:
  """Synthetic test_results table: configs x 3 seeds x 240 cases (30 objects x wrist cases A..H)."""
  rng = np.random.default_rng(seed)
  cols: dict[str, list] = {c: [] for c in stats.TEST_READ_COLUMNS}
  for cfg in configs:
    for s in SEEDS:
      for i in range(N_CASES):
        o = OBJECTS[(i // 8) // 10]
        hold = int(rng.random() < P_HOLD[cfg][OBJECTS.index(o)])
        lift = int(hold or rng.random() < 0.3)
        nonfinite = int(rng.random() < p_nonfinite)
        row = {"config": cfg, "reward": "eps_delta", "sensing": "full", "seed": s, "case_id": i, "object_type": o,
               "wrist_case": CASES[i % 8], "lift_success": lift, "hold_success": hold, "episode_length": 27,
               "nonfinite": nonfinite, "knocked_retries": int(rng.random() < 0.05) * int(rng.integers(1, 4)),
               "final_epsilon_f": rng.random(), "final_epsilon_tau": rng.random(), "final_delta": rng.random()}
        for k, v in row.items():
          cols[k].append(v)
  return {k: np.asarray(v) for k, v in cols.items()}


def shuffled(table, seed=1):
  perm = np.random.default_rng(seed).permutation(stats.num_rows(table))
  return {k: v[perm] for k, v in table.items()}


@pytest.fixture(scope="module")
def results():
  return make_results()


def test_csv_round_trip(tmp_path, results):
  path = tmp_path / "test_results.csv"
  stats.save_table(results, path)
  loaded = stats.load_test_results(path)
  assert set(loaded) == set(results)
  for k, v in results.items():
    if v.dtype.kind == "f":
      np.testing.assert_array_equal(loaded[k], v)  # repr() keeps every bit
    else:
      assert loaded[k].dtype.kind == v.dtype.kind, k
      np.testing.assert_array_equal(loaded[k], v)
  # The wrist case column stays a string column even though a sweep could name cases by digits.
  assert loaded["wrist_case"].dtype.kind == "U"
  # A gzip-compressed copy reads the same.
  gz = tmp_path / "test_results.csv.gz"
  gz.write_bytes(gzip.compress(path.read_bytes()))
  for k, v in stats.load_test_results(gz).items():
    np.testing.assert_array_equal(v, loaded[k])


def test_load_leaves_the_garbage_collector_as_it_was(tmp_path, results):
  import gc

  path = tmp_path / "test_results.csv"
  stats.save_table(results, path)
  assert gc.isenabled()
  stats.load_test_results(path)
  assert gc.isenabled()
  empty = tmp_path / "empty.csv"
  empty.write_text("")
  with pytest.raises(ValueError, match="empty file"):
    stats.load_table(empty)
  assert gc.isenabled(), "an error while reading must not leave the collector off"
  gc.disable()
  try:
    stats.load_test_results(path)
    assert not gc.isenabled()
  finally:
    gc.enable()


def test_load_rejects_missing_columns(tmp_path, results):
  path = tmp_path / "bad.csv"
  stats.save_table({k: v for k, v in results.items() if k != "nonfinite"}, path)
  with pytest.raises(ValueError, match="nonfinite"):
    stats.load_test_results(path)


def _direct_rate(results, config, obj=None, case=None, metric="hold_success"):
  """Oracle: per-seed mean over valid rows, then mean and SE over seeds; pooled mean over valid rows."""
  m = results["config"] == config
  if obj is not None:
    m = m & (results["object_type"] == obj)
  if case is not None:
    m = m & (results["wrist_case"] == case)
  valid = m & (results["nonfinite"] == 0)
  per_seed = np.array([results[metric][valid & (results["seed"] == s)].mean() for s in SEEDS])
  return per_seed.mean(), per_seed.std(ddof=1) / np.sqrt(len(SEEDS)), results[metric][valid].mean(), m.sum(), \
      (m & (results["nonfinite"] == 1)).sum()


@pytest.mark.parametrize("metric", ["hold_success", "lift_success"])
def test_success_table_matches_numpy(results, metric):
  table = stats.success_table(results, metric)
  # 7 configs x (1 + 3 objects) x (1 + 8 cases).
  assert len(table) == 7 * 4 * 9
  for cfg in ("eps_delta", "beta", "none"):
    for obj in (None, "box", "sphere"):
      for case in (None, "A", "H"):
        row = stats.lookup(table, cfg, obj or stats.ALL, case or stats.ALL)
        rate, se, pooled, n, n_nf = _direct_rate(results, cfg, obj, case, metric)
        assert row["metric"] == metric
        assert row["rate"] == pytest.approx(rate, abs=1e-12)
        assert row["se"] == pytest.approx(se, abs=1e-12)
        assert row["pooled"] == pytest.approx(pooled, abs=1e-12)
        assert row["n_grasps"] == n and row["n_nonfinite"] == n_nf
        assert row["n_valid"] == n - n_nf and row["n_seeds"] == 3


def test_success_rates_near_known_probabilities(results):
  table = stats.success_table(results)
  for cfg, ps in P_HOLD.items():
    for o, p in zip(OBJECTS, ps):
      # 240 valid grasps per (config, object): binomial SE <= 0.032, so 0.12 is a ~4-sigma band.
      assert abs(stats.lookup(table, cfg, o)["rate"] - p) < 0.12


def test_nonfinite_rows_excluded():
  res = make_results(p_nonfinite=0.0, configs=("beta",))
  res["hold_success"][:] = 0
  # Mark some rows nonfinite and give them "successes": a rate that counted them would be > 0.
  bad = np.arange(0, len(res["seed"]), 7)
  res["nonfinite"][bad] = 1
  res["hold_success"][bad] = 1
  row = stats.lookup(stats.success_table(res), "beta")
  assert row["rate"] == 0.0 and row["pooled"] == 0.0
  assert row["n_nonfinite"] == len(bad) and row["n_valid"] == len(res["seed"]) - len(bad)
  counts = stats.failure_counts(res)
  assert counts["beta"]["n_nonfinite"] == len(bad)
  assert counts[stats.ALL]["n_nonfinite"] == len(bad)


def test_invalid_rows_excluded_and_counted_apart():
  res = make_results(p_nonfinite=0.0, configs=("beta",))
  res["hold_success"][:] = 0
  res["invalid"] = np.zeros(len(res["seed"]), dtype=np.int64)
  # Knocked over on every retry: no policy outcome, even when the row says "success".
  bad = np.arange(0, len(res["seed"]), 5)
  res["invalid"][bad] = 1
  res["hold_success"][bad] = 1
  nf = np.arange(1, len(res["seed"]), 11)
  nf = nf[~np.isin(nf, bad)]
  res["nonfinite"][nf] = 1
  row = stats.lookup(stats.success_table(res), "beta")
  assert row["rate"] == 0.0 and row["pooled"] == 0.0
  assert row["n_invalid"] == len(bad) and row["n_nonfinite"] == len(nf)
  assert row["n_valid"] == len(res["seed"]) - len(bad) - len(nf)
  counts = stats.failure_counts(res)
  assert counts["beta"]["n_invalid"] == len(bad) and counts[stats.ALL]["n_invalid"] == len(bad)


def test_failure_counts(results):
  counts = stats.failure_counts(results)
  for cfg in P_HOLD:
    m = results["config"] == cfg
    assert counts[cfg]["n_cases"] == m.sum() == len(SEEDS) * N_CASES
    assert counts[cfg]["n_nonfinite"] == results["nonfinite"][m].sum()
    assert counts[cfg]["n_knocked_cases"] == (results["knocked_retries"][m] > 0).sum()
    assert counts[cfg]["knocked_retries"] == results["knocked_retries"][m].sum()
    assert sum(counts[cfg]["nonfinite_by_seed"].values()) == counts[cfg]["n_nonfinite"]
  assert counts[stats.ALL]["knocked_retries"] == results["knocked_retries"].sum()


def _explicit_vectors(results, a, b):
  """Oracle pairing: loop over (seed, case_id) keys and look each row up by mask."""
  x, y = [], []
  for s in SEEDS:
    for i in range(N_CASES):
      ra = np.flatnonzero((results["config"] == a) & (results["seed"] == s) & (results["case_id"] == i))
      rb = np.flatnonzero((results["config"] == b) & (results["seed"] == s) & (results["case_id"] == i))
      assert len(ra) == len(rb) == 1
      if results["nonfinite"][ra[0]] or results["nonfinite"][rb[0]]:
        continue
      x.append(results["hold_success"][ra[0]])
      y.append(results["hold_success"][rb[0]])
  return np.asarray(x, float), np.asarray(y, float)


@pytest.mark.parametrize("a,b", [("eps_delta", "beta"), ("normal", "eps_delta")])
def test_paired_ttest_matches_scipy(results, a, b):
  x, y = _explicit_vectors(results, a, b)
  ref = scipy.stats.ttest_rel(x, y, alternative="greater")
  out = stats.paired_ttest(results, a, b)
  assert out["n"] == len(x)
  assert out["statistic"] == pytest.approx(ref.statistic, rel=1e-12)
  assert out["pvalue"] == pytest.approx(ref.pvalue, rel=1e-9, abs=1e-300)
  assert out["mean_diff"] == pytest.approx((x - y).mean(), abs=1e-12)
  assert out["mean_a"] == pytest.approx(x.mean()) and out["mean_b"] == pytest.approx(y.mean())
  n_pairs = len(SEEDS) * N_CASES
  assert out["n_dropped_nonfinite"] == n_pairs - len(x) > 0
  assert out["n_unmatched"] == 0


def test_paired_ttest_one_sided_direction(results):
  fwd = stats.paired_ttest(results, "eps_delta", "beta")
  rev = stats.paired_ttest(results, "beta", "eps_delta")
  assert fwd["pvalue"] < 1e-6 < 0.99 < rev["pvalue"]
  assert fwd["statistic"] == pytest.approx(-rev["statistic"])


def test_paired_ttest_pairs_by_key_not_row_order(results):
  ref = stats.paired_ttest(results, "normal", "binary")
  out = stats.paired_ttest(shuffled(results), "normal", "binary")
  assert out == ref
  # Row-order pairing of the shuffled table gives a different answer, so the check above has teeth.
  sh = shuffled(results)
  x = sh["hold_success"][(sh["config"] == "normal") & (sh["nonfinite"] == 0)]
  y = sh["hold_success"][(sh["config"] == "binary") & (sh["nonfinite"] == 0)]
  k = min(len(x), len(y))
  naive = scipy.stats.ttest_rel(x[:k], y[:k], alternative="greater")
  assert naive.pvalue != pytest.approx(ref["pvalue"])


def test_paired_ttest_unmatched_and_duplicates(results):
  # Drop seed 2 of one config: those keys cannot be paired and are counted, not silently misaligned.
  keep = ~((results["config"] == "beta") & (results["seed"] == 2))
  part = stats.select(results, keep)
  out = stats.paired_ttest(part, "eps_delta", "beta")
  assert out["n_unmatched"] == N_CASES
  assert out["n"] + out["n_dropped_nonfinite"] == 2 * N_CASES
  dup = {k: np.concatenate([v, v[:1]]) for k, v in results.items()}
  with pytest.raises(ValueError, match="duplicate"):
    stats.paired_ttest(dup, str(results["config"][0]), "beta")


def test_rate_difference_and_experiment(results):
  exp = stats.experiment_stats(results, stats.SENSING_EXPERIMENT, stats.PAPER_TESTS["sensing"],
                               stats.PAPER_DIFFERENCES["sensing"])
  assert exp["labels"] == ["full", "normal", "binary", "none"] and exp["missing"] == []
  assert set(exp["tests"]) == {"normal>full", "normal>binary", "normal>none"}
  assert exp["tests"]["normal>full"]["b"] == "eps_delta"
  d = exp["differences"]["full-none"]
  ra, sa = _direct_rate(results, "eps_delta")[:2]
  rb = _direct_rate(results, "none")[0]
  assert d["diff"] == pytest.approx(ra - rb, abs=1e-12)
  # Paired SE over seeds, from the oracle's per-seed rates.
  per = []
  for s in SEEDS:
    va = (results["config"] == "eps_delta") & (results["seed"] == s) & (results["nonfinite"] == 0)
    vb = (results["config"] == "none") & (results["seed"] == s) & (results["nonfinite"] == 0)
    per.append(results["hold_success"][va].mean() - results["hold_success"][vb].mean())
  assert d["se"] == pytest.approx(np.std(per, ddof=1) / np.sqrt(3), abs=1e-12)
  assert exp["rates"]["full"]["sphere"]["H"]["rate"] == pytest.approx(
      _direct_rate(results, "eps_delta", "sphere", "H")[0])


def test_experiment_with_missing_config(results):
  part = stats.select(results, results["config"] != "beta")
  exp = stats.experiment_stats(part, stats.REWARD_EXPERIMENT, stats.PAPER_TESTS["reward"],
                               stats.PAPER_DIFFERENCES["reward"])
  assert exp["missing"] == ["beta"]
  assert "eps_delta>beta" not in exp["tests"] and "eps_delta>delta" in exp["tests"]
  assert exp["differences"] == {}


@pytest.mark.parametrize("window", [1, 5, 30])
def test_moving_average_matches_convolve(window):
  y = np.random.default_rng(window).integers(0, 2, size=97).astype(float)
  ref = np.convolve(y, np.ones(window) / window, mode="valid")
  out = stats.moving_average(y, window)
  assert out.shape == ref.shape
  np.testing.assert_allclose(out, ref, atol=1e-12)
  assert stats.moving_average(y[: window - 1], window).shape == (0,)


def make_episodes(seed=0, lengths=None):
  """Synthetic train_episodes: 2 configs x 3 seeds, improving success, unequal episode counts per seed."""
  rng = np.random.default_rng(seed)
  lengths = lengths or {0: 120, 1: 100, 2: 110}
  cols: dict[str, list] = {c: [] for c in stats.TRAIN_READ_COLUMNS}
  for cfg, slope in (("eps_delta", 0.006), ("beta", 0.002)):
    for s, n in lengths.items():
      for e in range(n):
        p = min(0.1 + slope * e, 0.95)
        row = {"config": cfg, "seed": s, "episode": e, "env_step": 28 * e, "object_type": OBJECTS[rng.integers(3)],
               "lift_success": int(rng.random() < p), "hold_success": int(rng.random() < p),
               "return": rng.normal(), "nonfinite": int(rng.random() < 0.02)}
        for k, v in row.items():
          cols[k].append(v)
  return {k: np.asarray(v) for k, v in cols.items()}


def _direct_curve(ep, cfg, obj=None, metric="hold_success", window=30):
  smooth = []
  for s in np.unique(ep["seed"]):
    m = (ep["config"] == cfg) & (ep["seed"] == s) & (ep["nonfinite"] == 0)
    if obj is not None:
      m &= ep["object_type"] == obj
    order = np.argsort(ep["episode"][m])
    y = ep[metric][m][order].astype(float)
    smooth.append(np.convolve(y, np.ones(window) / window, mode="valid"))
  n = min(len(v) for v in smooth)
  stack = np.stack([v[:n] for v in smooth])
  return stack.mean(0), stack.std(0, ddof=1) / np.sqrt(len(smooth))


@pytest.mark.parametrize("obj", [None, "sphere"])
def test_training_curve_mean_and_2se(obj):
  ep = shuffled(make_episodes())  # row order must not matter: episodes are ordered by their index
  curve = stats.training_curve(ep, "eps_delta", object_type=obj or stats.ALL)
  mean, se = _direct_curve(ep, "eps_delta", obj)
  assert curve["n_seeds"] == 3 and curve["seeds"] == [0, 1, 2]
  np.testing.assert_allclose(curve["mean"], mean, atol=1e-12)
  np.testing.assert_allclose(curve["se"], se, atol=1e-12)
  np.testing.assert_allclose(curve["upper"], mean + 2 * se, atol=1e-12)
  np.testing.assert_allclose(curve["lower"], mean - 2 * se, atol=1e-12)
  # x: 1-based episode number at the window centre; the first point is 15.5 for window 30 (as the original).
  assert curve["x"][0] == 15.5 and np.all(np.diff(curve["x"]) == 1.0)
  assert len(curve["x"]) == len(mean)


def test_training_curve_truncates_to_shortest_seed_and_excludes_nonfinite():
  ep = make_episodes(lengths={0: 80, 1: 60, 2: 70})
  ep["nonfinite"][:] = 0
  curve = stats.training_curve(ep, "beta")
  assert len(curve["mean"]) == 60 - 30 + 1
  # A nonfinite episode is dropped: making every episode of seed 1 of beta nonfinite removes that seed.
  m = (ep["config"] == "beta") & (ep["seed"] == 1)
  ep["nonfinite"][m] = 1
  curve = stats.training_curve(ep, "beta")
  assert curve["seeds"] == [0, 2] and curve["n_nonfinite"] == m.sum()
  assert len(curve["mean"]) == 70 - 30 + 1
  # A seed shorter than the window is excluded, not allowed to empty the curve.
  short = make_episodes(lengths={0: 80, 1: 10, 2: 70})
  c2 = stats.training_curve(short, "beta")
  assert c2["excluded_seeds"] == [1] and c2["n_seeds"] == 2 and len(c2["mean"]) > 0


def test_mean_and_se_single_seed_is_nan():
  mean, se = stats.mean_and_se(np.ones((1, 5)))
  assert np.all(mean == 1.0) and np.all(np.isnan(se))


def test_summarize_is_strict_json(results, tmp_path):
  out = stats.summarize(results, make_episodes())
  text = json.dumps(out, allow_nan=False)
  assert "NaN" not in text
  assert out["n_seeds"] == {c: 3 for c in sorted(P_HOLD)}
  assert out["n_cases"]["beta"] == N_CASES
  assert set(out["experiments"]) == {"reward", "sensing"}
  assert out["experiments"]["reward"]["tests"]["eps_delta>beta"]["pvalue"] < 1e-6
  assert set(out["training"]) == {"hold_success", "lift_success"}
  assert set(out["training"]["hold_success"]) == {"all", "box", "cylinder", "sphere"}
  stats.write_stats_json(out, tmp_path / "stats.json")
  back = json.loads((tmp_path / "stats.json").read_text())
  assert back["success"]["hold_success"][0]["rate"] == pytest.approx(out["success"]["hold_success"][0]["rate"])


def test_paper_numbers():
  p = stats.PAPER
  assert p["hold_success"]["eps_delta"] == {"all": 83.6, "box": 95.4, "cylinder": 93.1, "sphere": 62.3}
  assert p["hold_success"]["normal"]["box"] == 96.8 and p["hold_success"]["normal"]["all"] is None
  assert p["differences"]["eps_delta-beta"] == 42.9 and p["differences"]["normal-binary"] == 2.9
  assert p["pvalues"]["eps_delta>delta"] == 3.1681e-10 and p["pvalues"]["normal>none"] == 1.3087e-46
  assert p["pvalues"]["normal>full"] == 0.2232
  # Every test and difference the analysis runs has a slot in PAPER, so the report can always pair them.
  for name, pairs in stats.PAPER_TESTS.items():
    assert all(f"{a}>{b}" in p["pvalues"] for a, b in pairs)
  for name, pairs in stats.PAPER_DIFFERENCES.items():
    assert all(f"{a}-{b}" in p["differences"] for a, b in pairs)
  # The paper's differences are internally consistent as percentage points.
  d = p["differences"]
  assert math.isclose(d["normal-none"] - d["binary-none"], d["normal-binary"], abs_tol=1e-9)
  assert math.isclose(d["full-none"] - d["binary-none"], d["full-binary"], abs_tol=1e-9)


def test_stats_imports_no_jax():
  import subprocess
  import sys
  code = "import sys, mjx_grasp.stats, mjx_grasp.plots, mjx_grasp.report; " \
         "bad = [m for m in ('jax', 'mujoco', 'flax') if m in sys.modules]; assert not bad, bad"
  subprocess.run([sys.executable, "-c", code], check=True)


# ----------------------------------------------------------------------------------------------------------------
# compare_runs: two runs of one protocol
# ----------------------------------------------------------------------------------------------------------------


def _per_model_rates(results, configs, obj=None):
  """Per-(config, seed) hold rates over valid grasps, computed directly (the oracle's input)."""
  cfg, seed = np.asarray(results["config"]), np.asarray(results["seed"])
  ok = ~np.asarray(results["nonfinite"]).astype(bool)
  if obj is not None:
    ok &= np.asarray(results["object_type"]) == obj
  y = np.asarray(results["hold_success"])
  return np.array([y[(cfg == c) & (seed == s) & ok].mean() for c in configs for s in SEEDS])


def test_compare_runs_matches_scipy_welch_and_fisher():
  a = make_results(seed=1, configs=("eps_delta", "beta"))
  b = make_results(seed=2, configs=("eps_delta", "beta"))
  r = stats.compare_runs(a, b)
  assert [row["config"] for row in r["configs"]] == ["beta", "eps_delta"]
  for row in r["configs"]:
    xa, xb = _per_model_rates(a, [row["config"]]), _per_model_rates(b, [row["config"]])
    want = scipy.stats.ttest_ind(xa, xb, equal_var=False)
    assert row["p_welch"] == pytest.approx(want.pvalue, rel=1e-9)
    assert row["rate_a"] == pytest.approx(xa.mean()) and row["diff"] == pytest.approx(xb.mean() - xa.mean())
    m = lambda t: (np.asarray(t["config"]) == row["config"]) & ~np.asarray(t["nonfinite"]).astype(bool)
    ya, yb = np.asarray(a["hold_success"])[m(a)], np.asarray(b["hold_success"])[m(b)]
    table = [[ya.sum(), len(ya) - ya.sum()], [yb.sum(), len(yb) - yb.sum()]]
    assert row["p_fisher"] == pytest.approx(scipy.stats.fisher_exact(table).pvalue, rel=1e-9)
  # Holm over the two configurations: the smaller p doubled, the larger kept (or raised to it).
  ps = sorted(row["p_welch"] for row in r["configs"])
  holm = sorted(row["p_holm"] for row in r["configs"])
  assert holm[0] == pytest.approx(min(1.0, 2 * ps[0]))
  assert holm[1] == pytest.approx(max(holm[0], ps[1]))
  # Overall: all 6 models of each run, one rate per (config, seed).
  xa, xb = _per_model_rates(a, ["beta", "eps_delta"]), _per_model_rates(b, ["beta", "eps_delta"])
  assert r["overall"]["models_a"] == 6
  assert r["overall"]["p_welch"] == pytest.approx(scipy.stats.ttest_ind(xa, xb, equal_var=False).pvalue, rel=1e-9)
  # Paired by model (config, seed): both runs have the same 6 models, in the same order here.
  assert r["overall"]["models_paired"] == 6
  assert r["overall"]["p_paired"] == pytest.approx(scipy.stats.ttest_rel(xb, xa).pvalue, rel=1e-9)
  sphere = next(row for row in r["object_types"] if row["object_type"] == "sphere")
  xa, xb = _per_model_rates(a, ["beta", "eps_delta"], "sphere"), _per_model_rates(b, ["beta", "eps_delta"], "sphere")
  assert sphere["p_welch"] == pytest.approx(scipy.stats.ttest_ind(xa, xb, equal_var=False).pvalue, rel=1e-9)


def test_compare_runs_verdict_same_and_shifted_physics():
  a = make_results(seed=3, configs=("eps_delta",))
  same = stats.compare_runs(a, make_results(seed=4, configs=("eps_delta",)))
  assert same["indistinguishable"], same["overall"]
  # Another run where every grasp of eps_delta drops with probability 0.5: clearly worse, detected.
  b = make_results(seed=4, configs=("eps_delta",))
  rng = np.random.default_rng(0)
  b["hold_success"] = np.asarray(b["hold_success"]) * (rng.random(len(b["hold_success"])) < 0.5)
  diff = stats.compare_runs(a, b)
  assert not diff["indistinguishable"]
  assert diff["overall"]["p_fisher"] < 1e-6 and diff["overall"]["diff"] < -0.2


def test_compare_runs_excludes_nonfinite_and_reports_configs_of_one_run():
  a = make_results(seed=5, p_nonfinite=0.1, configs=("eps_delta", "beta"))
  b = make_results(seed=6, p_nonfinite=0.0, configs=("eps_delta", "none"))
  r = stats.compare_runs(a, b)
  assert [row["config"] for row in r["configs"]] == ["eps_delta"]
  assert r["only_a"] == ["beta"] and r["only_b"] == ["none"]
  row = r["configs"][0]
  assert row["models_paired"] == len(SEEDS) and r["overall"]["models_paired"] == len(SEEDS)
  n_bad = int(np.asarray(a["nonfinite"])[np.asarray(a["config"]) == "eps_delta"].sum())
  assert n_bad > 0 and row["nonfinite_a"] == n_bad and row["grasps_a"] == len(SEEDS) * N_CASES - n_bad
  with pytest.raises(ValueError, match="not in both runs"):
    stats.compare_runs(a, b, configs=["beta"])


def test_compare_runs_cli(tmp_path, capsys):
  from tools import compare_runs as cli
  for name, seed in (("a", 7), ("b", 8)):
    (tmp_path / name).mkdir()
    stats.save_table(make_results(seed=seed, configs=("eps_delta",)), tmp_path / name / "test_results.csv")
  rc = cli.main([str(tmp_path / "a"), str(tmp_path / "b"), "--json", str(tmp_path / "c.json")])
  out = capsys.readouterr().out
  assert rc == 0 and "verdict at alpha 0.05: indistinguishable" in out and "| eps_delta |" in out
  assert json.loads((tmp_path / "c.json").read_text())["indistinguishable"] is True
  assert cli.main([str(tmp_path / "a"), str(tmp_path / "b"), "--configs", "beta"]) == 2
  assert "not in both runs" in capsys.readouterr().err
  with pytest.raises(SystemExit, match="no test results"):
    cli.main([str(tmp_path / "a"), str(tmp_path / "missing")])
