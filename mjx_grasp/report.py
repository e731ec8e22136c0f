"""``report.md``: a run's settings and results beside its study's reference numbers (the paper's by default).

The report is built only from the dict of :func:`mjx_grasp.stats.summarize`, the figure paths of
:func:`mjx_grasp.plots.make_figures`, a free-form ``config_info`` mapping (seeds, steps, card, versions, ...) and
the run's study (:class:`mjx_grasp.specs.Study`; its ``paper`` table), so it can be regenerated from a run directory
without jax or MuJoCo. A number the study does not give has no column or sentence: a study without reference
numbers gives a report of the run's results alone.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from mjx_grasp import specs
from mjx_grasp.names import END_REASONS
from mjx_grasp.specs import Study
from mjx_grasp.stats import ALL

#: ``config_info`` keys read for the protocol comparison (first present wins).
SEED_KEYS = ("n_seeds", "seeds")
STEP_KEYS = ("total_env_steps", "env_steps", "steps")

_OBJECT_ORDER = (ALL, "box", "cylinder", "sphere")
_SIGNIFICANCE = 0.01  # the paper's threshold ("p < 0.01")
#: The protocol sizes of a study's ``paper`` table that :func:`protocol_gaps` compares with.
_PROTOCOL_KEYS = ("n_seeds", "total_env_steps", "n_test_cases")


def _num(v: Any) -> float:
  return math.nan if v is None else float(v)


def _pct(v: Any, digits: int = 1) -> str:
  """Fraction -> percent text; '—' for missing."""
  v = _num(v)
  return "—" if not math.isfinite(v) else f"{100.0 * v:.{digits}f}"


def _pct_pm(rate: Any, se: Any) -> str:
  """'83.1 ± 2.4' (±2 SE, in percent) or just the rate when the SE is undefined."""
  r, s = _num(rate), _num(se)
  if not math.isfinite(r):
    return "—"
  return f"{100 * r:.1f} ± {200 * s:.1f}" if math.isfinite(s) else f"{100 * r:.1f}"


def _paper_val(v: Any) -> str:
  """A paper number (already in percent) or '—' where the paper gives none."""
  return "—" if v is None else f"{float(v):.1f}"


def format_pvalue(p: Any, paper: bool = False) -> str:
  """p-value text: scientific notation below 1e-3, three decimals above; the paper's exact zero as '≈ 0.0'."""
  p = _num(p)
  if not math.isfinite(p):
    return "—"
  if p == 0.0:
    return "≈ 0.0" if paper else "0 (below float range)"
  return f"{p:.2e}" if p < 1e-3 else f"{p:.3f}"


def _table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> list[str]:
  lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
  lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
  return lines


