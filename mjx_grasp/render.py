"""See a grasp: replay test episodes of a trained model, render them and plot the signals the reward saw.

    python -m mjx_grasp.render --run runs/smoke --config eps_delta --seed 0 --cases A,D,H --objects box,sphere \\
        --out renders/
    python -m mjx_grasp.render --run runs/smoke --report-examples   # one success and one failure per object type

An episode is re-simulated with the project's own MJX env (one env, jitted) and the model's deterministic policy
from the run's newest checkpoint, with the same reset key as the sweep's test (seed k's test keys derive from its
own model key). Every 1/60 s tick of the env records the MJX state through a host callback: qpos, wrist controls,
the reduced pad contacts (positions, normals, normal forces), epsilon_f, epsilon_tau, delta_cur, delta_task, the
reward sample and the stage; nothing is interpolated. The recorded qpos is then copied into a MuJoCo C ``MjData``
of the same MJCF (``model.load_mj_model`` with the case's object size and mass) and drawn by MuJoCo's offscreen
renderer, with each touching pad's contact point and normal added to the scene (the arrow grows with the normal
force) and a caption with the time, the stage and the outcome.

Per episode it writes ``<name>.gif`` (or ``.mp4`` with ``--format mp4`` where ffmpeg is on PATH),
``<name>_signals.png`` (epsilon_f, epsilon_tau, delta, the reward, the per-pad normal forces and the wrist's
position error over time, stages shaded) and ``<name>_trace.npz`` (the per-tick record, see ``EpisodeTrace``);
``manifest.json`` lists the episodes of the directory with their frame counts and outcomes.

Rendering backend: ``MUJOCO_GL`` if set, else EGL on a machine with an NVIDIA device and OSMesa otherwise (each
probed in a subprocess; the first that works is used).

The re-simulation runs one env where the sweep's test ran a batch of models and cases, so floating-point rounding
can differ and a chaotic contact can end differently; the caption then names the recorded outcome too and a
WARNING line says so.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

# MuJoCo and the modules built on it are imported inside functions: the GL backend must be chosen before MuJoCo is
# first imported, and --help and option errors answer without loading it.
from mjx_grasp import results as results_lib
from mjx_grasp.names import TERM_NAMES
from mjx_grasp.results import RunDir
from mjx_grasp.schedule import TICK
from mjx_grasp.study import plan as study_plan
from mjx_grasp.study import programs as study_programs
from mjx_grasp.study.plan import UserError
from mjx_grasp.study.progress import hms
from mjx_grasp.types import OBJECT_TYPES, PADS, WRIST_CASES


#: Stage names by ``mjx_grasp.types.Stage`` value.
STAGE_NAMES = {0: "refine", 1: "lift", 2: "hold", 3: "done", 4: "approach", 5: "close", 6: "settle"}
#: Shading of the signals strip per stage group.
_STAGE_COLORS = {"reset": "#dddddd", "refine": "#cfe3ff", "lift": "#ffe2c4", "hold": "#d4f2d0"}
_PAD_COLORS = ("#444444", "#1f77b4", "#6baed6", "#d62728", "#ff9896", "#2ca02c", "#98df8a")

#: Subdirectory of a run that :func:`render_report_examples` writes into.
RENDERS_DIR = "renders"
#: Default render size and playback (frames per simulated second, shown in real time).
DEFAULT_WIDTH, DEFAULT_HEIGHT, DEFAULT_FPS = 480, 360, 20
#: How long the last frame stays up (ms), so the outcome can be read.
FINAL_FRAME_MS = 1200

_PROBE = ("import mujoco; r = mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 16, 16); "
          "r.render(); r.close()")


# ----------------------------------------------------------------------------------------------------------------
# Offscreen GL backend.


def _has_nvidia_device() -> bool:
  return any(Path("/dev").glob("nvidia[0-9]*"))


def gl_candidates() -> list[str]:
  """GL backends to try, in order: ``MUJOCO_GL`` alone if set, else EGL first on a GPU machine, OSMesa first else."""
  chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
  if chosen:
    return [chosen]
  return ["egl", "osmesa"] if _has_nvidia_device() else ["osmesa", "egl"]


@functools.lru_cache(maxsize=None)
def _probe(backend: str) -> tuple[bool, str]:
  env = dict(os.environ, MUJOCO_GL=backend)
  if os.environ.get("PYOPENGL_PLATFORM", "").lower() not in ("", backend):
    env.pop("PYOPENGL_PLATFORM")
  try:
    r = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120)
  except (OSError, subprocess.SubprocessError) as e:
    return False, f"{type(e).__name__}: {e}"
  tail = (r.stderr.strip().splitlines() or [""])[-1]
  return r.returncode == 0, tail


def find_gl_backend() -> str | None:
  """The first backend of :func:`gl_candidates` that can create an offscreen context here, or None."""
  for b in gl_candidates():
    if _probe(b)[0]:
      return b
  return None


def gl_problem() -> str:
  """Why no backend works (one line per backend tried)."""
  return "; ".join(f"{b}: {_probe(b)[1] or 'failed'}" for b in gl_candidates())


def setup_gl() -> str:
  """Choose the GL backend for this process (sets ``MUJOCO_GL`` when unset) and return it.

  Raises:
    RenderUnavailable: no backend works (the message says what each one reported).
  """
  backend = find_gl_backend()
  if backend is None:
    raise RenderUnavailable(f"no offscreen OpenGL backend works on this machine ({gl_problem()}); install OSMesa "
                            "(e.g. apt-get install libosmesa6) or run on a machine with an NVIDIA GPU (EGL)")
  os.environ.setdefault("MUJOCO_GL", backend)
  return backend


class RenderUnavailable(RuntimeError):
  """No offscreen OpenGL backend can be used here."""


def make_renderer(model, width: int, height: int):
  """A ``mujoco.Renderer`` on the backend of :func:`setup_gl`.

  MuJoCo fixes its GL context class when it is first imported; when that happened before ``MUJOCO_GL`` was chosen
  (e.g. in a process that imported MuJoCo for simulation), the chosen backend's context class is used for this
  renderer instead.
  """
  backend = setup_gl()
  import mujoco

  try:
    from mujoco.rendering.classic import gl_context as glc
  except ImportError:  # other layouts of the bindings
    from mujoco import gl_context as glc
  model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
  model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
  if getattr(glc, "_MUJOCO_GL", backend) == backend or backend not in ("egl", "osmesa"):
    return mujoco.Renderer(model, height, width)
  if backend == "osmesa":
    from mujoco.osmesa import GLContext
  else:
    from mujoco.egl import GLContext
  saved = glc.GLContext
  glc.GLContext = GLContext
  try:
    return mujoco.Renderer(model, height, width)
  finally:
    glc.GLContext = saved


# ----------------------------------------------------------------------------------------------------------------
# Episodes to render.


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
  """One test episode of one model.

  Attributes:
    config: configuration name.
    seed: seed id.
    index: row of the case among the run's test cases (its reset key's index).
    case_id: row of the case in the full test-case file.
    object_type: "box", "cylinder" or "sphere".
    wrist_case: letter A-H.
    recorded: the run's test-results row of this episode (strings), or None.
  """

  config: str
  seed: int
  index: int
  case_id: int
  object_type: str
  wrist_case: str
  recorded: Mapping[str, str] | None = None

  @property
  def name(self) -> str:
    """File stem of the episode's outputs."""
    return f"{self.config}_seed{self.seed}_{self.object_type}_{self.wrist_case}_case{self.case_id}"


@dataclasses.dataclass
class RunInfo:
  """A run directory opened for rendering: its settings, test cases and test results.

  Attributes:
    run: the RunDir.
    record: config.json.
    spec: the SweepSpec that reproduces the run's test cases and configs.
    cases: (N,) GraspCase of the run's test cases (numpy leaves).
    results: rows of test_results.csv (empty if the run has none yet).
    cache: the compiled programs the rendering builds and reuses (the group's programs, the env's jitted reset and
      recording step), owned by the caller of :func:`open_run`.
  """

  run: RunDir
  record: dict[str, Any]
  spec: Any
  cases: Any
  results: list[dict[str, str]]
  cache: study_programs.ProgramCache = dataclasses.field(default_factory=study_programs.ProgramCache)

  @property
  def configs(self) -> list[str]:
    return list(self.record["configs"])

  @property
  def seeds(self) -> list[int]:
    return [int(s) for s in self.record["seeds"]]

  @property
  def num_cases(self) -> int:
    return int(np.shape(self.cases.mass)[0])

  def recorded(self, config: str, seed: int, case_id: int) -> dict[str, str] | None:
    for r in self.results:
      if r.get("config") == config and r.get("seed") == str(seed) and r.get("case_id") == str(case_id):
        return r
    return None


def open_run(run_dir: str | os.PathLike, cache: study_programs.ProgramCache | None = None) -> RunInfo:
  """Read a sweep's run directory (config.json, test cases, test results); rendering from it keeps its compiled
  programs in ``cache`` (None: new ones; the sweep passes its own, whose group programs the rendering reuses).

  Raises:
    UserError: not a run directory, or its test cases cannot be rebuilt as they were.
  """
  run = RunDir(run_dir)
  if not run.path.is_dir():
    raise UserError(f"--run {run.path}: no such directory")
  if not run.exists():
    raise UserError(f"--run {run.path} is not a sweep run directory ({results_lib.CONFIG_JSON} is missing); "
                    "make one with python -m mjx_grasp.sweep --out DIR")
  record = run.read_config()
  cases_info = record.get("cases") or {}
  source = str(cases_info.get("source", ""))
  spec = study_plan.SweepSpec.from_record(record)
  try:
    cases, info = study_plan.load_test_cases(spec)
  except (OSError, ValueError) as e:
    raise UserError(f"cannot rebuild the test cases of {run.path}: {e}") from e
  if cases_info.get("sha256") and info["sha256"] != cases_info["sha256"]:
    raise UserError(f"the test cases of {run.path} ({source}) differ from the ones it was tested on (sha256 "
                    "mismatch); the case file changed since the run")
  import jax

  cases = jax.tree_util.tree_map(np.asarray, cases)
  results = results_lib.read_csv(run.test_results_path)[1] if run.test_results_path.is_file() else []
  return RunInfo(run=run, record=record, spec=spec, cases=cases, results=results,
                 cache=study_programs.ProgramCache() if cache is None else cache)


def _parse_choices(option: str, text: str, allowed: Sequence[str], what: str, *, upper: bool) -> list[str]:
  """Comma-separated choices of ``option`` in the order given, duplicates dropped; each must be in ``allowed``."""
  out = []
  for part in text.split(","):
    p = part.strip().upper() if upper else part.strip().lower()
    if not p:
      continue
    if p not in allowed:
      raise UserError(f"{option}: {part.strip()!r} is not {what}; choose from {','.join(allowed)}")
    if p not in out:
      out.append(p)
  if not out:
    raise UserError(f"{option} needs at least one of {','.join(allowed)}")
  return out


def _parse_letters(text: str) -> list[str]:
  return _parse_choices("--cases", text, WRIST_CASES, "a wrist-error case letter (A-H)", upper=True)


def _parse_objects(text: str | None) -> list[str]:
  if text is None:
    return list(OBJECT_TYPES)
  return _parse_choices("--objects", text, OBJECT_TYPES, "an object type", upper=False)


def resolve_model(info: RunInfo, config: str, seed: int) -> tuple[str, int]:
  """Canonical (config, seed) of a model of the run.

  Raises:
    UserError: the configuration or the seed is not in the run (the message lists the run's).
  """
  name = study_plan.ALIASES.get(config.strip(), config.strip())
  if name not in info.configs:
    raise UserError(f"--config: unknown configuration {config!r} for this run; choose from {info.configs}")
  if seed not in info.seeds:
    raise UserError(f"--seed: unknown seed {seed} for this run; choose from {info.seeds}")
  return name, seed


def select_episodes(info: RunInfo, config: str, seed: int, letters: Sequence[str], objects: Sequence[str],
                    per_case: int = 1) -> list[EpisodeSpec]:
  """Test episodes of model (config, seed) whose case letter is in ``letters`` and object in ``objects``.

  Args:
    per_case: episodes kept per (object type, letter): the first objects of that type in test-set order.

  Raises:
    UserError: unknown config or seed, or no test case of the run matches.
  """
  config, seed = resolve_model(info, config, seed)
  types = np.asarray(info.cases.object_type)
  letters_of = np.asarray(info.cases.wrist_case)
  ids = np.asarray(info.cases.case_id)
  out: list[EpisodeSpec] = []
  for obj in objects:
    for letter in letters:
      rows = np.nonzero((types == OBJECT_TYPES.index(obj)) & (letters_of == WRIST_CASES.index(letter)))[0]
      for i in rows[:per_case]:
        out.append(EpisodeSpec(config=config, seed=seed, index=int(i), case_id=int(ids[i]), object_type=obj,
                               wrist_case=letter, recorded=info.recorded(config, seed, int(ids[i]))))
  if not out:
    have = sorted({f"{OBJECT_TYPES[t]} {WRIST_CASES[w]}" for t, w in zip(types, letters_of) if 0 <= w < 8})
    raise UserError(f"no test case of this run is a {'/'.join(objects)} with wrist-error case "
                    f"{','.join(letters)}; the run's test set has: {', '.join(have)}")
  return out