def _flatten(d: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
  out = []
  for k, v in d.items():
    if isinstance(v, Mapping):
      out += _flatten(v, f"{prefix}{k}.")
    else:
      out.append((f"{prefix}{k}", v))
  return out


def _first(d: Mapping[str, Any], keys: Sequence[str]) -> Any:
  for k in keys:
    if k in d and d[k] is not None:
      v = d[k]
      # A list of seed ids counts as that many seeds.
      return len(v) if isinstance(v, (list, tuple)) else v
  return None


def _figure_items(figure_paths: Any) -> list[tuple[str, Path]]:
  """Accept {key: path}, [(label, path)] or [path]; returns (label, path) pairs."""
  if figure_paths is None:
    return []
  if isinstance(figure_paths, Mapping):
    return [(str(k), Path(v)) for k, v in figure_paths.items()]
  items = []
  for item in figure_paths:
    if isinstance(item, (tuple, list)):
      items.append((str(item[0]), Path(item[1])))
    else:
      items.append((Path(item).stem, Path(item)))
  return items


def figure_caption(key: str) -> str:
  """Caption for a figure key of :func:`mjx_grasp.plots.make_figures` (other keys are returned as given)."""
  names = {"hold_success": "hold success", "lift_success": "lift success"}
  if key.startswith("train_"):
    rest = key[len("train_"):]
    # Experiment names may contain underscores, so split off a known metric suffix rather than the first "_".
    for metric, name in names.items():
      if rest.endswith("_" + metric):
        return f"Training curves, {rest[:-len(metric) - 1]} experiment: {name} per object type"
    return f"Training curves: {rest}"
  if key.startswith("test_by_case_"):
    return f"Test results, {key[len('test_by_case_'):]} experiment: success by wrist-error case and object type"
  if key.startswith("test_overall_"):
    return f"Test results, {key[len('test_overall_'):]} experiment: overall success per object type"
  return key


def _rel(path: Path, run_dir: Path) -> str:
  # Relative links keep the report valid when the run directory is moved or copied off the machine.
  return Path(os.path.relpath(Path(path).resolve(), run_dir.resolve())).as_posix()


def has_reference(paper: Mapping[str, Any]) -> bool:
  """Whether a study's ``paper`` table gives any reference number (a protocol size, a success rate, a difference,
  a p-value)."""
  return (any(paper.get(k) is not None for k in _PROTOCOL_KEYS)
          or any(v is not None for per in (paper.get("hold_success") or {}).values() for v in per.values())
          or bool(paper.get("differences")) or bool(paper.get("pvalues")))


def protocol_gaps(stats: Mapping[str, Any], config_info: Mapping[str, Any], paper: Mapping[str, Any] | None = None,
                  study: Study = specs.PAPER_STUDY) -> list[str]:
  """Ways in which this run is smaller than the study's reference protocol (empty if none is known).

  Args:
    stats: dict of :func:`mjx_grasp.stats.summarize`.
    config_info: run settings; seeds are read from ``n_seeds``/``seeds`` or, failing that, from the data, and
      steps from ``total_env_steps``/``env_steps``/``steps``.
    paper: reference numbers overriding the study's (default ``study.paper``).
    study: the run's study (default: the paper's); a size its ``paper`` table does not give is not compared.

  Returns:
    One sentence per gap.
  """
  paper = study.paper if paper is None else paper
  gaps = []
  if paper.get("n_seeds") is not None:
    data_seeds = [v for v in (stats.get("n_seeds") or {}).values()]
    seeds = min(data_seeds) if data_seeds else _first(config_info, SEED_KEYS)
    if seeds is not None and int(seeds) < paper["n_seeds"]:
      gaps.append(f"{int(seeds)} seed(s) per configuration (the paper: {paper['n_seeds']})")
  if paper.get("total_env_steps") is not None:
    steps = _first(config_info, STEP_KEYS)
    if steps is None:
      gaps.append("the number of training steps per model is not recorded")
    elif int(steps) < paper["total_env_steps"]:
      gaps.append(f"{int(steps):,} env steps per model (the paper: {paper['total_env_steps']:,})")
  cases = [v for v in (stats.get("n_cases") or {}).values()]
  if paper.get("n_test_cases") is not None and cases and min(cases) < paper["n_test_cases"]:
    gaps.append(f"{min(cases)} test cases per model (the paper: {paper['n_test_cases']})")
  return gaps


def _rates_table(exp: Mapping[str, Any], paper: Mapping[str, Any]) -> list[str]:
  """The success rates of an experiment's labels per object type, with the reference's beside them where it gives
  any for these labels and object types."""
  rates = exp["rates"]
  objects = [o for o in _OBJECT_ORDER if any(o in rates[lab] for lab in exp["labels"])]
  objects += sorted({o for lab in exp["labels"] for o in rates[lab]} - set(objects))
  paper_hold = paper.get("hold_success") or {}
  with_paper = any(paper_hold.get(lab, {}).get(o) is not None for lab in exp["labels"] for o in objects)
  header = ["Framework", "Config", "Seeds"]
  for o in objects:
    name = "All" if o == ALL else o
    header += [f"{name} (run)", f"{name} (paper)"] if with_paper else [name]
  rows = []
  for lab in exp["labels"]:
    overall = rates[lab].get(ALL, {}).get(ALL, {})
    row = [lab, exp["configs"][lab], overall.get("n_seeds", "—")]
    for o in objects:
      r = rates[lab].get(o, {}).get(ALL)
      row.append(_pct_pm(r["rate"], r["se"]) if r else "—")
      if with_paper:
        row.append(_paper_val(paper_hold.get(lab, {}).get(o)))
    rows.append(row)
  metric = exp.get("metric", "hold_success").replace("_", " ")
  return ([f"Test {metric} [%], all wrist-error cases (run: mean over seeds ± 2 SE across seeds):", ""]
          + _table(header, rows) + [""])


def _differences_table(exp: Mapping[str, Any], paper: Mapping[str, Any]) -> list[str]:
  refs = paper.get("differences") or {}
  with_paper = any(key in refs for key in exp["differences"])
  rows = []
  for key, d in exp["differences"].items():
    diff, se = _num(d["diff"]), _num(d["se"])
    run = "—" if not math.isfinite(diff) else (
        f"{100 * diff:+.1f} ± {200 * se:.1f}" if math.isfinite(se) else f"{100 * diff:+.1f}")
    p = refs.get(key)
    rows.append([f"{d['label_a']} − {d['label_b']}", run] + (["—" if p is None else f"{p:+.1f}"] if with_paper
                                                               else []))
  header = ["Difference", "This run"] + (["Paper"] if with_paper else [])
  return (["Differences of overall success [percentage points] (run: ± 2 SE of the seed-paired difference):", ""]
          + _table(header, rows) + [""])


def _tests_table(exp: Mapping[str, Any], paper: Mapping[str, Any]) -> list[str]:
  refs = paper.get("pvalues") or {}
  with_paper = any(key in refs for key in exp["tests"])
  rows = []
  for key, t in exp["tests"].items():
    p_run = _num(t["pvalue"])
    sig = "—" if not math.isfinite(p_run) else ("yes" if p_run < _SIGNIFICANCE else "no")
    stat, mean_diff = _num(t["statistic"]), _num(t["mean_diff"])
    rows.append([f"μ({t['label_a']}) > μ({t['label_b']})", t["n"], "—" if not math.isfinite(stat) else
                 f"{stat:.2f}", f"{100 * mean_diff:+.2f}" if math.isfinite(mean_diff) else "—",
                 format_pvalue(p_run), sig] + ([format_pvalue(refs.get(key), paper=True)] if with_paper else []))
  header = ["Test", "Pairs", "t", "Mean diff [pts]", "p (run)", f"p < {_SIGNIFICANCE}"]
  header += ["p (paper)"] if with_paper else []
  return (["One-sided paired t-tests on per-grasp outcomes (pairs matched by seed and case; nonfinite pairs "
           "dropped):", ""] + _table(header, rows) + [""])


def _experiment_section(name: str, exp: Mapping[str, Any], paper: Mapping[str, Any]) -> list[str]:
  lines = [f"### {name.capitalize()} experiment", ""]
  if exp.get("missing"):
    lines += [f"Frameworks without data in this run: {', '.join(exp['missing'])}.", ""]
  if not exp["labels"]:
    return lines + ["No configuration of this experiment was run.", ""]
  lines += _rates_table(exp, paper)
  if exp.get("differences"):
    lines += _differences_table(exp, paper)
  if exp.get("tests"):
    lines += _tests_table(exp, paper)
  return lines


#: Heading of the rendered-episodes section (``add_renders`` replaces the section under it).
RENDERS_HEADING = "## Rendered test episodes"

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".gif", ".svg", ".webp")