# ----------------------------------------------------------------------------------------------------------------
# Re-simulation with per-tick recording.


@dataclasses.dataclass
class EpisodeTrace:
  """What one re-simulated episode did, per 1/60 s tick (T ticks) and per env step (S steps).

  Attributes:
    qpos: (T, nq) MJX qpos after each tick.
    wrist_ctrl: (T, 6) commanded wrist (x, y, z, yaw, pitch, roll) during each tick.
    stage: (T,) int, ``Stage`` of each tick (reset phases included).
    step: (T,) int, env step each tick belongs to.
    contact_pos, contact_normal: (T, 7, 3) reduced pad contacts (world frame).
    normal_force: (T, 7) normal force of each pad (N).
    active: (T, 7) bool.
    epsilon_f, epsilon_tau, delta_cur, delta_task, reward_sample: (T,) the tick's metrics and reward sample.
    step_reward: (S,) reward of each env step (0 in the reset phases).
    step_acting: (S,) bool, the policy acted in the step.
    outcome: lift_success, hold_success, nonfinite, invalid, retries, episode_length, return.
    case: the final GraspCase of the episode as numpy values (its wrist error is the one after any retry).
  """

  qpos: np.ndarray
  wrist_ctrl: np.ndarray
  stage: np.ndarray
  step: np.ndarray
  contact_pos: np.ndarray
  contact_normal: np.ndarray
  normal_force: np.ndarray
  active: np.ndarray
  epsilon_f: np.ndarray
  epsilon_tau: np.ndarray
  delta_cur: np.ndarray
  delta_task: np.ndarray
  reward_sample: np.ndarray
  step_reward: np.ndarray
  step_acting: np.ndarray
  outcome: dict[str, Any]
  case: dict[str, np.ndarray]

  @property
  def num_ticks(self) -> int:
    return int(self.qpos.shape[0])

  @property
  def time(self) -> np.ndarray:
    """(T,) time at the end of each tick (s)."""
    return (np.arange(self.num_ticks) + 1) * TICK

  def save(self, path: str | os.PathLike) -> Path:
    """Write the trace as a compressed ``.npz`` (arrays as named; outcome and case as JSON text)."""
    import json

    path = Path(path)
    arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("outcome", "case")}
    meta = json.dumps({"outcome": self.outcome, "case": {k: np.asarray(v).tolist() for k, v in self.case.items()}})
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, meta=np.array(meta), **arrays)
    return path

  @classmethod
  def load(cls, path: str | os.PathLike) -> "EpisodeTrace":
    """Read a trace written by :meth:`save`."""
    import json

    with np.load(path) as z:
      meta = json.loads(str(z["meta"]))
      arrays = {k: z[k] for k in z.files if k != "meta"}
    return cls(**arrays, outcome=meta["outcome"], case={k: np.asarray(v) for k, v in meta["case"].items()})


@dataclasses.dataclass
class _Program:
  env: Any
  reset: Callable
  step: Callable


def _program(info: RunInfo, cfg, policy_fn: Callable) -> _Program:
  """Jitted one-env reset, and a step that also returns each tick's record and its grasp metrics and reward sample
  (built once per ``info.cache``)."""

  def build() -> _Program:
    import jax

    from mjx_grasp import model as model_lib
    from mjx_grasp.env import GraspEnv

    env = GraspEnv(cfg=cfg, scene=model_lib.build(cfg.sim))

    def step(state, policy_params, env_params):
      nxt, ticks = env.step(state, policy_fn(policy_params, state.obs), env_params, ticks=True)
      # Every tick's terms (names.TERM_NAMES: the four metrics, eps, delta, the reward sample), as the period's reward
      # samples compute them.
      return nxt, ticks, env.reward_samples(ticks, state.case, env_params)

    return _Program(env=env, reset=jax.jit(env.reset), step=jax.jit(step))

  return info.cache.get(("render", cfg), build)


@dataclasses.dataclass
class _Model:
  cfg: Any
  reward: str
  sensing: str
  policy_fn: Callable
  policy_params: Any
  key: Any


def _group_of(info: RunInfo, config: str):
  try:
    cfgs = {n: study_plan.build_config(n, info.spec.overrides) for n in info.configs}
  except ValueError as e:
    raise UserError(f"cannot rebuild the configurations of {info.run.path}: {e}") from e
  return cfgs, next(g for g in study_plan.make_groups(cfgs, info.seeds, info.spec.shared_sensing) if config in g.configs)


def check_checkpoints(info: RunInfo, configs: Sequence[str]) -> None:
  """Raise UserError unless every configuration's group has a checkpoint in the run."""
  for config in sorted(configs):
    _, group = _group_of(info, config)
    if info.run.latest_checkpoint(group.name) is None:
      raise UserError(f"--run {info.run.path} has no checkpoints of configuration {config} (none under "
                      f"{info.run.checkpoint_dir(group.name)}/chunk_XXXX); train it first with python -m "
                      "mjx_grasp.sweep")


def load_model(info: RunInfo, config: str, seed: int, say: Callable[[str], None] = print) -> _Model:
  """The deterministic policy of model (config, seed) from its group's newest checkpoint.

  Raises:
    UserError: unknown config or seed, or the group has no checkpoint.
  """
  import jax

  from mjx_grasp import train

  config, seed = resolve_model(info, config, seed)
  check_checkpoints(info, [config])
  cfgs, group = _group_of(info, config)
  latest = info.run.latest_checkpoint(group.name)
  progs = info.cache.programs(group.cfg)
  keys = study_programs.model_keys(info.spec.base_seed, group.model_seeds)
  like = jax.eval_shape(progs.batched.init, keys, study_programs.group_params(group))
  try:
    ts, _ = train.load_checkpoint(latest[1], like, expected_meta={"group": group.name, "configs": list(group.configs),
                                                                   "seeds": list(group.seeds)})
  except ValueError as e:
    raise UserError(f"cannot load the checkpoint {latest[1]}: {e}") from e
  m = next(i for i, (c, s) in enumerate(zip(group.model_configs, group.model_seeds)) if c == config and s == seed)
  say(f"loaded {config} seed {seed} from {latest[1]} (chunk {latest[0]})")
  return _Model(cfg=group.cfg, reward=cfgs[config].env.reward.framework,
                sensing=cfgs[config].env.sensing.framework, policy_fn=progs.fns.policy_fn,
                policy_params=jax.tree_util.tree_map(lambda x: x[m], ts.policy_params), key=keys[m])


def simulate(info: RunInfo, model: _Model, ep: EpisodeSpec, say: Callable[[str], None] = print) -> EpisodeTrace:
  """Re-simulate one test episode with the model's deterministic policy, recording every tick."""
  import jax
  import jax.numpy as jnp

  prog = _program(info, model.cfg, model.policy_fn)
  case = jax.tree_util.tree_map(lambda x: jnp.asarray(x[ep.index]), info.cases)
  reset_key = jax.random.split(jax.random.fold_in(model.key, study_plan.EVAL_STREAM), info.num_cases)[ep.index]
  params = prog.env.make_params(model.reward, model.sensing)
  state = prog.reset(reset_key, case, params)
  step_reward, step_acting, records = [], [], []
  t0 = last = time.time()
  for i in range(prog.env.schedule.max_periods):
    acting = bool(state.acting)
    state, ticks, terms = prog.step(state, model.policy_params, params)
    records.append(jax.device_get((ticks, terms)))
    step_reward.append(float(state.reward))
    step_acting.append(acting)
    if time.time() - last > 10.0:
      last = time.time()
      say(f"    {ep.name}: env step {i + 1}, stage {STAGE_NAMES.get(int(state.stage), '?')}, "
          f"{time.time() - t0:.0f} s (the first step includes compilation)")
    if bool(state.done):
      break
  ticks, terms = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *records)
  step_of_tick = np.repeat(np.arange(len(records)), len(records[0][1]))
  term = {name: terms[:, k] for k, name in enumerate(TERM_NAMES)}
  outcome = {"lift_success": bool(state.lift_success), "hold_success": bool(state.hold_success),
             "nonfinite": bool(state.nonfinite), "invalid": bool(state.invalid), "retries": int(state.retries),
             "episode_length": int(state.step_count), "return": float(state.episode_return),
             "finished": bool(state.done)}
  c = ticks.contacts
  return EpisodeTrace(
      qpos=ticks.qpos.astype(np.float64), wrist_ctrl=ticks.wrist_ctrl.astype(np.float64),
      stage=ticks.stage.astype(int), step=step_of_tick, contact_pos=c.pos, contact_normal=c.normal,
      normal_force=c.force_local[..., 0], active=c.active.astype(bool), epsilon_f=term["epsilon_f"],
      epsilon_tau=term["epsilon_tau"], delta_cur=term["delta_cur"], delta_task=term["delta_task"],
      reward_sample=term["reward"],
      step_reward=np.asarray(step_reward), step_acting=np.asarray(step_acting, bool), outcome=outcome,
      case=jax.tree_util.tree_map(np.asarray, dataclasses.asdict(state.case)))


# ----------------------------------------------------------------------------------------------------------------
# Outcome text.


def outcome_text(outcome: Mapping[str, Any]) -> str:
  """Short outcome of an episode: 'hold success', 'dropped in hold', 'lift failed', 'invalid', 'non-finite'."""
  if outcome.get("nonfinite"):
    return "non-finite (not scored)"
  if outcome.get("invalid"):
    return "knocked over on every retry (not scored)"
  if outcome.get("hold_success"):
    return "hold success"
  if outcome.get("lift_success"):
    return "lifted, dropped in hold"
  return "lift failed"


def _recorded_outcome(row: Mapping[str, str]) -> dict[str, bool]:
  return {k: row.get(k) == "1" for k in ("lift_success", "hold_success", "nonfinite", "invalid")}


# ----------------------------------------------------------------------------------------------------------------
# Kinematics of the recorded states (MuJoCo C).


def _c_model(cfg, trace: EpisodeTrace):
  from mjx_grasp import model as model_lib

  obj = OBJECT_TYPES[int(trace.case["object_type"])]
  return model_lib.load_mj_model(obj, size=np.asarray(trace.case["size"], np.float64),
                                 mass=float(trace.case["mass"]), sim=cfg.sim)


def wrist_errors(cfg, trace: EpisodeTrace) -> dict[str, np.ndarray]:
  """Per-tick wrist position errors (m).

  Returns:
    ``grasp``: distance of the TCP from the error-free grasp point, both relative to the object's centre (the
    case's wrist error at the start, what refinement works on; lifting together keeps it); ``servo``: distance of
    the shell from its commanded position (the wrist servo's tracking error); ``object``: (T, 3) object position.
  """
  import mujoco

  from mjx_grasp import hand
  from mjx_grasp import model as model_lib

  m = _c_model(cfg, trace)
  d = mujoco.MjData(m)
  idx = model_lib.hand_index(m)
  # Error-free grasp: the TCP sits GRASP_OFFSET in front of the object centre (env.grasp_shell_pose, zero error).
  truth_offset = np.array([0.0, -hand.GRASP_OFFSET, 0.0])
  grasp, servo, obj = [], [], []
  for k in range(trace.num_ticks):
    d.qpos[:] = trace.qpos[k]
    mujoco.mj_kinematics(m, d)
    tcp = d.xpos[idx.shell_body] + d.xmat[idx.shell_body].reshape(3, 3) @ hand.TCP_IN_SHELL
    o = d.xpos[idx.object_body].copy()
    grasp.append(np.linalg.norm((tcp - o) - truth_offset))
    servo.append(np.linalg.norm(trace.wrist_ctrl[k, :3] - trace.qpos[k, idx.wrist_qpos[:3]]))
    obj.append(o)
  return {"grasp": np.asarray(grasp), "servo": np.asarray(servo), "object": np.asarray(obj)}


# ----------------------------------------------------------------------------------------------------------------
# Frames.


def frame_ticks(num_ticks: int, fps: float) -> np.ndarray:
  """Ticks drawn as frames at ``fps`` frames per simulated second (the last tick always included)."""
  stride = max(1, int(round(1.0 / (fps * TICK))))
  ticks = list(range(stride - 1, num_ticks, stride))
  if not ticks or ticks[-1] != num_ticks - 1:
    ticks.append(num_ticks - 1)
  return np.asarray(ticks)