def _embed(label: str, path: str | os.PathLike, run_dir: Path) -> str:
  """Markdown that shows an image (or links a video or other file) relative to ``run_dir``."""
  p = Path(path)
  if not p.is_file():
    return f"({label}: file missing: {p})"
  rel = _rel(p, run_dir)
  return f"![{label}]({rel})" if p.suffix.lower() in _IMAGE_SUFFIXES else f"[{label}]({rel})"


def renders_section(renders: Mapping[str, Sequence[Sequence[Any]]], run_dir: str | os.PathLike) -> list[str]:
  """Markdown lines of the rendered-episodes section.

  Args:
    renders: ``{object type: [(label, animation, signals) or (label, path), ...]}`` as from
      :func:`mjx_grasp.render.render_report_examples`; an animation and its signals strip are shown side by side.
    run_dir: the directory links are relative to.
  """
  run_dir = Path(run_dir)
  lines = [RENDERS_HEADING, "",
           "Test episodes re-simulated from the checkpoints with the deterministic policy "
           "(`python -m mjx_grasp.render`): contact points and normals drawn at the pads (arrows grow with the "
           "normal force), the stage and the outcome in the caption; beside each, the signals the reward saw "
           "(stages shaded: grey reset, blue refine, orange lift, green hold).", ""]
  for obj, items in renders.items():
    lines += [f"### {obj}", ""]
    if not items:
      lines += ["No scored test episode of this object type.", ""]
      continue
    rows = []
    for item in items:
      label, *paths = item
      rows.append([str(label)] + [_embed(str(label), p, run_dir) for p in paths] + [""] * (2 - len(paths)))
    lines += _table(["Episode", "Animation", "Signals"], rows) + [""]
  return lines