def stage_labels(cfg, trace: EpisodeTrace) -> list[str]:
  """Caption text of each tick's stage: 'approach', 'close', 'settle', 'refine 3/15', 'lift 2/6', 'hold 1/6'."""
  limits = {0: cfg.env.refine_steps, 1: cfg.env.lift_steps, 2: cfg.env.hold_steps}
  out, count, prev = [], 0, None
  for k in range(trace.num_ticks):
    st, step = int(trace.stage[k]), int(trace.step[k])
    if st in limits:
      if prev is None or prev[0] != st:
        count = 0
      if prev is None or prev != (st, step):
        count += 1
      out.append(f"{STAGE_NAMES[st]} {count}/{limits[st]}")
    else:
      out.append(STAGE_NAMES.get(st, "?"))
    prev = (st, step)
  return out


#: Normal arrows: length (m) = base + per newton of normal force, capped.
ARROW_BASE, ARROW_PER_NEWTON, ARROW_MAX = 0.03, 0.005, 0.1
#: Alpha of the object in the frames, so that contacts and normals on its far side show.
OBJECT_ALPHA = 0.55


def _add_contacts(scene, pos, normal, force, active) -> None:
  """Contact points (red spheres) and normals (yellow arrows ending at the point, pointing into the object along
  the normal, longer with more normal force)."""
  import mujoco

  for p in np.nonzero(active)[0]:
    if scene.ngeom + 2 > scene.maxgeom:
      return
    point = np.asarray(pos[p], np.float64)
    n = np.asarray(normal[p], np.float64)
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, 0.006), point, np.eye(3).ravel(),
                        np.array([1.0, 0.1, 0.1, 1.0], np.float32))
    g.emission = 0.6
    scene.ngeom += 1
    length = min(ARROW_BASE + ARROW_PER_NEWTON * max(float(force[p]), 0.0), ARROW_MAX)
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                        np.array([1.0, 0.9, 0.1, 1.0], np.float32))
    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, 0.005, point - length * n, point)
    g.emission = 0.6
    scene.ngeom += 1


def _font(size: int):
  from PIL import ImageFont

  try:
    return ImageFont.load_default(size=size)
  except TypeError:  # Pillow without scalable default font
    return ImageFont.load_default()


def _caption(image: np.ndarray, lines: Sequence[tuple[str, tuple[int, int, int]]]) -> np.ndarray:
  """The frame with a caption band of text lines below it."""
  from PIL import Image, ImageDraw

  h, w = image.shape[:2]
  size = max(8, int(round(h / 22)))
  band = int(len(lines) * size * 1.3 + size * 0.5)
  canvas = Image.new("RGB", (w, h + band), (20, 20, 24))
  canvas.paste(Image.fromarray(image), (0, 0))
  draw = ImageDraw.Draw(canvas)
  font = _font(size)
  y = h + size * 0.25
  for text, color in lines:
    draw.text((max(2, size // 3), y), text, fill=color, font=font)
    y += size * 1.3
  return np.asarray(canvas)


def render_frames(cfg, trace: EpisodeTrace, ep: EpisodeSpec, ticks: np.ndarray, *, width: int, height: int,
                  outcome_line: str, outcome_ok: bool, object_path: np.ndarray,
                  say: Callable[[str], None] = print) -> list[np.ndarray]:
  """Render the given ticks of an episode as captioned RGB frames."""
  import mujoco

  from mjx_grasp import model as model_lib

  m = _c_model(cfg, trace)
  m.geom_rgba[model_lib.hand_index(m).object_geoms, 3] = OBJECT_ALPHA
  d = mujoco.MjData(m)
  renderer = make_renderer(m, width, height)
  cam = mujoco.MjvCamera()
  cam.type = mujoco.mjtCamera.mjCAMERA_FREE
  start = object_path[0]
  cam.lookat[:] = start + np.array([0.0, 0.0, 0.5 * cfg.env.lift_height])
  cam.distance = 0.6
  cam.azimuth = 165.0
  cam.elevation = -25.0
  labels = stage_labels(cfg, trace)
  frames = []
  t0 = last = time.time()
  try:
    for j, k in enumerate(ticks):
      d.qpos[:] = trace.qpos[k]
      mujoco.mj_forward(m, d)
      renderer.update_scene(d, camera=cam)
      _add_contacts(renderer.scene, trace.contact_pos[k], trace.contact_normal[k], trace.normal_force[k],
                    trace.active[k])
      img = renderer.render()
      lines = [(f"t {(k + 1) * TICK:5.2f} s  {labels[k]}", (235, 235, 235)),
               (f"{ep.object_type} {ep.wrist_case} #{ep.case_id}  {ep.config} s{ep.seed}", (180, 180, 190)),
               (outcome_line, (120, 220, 120) if outcome_ok else (240, 110, 100))]
      frames.append(_caption(img, lines))
      if time.time() - last > 10.0:
        last = time.time()
        rate = (j + 1) / (last - t0)
        say(f"    {ep.name}: frame {j + 1}/{len(ticks)}, ETA {(len(ticks) - j - 1) / rate:.0f} s")
  finally:
    renderer.close()
  return frames


def write_gif(path: Path, frames: Sequence[np.ndarray], frame_ms: float) -> None:
  """Animated GIF (looping; the last frame stays up :data:`FINAL_FRAME_MS`)."""
  from PIL import Image

  images = [Image.fromarray(f) for f in frames]
  ms = max(20, int(round(frame_ms / 10.0)) * 10)
  durations = [ms] * (len(images) - 1) + [max(ms, FINAL_FRAME_MS)]
  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
  images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=durations, loop=0,
                 disposal=1)
  os.replace(tmp, path)


def ffmpeg_path() -> str | None:
  """The ffmpeg executable, or None."""
  return shutil.which("ffmpeg")


def write_mp4(path: Path, frames: Sequence[np.ndarray], fps: float) -> None:
  """H.264 MP4 through ffmpeg (frames padded to even sizes).

  Raises:
    UserError: ffmpeg is not on PATH.
    RuntimeError: ffmpeg failed.
  """
  exe = ffmpeg_path()
  if exe is None:
    raise UserError("--format mp4 needs ffmpeg on PATH; none was found (use --format gif)")
  h, w = frames[0].shape[:2]
  h2, w2 = h + h % 2, w + w % 2
  path.parent.mkdir(parents=True, exist_ok=True)
  cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w2}x{h2}", "-r",
         f"{fps:g}", "-i", "-", "-pix_fmt", "yuv420p", "-vcodec", "libx264", str(path)]
  proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
  for f in frames:
    if (h2, w2) != (h, w):
      f = np.pad(f, ((0, h2 - h), (0, w2 - w), (0, 0)))
    proc.stdin.write(np.ascontiguousarray(f, np.uint8).tobytes())
  proc.stdin.close()
  err = proc.stderr.read().decode(errors="replace")
  if proc.wait() != 0:
    raise RuntimeError(f"ffmpeg failed writing {path}: {err.strip()[-500:]}")


# ----------------------------------------------------------------------------------------------------------------
# Signals strip.


def _stage_group(stage: int) -> str:
  return {0: "refine", 1: "lift", 2: "hold"}.get(int(stage), "reset")


def _shade_stages(ax, t: np.ndarray, stage: np.ndarray) -> None:
  groups = [_stage_group(s) for s in stage]
  start = 0
  for k in range(1, len(groups) + 1):
    if k == len(groups) or groups[k] != groups[start]:
      t0 = t[start] - TICK
      ax.axvspan(t0, t[k - 1], color=_STAGE_COLORS[groups[start]], alpha=0.6, lw=0, zorder=0)
      start = k


def plot_signals(path: Path, trace: EpisodeTrace, errors: Mapping[str, np.ndarray], title: str) -> Path:
  """PNG strip of the episode's signals over time, stages shaded (grey: reset, blue: refine, orange: lift,
  green: hold)."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  from matplotlib.patches import Patch

  t = trace.time
  fig, axes = plt.subplots(6, 1, figsize=(9, 12), sharex=True)
  for ax in axes:
    _shade_stages(ax, t, trace.stage)
    ax.grid(alpha=0.3)
  axes[0].plot(t, trace.epsilon_f, color="#1f77b4")
  axes[0].set_ylabel("epsilon_f")
  axes[1].plot(t, trace.epsilon_tau, color="#9467bd")
  axes[1].set_ylabel("epsilon_tau")
  axes[2].plot(t, trace.delta_task, color="#d62728", label="delta_task (reward while refining)")
  axes[2].plot(t, trace.delta_cur, color="#ff7f0e", label="delta_cur (reward in lift, hold)")
  axes[2].set_ylabel("delta")
  axes[2].legend(fontsize=7, loc="best", framealpha=0.7)
  axes[3].plot(t, np.where(trace.stage <= 2, trace.reward_sample, np.nan), color="#7f7f7f", lw=0.8,
               label="sample (every tick)")
  # Step rewards at the end of each step the policy acted in.
  step_end = np.array([t[np.nonzero(trace.step == s)[0][-1]] for s in range(len(trace.step_reward))
                       if np.any(trace.step == s)])
  acted = trace.step_acting[:len(step_end)]
  axes[3].plot(step_end[acted], trace.step_reward[:len(step_end)][acted], "o", color="#2ca02c", ms=4,
               label="reward of the step")
  axes[3].set_ylabel("reward")
  axes[3].legend(fontsize=7, loc="best", framealpha=0.7)
  for p, name in enumerate(PADS):
    axes[4].plot(t, np.where(trace.active[:, p], trace.normal_force[:, p], 0.0), color=_PAD_COLORS[p], lw=1,
                 label=name)
  axes[4].set_ylabel("pad normal force [N]")
  axes[4].legend(fontsize=7, ncol=4, loc="best", framealpha=0.7)
  axes[5].plot(t, 100 * errors["grasp"], color="#8c564b", label="TCP vs error-free grasp point, relative to the object")
  axes[5].plot(t, 100 * errors["servo"], "--", color="#17becf", label="shell vs commanded (servo)")
  axes[5].set_ylabel("wrist position\nerror [cm]")
  axes[5].set_xlabel("time [s]")
  axes[5].legend(fontsize=7, loc="best", framealpha=0.7)
  handles = [Patch(color=c, alpha=0.6, label=n) for n, c in _STAGE_COLORS.items()]
  fig.legend(handles=handles, loc="upper center", ncol=4, fontsize=8, bbox_to_anchor=(0.5, 0.965))
  fig.suptitle(title, fontsize=10)
  fig.tight_layout(rect=(0, 0, 1, 0.95))
  path.parent.mkdir(parents=True, exist_ok=True)
  fig.savefig(path, dpi=90)
  plt.close(fig)
  return path


# ----------------------------------------------------------------------------------------------------------------
# One episode end to end.


@dataclasses.dataclass
class RenderedEpisode:
  """Files and facts of one rendered episode.

  Attributes:
    episode: what was rendered.
    animation: the GIF or MP4.
    signals: the signals PNG.
    num_frames: frames in the animation.
    num_ticks: ticks of the episode.
    outcome: the re-simulated outcome (see :class:`EpisodeTrace`).
    recorded_outcome: the run's recorded outcome, or None.
  """

  episode: EpisodeSpec
  animation: Path
  signals: Path
  num_frames: int
  num_ticks: int
  outcome: dict[str, Any]
  recorded_outcome: dict[str, bool] | None

  @property
  def matches_record(self) -> bool | None:
    if self.recorded_outcome is None:
      return None
    return all(bool(self.outcome[k]) == v for k, v in self.recorded_outcome.items())


def render_episode(info: RunInfo, model: _Model, ep: EpisodeSpec, out_dir: str | os.PathLike, *,
                   width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT, fps: float = DEFAULT_FPS,
                   fmt: str = "gif", say: Callable[[str], None] = print) -> RenderedEpisode:
  """Re-simulate, render and plot one episode into ``out_dir``."""
  out_dir = Path(out_dir)
  t0 = time.time()
  trace = simulate(info, model, ep, say)
  text = outcome_text(trace.outcome)
  recorded = _recorded_outcome(ep.recorded) if ep.recorded else None
  line = f"outcome: {text}"
  if recorded is not None and any(bool(trace.outcome[k]) != v for k, v in recorded.items()):
    say(f"  WARNING: {ep.name}: the re-simulated outcome ({text}) differs from the recorded one "
        f"({outcome_text(recorded)}); see the module docstring")
    line += f" (test run: {outcome_text(recorded)})"
  errors = wrist_errors(model.cfg, trace)
  ticks = frame_ticks(trace.num_ticks, fps)
  t1 = time.time()
  frames = render_frames(model.cfg, trace, ep, ticks, width=width, height=height, outcome_line=line,
                         outcome_ok=bool(trace.outcome["hold_success"]), object_path=errors["object"], say=say)
  frame_ms = 1000.0 * (ticks[1] - ticks[0]) * TICK if len(ticks) > 1 else 1000.0 * TICK
  if fmt == "mp4":
    anim = out_dir / f"{ep.name}.mp4"
    write_mp4(anim, frames, 1000.0 / frame_ms)
  else:
    anim = out_dir / f"{ep.name}.gif"
    write_gif(anim, frames, frame_ms)
  title = (f"{ep.config} seed {ep.seed}, {ep.object_type} case {ep.wrist_case} (test case {ep.case_id}): {text}, "
           f"{trace.outcome['episode_length']} policy steps, return {trace.outcome['return']:.2f}")
  signals = plot_signals(out_dir / f"{ep.name}_signals.png", trace, errors, title)
  trace.save(out_dir / f"{ep.name}_trace.npz")
  say(f"  {ep.name}: {text}; {trace.num_ticks} ticks simulated in {t1 - t0:.0f} s, {len(frames)} frames "
      f"rendered in {time.time() - t1:.0f} s -> {anim}, {signals.name}")
  return RenderedEpisode(episode=ep, animation=anim, signals=signals, num_frames=len(frames),
                         num_ticks=trace.num_ticks, outcome=trace.outcome, recorded_outcome=recorded)


def render_episodes(info: RunInfo, episodes: Sequence[EpisodeSpec], out_dir: str | os.PathLike, *,
                    width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT, fps: float = DEFAULT_FPS,
                    fmt: str = "gif", say: Callable[[str], None] = print) -> list[RenderedEpisode]:
  """Render several episodes (the models are loaded once each); prints a line with count and ETA per episode."""
  if fmt not in ("gif", "mp4"):
    raise UserError(f"--format must be gif or mp4, got {fmt!r}")
  if fmt == "mp4" and ffmpeg_path() is None:
    raise UserError("--format mp4 needs ffmpeg on PATH; none was found (use --format gif)")
  setup_gl()
  models: dict[tuple[str, int], _Model] = {}
  out = []
  t0 = time.time()
  for n, ep in enumerate(episodes, start=1):
    elapsed = time.time() - t0
    eta = f", ETA {hms(elapsed / (n - 1) * (len(episodes) - n + 1))}" if n > 1 else ""
    say(f"[{n}/{len(episodes)}] {ep.name}{eta}")
    key = (ep.config, ep.seed)
    if key not in models:
      models[key] = load_model(info, ep.config, ep.seed, say)
    out.append(render_episode(info, models[key], ep, out_dir, width=width, height=height, fps=fps, fmt=fmt,
                              say=say))
    write_manifest(Path(out_dir), out[-1:])
  return out


MANIFEST_JSON = "manifest.json"


def write_manifest(out_dir: Path, rendered: Sequence[RenderedEpisode]) -> Path:
  """Add (or replace, by name) the rendered episodes in ``out_dir/manifest.json``: files, frames, outcomes."""
  import json

  path = out_dir / MANIFEST_JSON
  entries = {}
  if path.is_file():
    try:
      entries = {e["name"]: e for e in json.loads(path.read_text()).get("episodes", [])}
    except (ValueError, KeyError, TypeError):
      entries = {}
  for r in rendered:
    ep = r.episode
    entries[ep.name] = {
        "name": ep.name, "config": ep.config, "seed": ep.seed, "case_id": ep.case_id, "object_type": ep.object_type,
        "wrist_case": ep.wrist_case, "animation": r.animation.name, "signals": r.signals.name,
        "num_frames": r.num_frames, "num_ticks": r.num_ticks, "outcome": r.outcome,
        "recorded_outcome": r.recorded_outcome, "matches_record": r.matches_record}
  results_lib.write_json(path, {"episodes": sorted(entries.values(), key=lambda e: e["name"])})
  return path


# ----------------------------------------------------------------------------------------------------------------
# Examples for the report.


def pick_examples(info: RunInfo, config: str | None = None) -> dict[str, list[tuple[str, EpisodeSpec]]]:
  """One success and one failure per object type from the run's test results.

  The configuration ``config`` (default: the run's first) is searched first, then the others; within one, lower
  seeds and earlier cases first. Failures are scored episodes (not non-finite, not invalid) that did not hold.

  Returns:
    ``{object type: [("success" | "failure", EpisodeSpec), ...]}`` (a kind is left out where the run has none).
  """
  if not info.results:
    raise UserError(f"{info.run.path} has no {results_lib.TEST_RESULTS_CSV} yet; examples come from test results")
  order = list(info.configs)
  if config is not None:
    config, _ = resolve_model(info, config, info.seeds[0])
    order.remove(config)
    order.insert(0, config)
  index_of = {int(c): i for i, c in enumerate(np.asarray(info.cases.case_id))}
  rank = lambda r: (order.index(r["config"]) if r["config"] in order else len(order), int(r["seed"]),
                    index_of.get(int(r["case_id"]), 1 << 30))
  rows = sorted((r for r in info.results if r.get("config") in order and int(r["case_id"]) in index_of), key=rank)
  out: dict[str, list[tuple[str, EpisodeSpec]]] = {}
  for obj in OBJECT_TYPES:
    mine = [r for r in rows if r["object_type"] == obj and r.get("nonfinite") != "1" and r.get("invalid") != "1"]
    picks = []
    for kind, want in (("success", "1"), ("failure", "0")):
      r = next((r for r in mine if r["hold_success"] == want), None)
      if r is not None:
        picks.append((kind, EpisodeSpec(config=r["config"], seed=int(r["seed"]), index=index_of[int(r["case_id"])],
                                        case_id=int(r["case_id"]), object_type=obj, wrist_case=r["wrist_case"],
                                        recorded=r)))
    if picks:
      out[obj] = picks
  return out


def render_report_examples(run_dir: str | os.PathLike, *, config: str | None = None, width: int = DEFAULT_WIDTH,
                           height: int = DEFAULT_HEIGHT, fps: float = DEFAULT_FPS, update_report: bool = True,
                           say: Callable[[str], None] = print,
                           cache: study_programs.ProgramCache | None = None) -> dict[str, list[tuple[str, Path, Path]]]:
  """Render one success and one failure per object type into ``run_dir/renders/`` and embed them in report.md
  (compiled programs kept in ``cache``: see :func:`open_run`).

  Returns:
    ``{object type: [(label, animation, signals), ...]}`` as :func:`mjx_grasp.report.write_report` takes for
    ``renders``.
  """
  from mjx_grasp import report

  info = open_run(run_dir, cache)
  picks = pick_examples(info, config)
  episodes = [ep for items in picks.values() for _, ep in items]
  if not episodes:
    raise UserError(f"{info.run.path}: no scored test episode to render")
  rendered = render_episodes(info, episodes, info.run.path / RENDERS_DIR, width=width, height=height, fps=fps,
                             say=say)
  by_ep = {id(ep): r for ep, r in zip(episodes, rendered)}
  renders: dict[str, list[tuple[str, Path, Path]]] = {}
  for obj, items in picks.items():
    entries = []
    for kind, ep in items:
      r = by_ep[id(ep)]
      seen = outcome_text(r.outcome)
      note = "" if r.matches_record in (True, None) else f"; re-simulated: {seen}"
      label = f"{kind}: {ep.config} seed {ep.seed}, {obj} case {ep.wrist_case} (test case {ep.case_id}){note}"
      entries.append((label, r.animation, r.signals))
    renders[obj] = entries
  if update_report:
    path = report.add_renders(info.run.path, renders)
    say(f"embedded {sum(len(v) for v in picks.values())} rendered episodes in {path}")
  return renders


# ----------------------------------------------------------------------------------------------------------------
# Command line.


def output_dir_problem(path: str | os.PathLike) -> str | None:
  """Why ``path`` cannot take the rendered files (a directory, created if absent), or None; checked before any
  work."""
  p = Path(path)
  if not p.exists():
    return results_lib.creation_problem(p)
  if not p.is_dir():
    return "is a file, not a directory"
  return None if os.access(p, os.W_OK | os.X_OK) else "is not writable"


class _Parser(argparse.ArgumentParser):
  def error(self, message: str):  # one line and exit code 2, like every other user error
    self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
  """The CLI's argument parser."""
  p = _Parser(prog="python -m mjx_grasp.render", description=__doc__,
              formatter_class=argparse.RawDescriptionHelpFormatter,
              epilog="exit codes: 0 done, 2 bad options or run directory, 3 no offscreen OpenGL backend")
  p.add_argument("--run", required=True, metavar="DIR", help="run directory of python -m mjx_grasp.sweep")
  p.add_argument("--config", default=None, metavar="NAME", help="configuration of the model (e.g. eps_delta)")
  p.add_argument("--seed", type=int, default=None, metavar="K", help="seed id of the model")
  p.add_argument("--cases", default=None, metavar="A,D,H", help="wrist-error case letters (A-H) to render")
  p.add_argument("--objects", default=None, metavar="box,sphere",
                 help=f"object types to render (default: all of {','.join(OBJECT_TYPES)})")
  p.add_argument("--per-case", type=int, default=1, metavar="N",
                 help="episodes per (object type, case letter): the first N objects of the test set (default 1)")
  p.add_argument("--out", default=None, metavar="PATH", help="output directory (default DIR/renders)")
  p.add_argument("--width", type=int, default=DEFAULT_WIDTH, help=f"frame width in pixels (default {DEFAULT_WIDTH})")
  p.add_argument("--height", type=int, default=DEFAULT_HEIGHT,
                 help=f"frame height in pixels, caption band not included (default {DEFAULT_HEIGHT})")
  p.add_argument("--fps", type=float, default=DEFAULT_FPS,
                 help=f"frames per simulated second, played in real time (default {DEFAULT_FPS}; at most 60)")
  p.add_argument("--format", choices=("gif", "mp4", "auto"), default="gif",
                 help="animation format; mp4 needs ffmpeg, auto picks mp4 when ffmpeg is present (default gif)")
  p.add_argument("--report-examples", action="store_true",
                 help="render one success and one failure per object type into DIR/renders and embed them in "
                      "DIR/report.md (--config picks the configuration searched first)")
  p.add_argument("--compile-cache", default=None, metavar="DIR",
                 help="JAX persistent compilation cache ('off' to disable; default $MJX_GRASP_JAX_CACHE or "
                      "~/.cache/mjx_grasp/jax)")
  p.add_argument("--quiet", action="store_true", help="print only warnings and the written files")
  return p


def main(argv: Sequence[str] | None = None) -> int:
  """Command-line entry point; returns the exit code."""
  argv = list(sys.argv[1:] if argv is None else argv)
  parser = build_parser()
  args = parser.parse_args(argv)

  def say(line: str) -> None:
    if not args.quiet or "WARNING" in line or "->" in line:
      print(line, flush=True)

  # MuJoCo reads MUJOCO_GL when it is first imported, which reading the run's test cases does.
  early = find_gl_backend()
  if early is not None:
    os.environ.setdefault("MUJOCO_GL", early)
  try:
    if args.width < 8 or args.height < 8:
      raise UserError(f"--width and --height must be at least 8 pixels, got {args.width}x{args.height}")
    if not 0 < args.fps <= 60:
      raise UserError(f"--fps must be in (0, 60] (the env records 60 ticks per second), got {args.fps:g}")
    if args.per_case < 1:
      raise UserError(f"--per-case must be at least 1, got {args.per_case}")
    if args.out:
      problem = output_dir_problem(args.out)
      if problem:
        raise UserError(f"--out {args.out}: {problem}; choose another --out")
    fmt = args.format if args.format != "auto" else ("mp4" if ffmpeg_path() else "gif")
    if not args.report_examples:
      missing = [o for o, v in (("--config", args.config), ("--seed", args.seed), ("--cases", args.cases)) if v is None]
      if missing:
        raise UserError(f"{', '.join(missing)} required (or --report-examples)")
      letters, objects = _parse_letters(args.cases), _parse_objects(args.objects)
    else:
      letters = objects = None
    study_programs.setup_compile_cache(args.compile_cache)
    if args.report_examples:
      info = open_run(args.run)
      check_checkpoints(info, {ep.config for items in pick_examples(info, args.config).values() for _, ep in items})
      say(f"offscreen rendering with MUJOCO_GL={setup_gl()}")
      render_report_examples(args.run, config=args.config, width=args.width, height=args.height, fps=args.fps,
                             say=say)
      return 0
    info = open_run(args.run)
    episodes = select_episodes(info, args.config, args.seed, letters, objects, args.per_case)
    check_checkpoints(info, {ep.config for ep in episodes})
    say(f"offscreen rendering with MUJOCO_GL={setup_gl()}")
    out = Path(args.out) if args.out else info.run.path / RENDERS_DIR
    done = render_episodes(info, episodes, out, width=args.width, height=args.height, fps=args.fps, fmt=fmt,
                           say=say)
    say(f"wrote {len(done)} episode(s) to {out}")
  except UserError as e:
    print(f"{parser.prog}: error: {e}", file=sys.stderr)
    return 2
  except RenderUnavailable as e:
    print(f"{parser.prog}: error: {e}", file=sys.stderr)
    return 3
  return 0


if __name__ == "__main__":
  sys.exit(main())