def add_renders(run_dir: str | os.PathLike, renders: Mapping[str, Sequence[Sequence[Any]]]) -> Path:
  """Put the rendered-episodes section into ``run_dir/report.md`` (replacing an earlier one; the rest is kept).

  Returns:
    Path of the report (created with only this section if there was none).
  """
  run_dir = Path(run_dir)
  path = run_dir / "report.md"
  text = path.read_text() if path.is_file() else "# Grasp refinement sweep: results\n"
  lines = text.splitlines()
  if RENDERS_HEADING in lines:
    start = lines.index(RENDERS_HEADING)
    end = next((k for k in range(start + 1, len(lines)) if lines[k].startswith("## ")), len(lines))
    lines = lines[:start] + lines[end:]
  while lines and not lines[-1].strip():
    lines.pop()
  path.write_text("\n".join(lines + [""] + renders_section(renders, run_dir)))
  return path


def end_reasons_section(table: Mapping[str, Any]) -> list[str]:
  """The table of why test episodes ended, per configuration and object type (``stats.end_reasons``)."""
  if not table:
    return []
  reasons = [r for r in END_REASONS if any(r in v["reasons"] for c in table.values() for v in c.values())]
  lines = ["## Why test episodes ended", "",
           "Counts of test episodes by end reason; 'held' is a hold success. Slip: the median displacement of a held "
           "object in the palm frame over the hold (mm).", ""]
  rows = [[c, o, v["n"], *[v["reasons"].get(r, 0) for r in reasons],
           "—" if v["hold_slip_mm_median"] is None else f"{v['hold_slip_mm_median']:.2f}"]
          for c, per in table.items() for o, v in per.items()]
  return lines + _table(["Config", "Object", "Cases", *reasons, "Slip (mm)"], rows) + [""]


def _settings_section(stats_dict: Mapping[str, Any], config_info: Mapping[str, Any]) -> list[str]:
  settings = _flatten(config_info)
  seeds = stats_dict.get("n_seeds") or {}
  cases = stats_dict.get("n_cases") or {}
  settings += [("configurations in results", ", ".join(stats_dict.get("configs", [])) or "—"),
               ("seeds with test results per configuration",
                ", ".join(f"{c}: {n}" for c, n in seeds.items()) or "—"),
               ("test cases per model", ", ".join(sorted({str(v) for v in cases.values()})) or "—")]
  return ["## Settings", ""] + _table(["Setting", "Value"], [(k, v) for k, v in settings]) + [""]


def _protocol_note(stats_dict: Mapping[str, Any], config_info: Mapping[str, Any], paper: Mapping[str, Any]
                   ) -> list[str]:
  """The run's size against the reference protocol's: its gaps, or that it matches; nothing where the study gives
  no protocol size."""
  gaps = protocol_gaps(stats_dict, config_info, paper)
  if gaps:
    return ["> **Not the paper's protocol.** This run has " + "; ".join(gaps) + ". Its success rates, "
            "differences and p-values are therefore not comparable in magnitude with the paper's (fewer seeds "
            "give wider error bars and larger p-values; fewer training steps give less trained policies). Read "
            "the side-by-side numbers as a check of direction and plumbing only.", ""]
  if all(paper.get(k) is not None for k in _PROTOCOL_KEYS):
    return [f"The run matches the paper's protocol in size ({paper['n_seeds']} seeds, "
            f"{paper['total_env_steps']:,} steps per model, {paper['n_test_cases']} test cases).", ""]
  return []


def _results_section(stats_dict: Mapping[str, Any], paper: Mapping[str, Any]) -> list[str]:
  if has_reference(paper):
    source = f"Paper: {paper['source']}. " if paper.get("source") else ""
    lines = ["## Results beside the paper", "",
             f"{source}Paper numbers are printed as given (percent); '—' marks a number the paper does not state. "
             "This run's error margins are ±2 standard errors across seeds (the paper's plots show seaborn's "
             "bootstrap interval over grasps).", ""]
  else:
    lines = ["## Results", "", "Error margins are ±2 standard errors across seeds.", ""]
  for name, exp in (stats_dict.get("experiments") or {}).items():
    lines += _experiment_section(name, exp, paper)
  lift = (stats_dict.get("success") or {}).get("lift_success")
  if lift:
    rows = [[r["config"], _pct_pm(r["rate"], r["se"])] for r in lift
            if r["object_type"] == ALL and r["wrist_case"] == ALL]
    lines += ["### Lift success (all objects and cases)", ""]
    lines += _table(["Config", "Lift success [%] (± 2 SE)"], rows) + [""]
  return lines


def _unscored_section(stats_dict: Mapping[str, Any]) -> list[str]:
  lines = ["## Cases not scored", "",
           "Nonfinite cases (the physics state became non-finite) are excluded from rates and t-tests. Knocked-over "
           "objects at reset get a new wrist error of the same norms; the counts say how often.", ""]
  counts = stats_dict.get("counts") or {}
  rows = [[c, v["n_cases"], v["n_nonfinite"], v["n_knocked_cases"], v["knocked_retries"]]
          for c, v in counts.items()]
  return lines + _table(["Config", "Cases", "Nonfinite", "Cases with knocked retries", "Knocked retries"], rows) + [""]


def _media_sections(figure_paths: Any, media: Sequence[tuple[str, str | os.PathLike]] | None,
                    renders: Mapping[str, Sequence[Sequence[Any]]] | None, run_dir: Path) -> list[str]:
  lines: list[str] = []
  figures = _figure_items(figure_paths)
  if figures:
    lines += ["## Figures", ""]
    for label, path in figures:
      if Path(path).is_file():
        lines += [f"**{figure_caption(label)}**", "", f"![{label}]({_rel(path, run_dir)})", ""]
      else:
        lines += [f"- {label}: figure missing ({path})", ""]
  if renders:
    lines += renders_section(renders, run_dir)
  if media:
    lines += ["## Media", ""]
    for label, path in media:
      rel = _rel(Path(path), run_dir)
      if Path(path).suffix.lower() in _IMAGE_SUFFIXES:
        lines += [f"![{label}]({rel})", ""]
      else:
        lines += [f"- [{label}]({rel})", ""]
  return lines


def write_report(run_dir: str | os.PathLike, stats_dict: Mapping[str, Any], figure_paths: Any,
                 config_info: Mapping[str, Any], paper: Mapping[str, Any] | None = None,
                 media: Sequence[tuple[str, str | os.PathLike]] | None = None, title: str | None = None,
                 renders: Mapping[str, Sequence[Sequence[Any]]] | None = None,
                 study: Study = specs.PAPER_STUDY) -> Path:
  """Write ``run_dir/report.md``.

  Args:
    run_dir: the run directory (created if needed); links in the report are relative to it.
    stats_dict: dict of :func:`mjx_grasp.stats.summarize` (or its JSON round trip).
    figure_paths: ``{key: path}`` as from :func:`mjx_grasp.plots.make_figures`, or a list of paths or of
      (label, path) pairs.
    config_info: run settings shown verbatim (nested mappings flattened to dotted keys), e.g. n_seeds,
      total_env_steps, device, versions; see :func:`protocol_gaps` for the keys it reads.
    paper: reference numbers overriding the study's (default ``study.paper``).
    media: optional (label, path) pairs (images, videos) to embed or link after the figures.
    title: report title.
    renders: optional rendered test episodes per object type (see :func:`renders_section`), shown after the
      figures.
    study: the run's study (default: the paper's): its reference numbers stand beside the run's; those it does
      not give have no column or sentence.

  Returns:
    Path of the written report.
  """
  paper = study.paper if paper is None else paper
  run_dir = Path(run_dir)
  run_dir.mkdir(parents=True, exist_ok=True)
  lines = [f"# {title or 'Grasp refinement sweep: results'}", ""]
  lines += _settings_section(stats_dict, config_info)
  lines += _protocol_note(stats_dict, config_info, paper)
  lines += _results_section(stats_dict, paper)
  lines += _unscored_section(stats_dict)
  lines += end_reasons_section(stats_dict.get("end_reasons") or {})
  lines += _media_sections(figure_paths, media, renders, run_dir)
  out = run_dir / "report.md"
  out.write_text("\n".join(lines))
  return out
