"""Configuration: frozen dataclasses, a fresh default factory each, dotted overrides, JSON round trip.

Every number a user may sweep is a field here. ``apply_overrides(cfg, ["sac.learning_rate=3e-4"])`` returns a new
config; an unknown key, a value that does not parse as the field's type, or one outside the allowed set or range
(``validate``: choices, ``_LIMITS``, a timestep dividing the 1/60 s tick, non-empty network widths; NaN
and inf are refused everywhere) raises ValueError naming the field, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import typing
from typing import Any

from mjx_grasp.schedule import check_timestep, whole_ticks
from mjx_grasp.types import REWARD_FRAMEWORKS, SENSING_FRAMEWORKS

SIM_IMPLS = ("jax", "warp", "c", "auto")
#: Who captures MuJoCo Warp's kernels into CUDA graphs (``sim.warp_graph_mode``): "auto" (MJX's default: Warp on a
#: GPU, JAX on the CPU), "warp" (Warp captures and replays one graph per call, a Python callback each time), "jax"
#: (XLA captures the calls into its own command buffers, so a captured loop replays without Python), "warp_staged" and
#: "warp_staged_ex" (Warp's graphs captured against staging buffers, copies inside or outside the graph, so a graph is
#: reused whatever buffers XLA hands the call) or "none". Measured on an H100 (jax 0.11.2, Warp 1.18, batch 8,960,
#: benchmarks/warp_graph.py): "warp" fastest; "warp_staged" 1.37x and "warp_staged_ex" 1.55x its time, "none" 6.5x;
#: "jax" failed at run time (CUDA_ERROR_NOT_SUPPORTED adding a child graph node).
WARP_GRAPH_MODES = ("auto", "warp", "jax", "warp_staged", "warp_staged_ex", "none")
OBJECT_SAMPLINGS = ("episode", "slot")
#: At which physics steps MuJoCo evaluates the scene's sensors (``sim.sensor_substeps``): "all" (every step), "read"
#: (only the steps whose readings the env reads: the last of each 1/60 s tick, for the reward samples and the closing
#: check, and those of the observation window; the others run with MuJoCo's sensor stage disabled, the same motion
#: bit for bit) or "auto" ("read" under MuJoCo Warp; "all" under MJX-JAX, whose compile time grows with each
#: differently configured step it traces).
SENSOR_SUBSTEPS = ("auto", "all", "read")
#: Which of the env's loops are unrolled in the compiled program (``sim.unroll``): "none" (a period is a loop over its
#: ticks, each a loop over its physics steps), "substeps" (each tick's physics steps written out) or "period" (the
#: whole period written out, no loop). The same arithmetic in each; they differ in compile time and speed. On one H100
#: (the protocol's 280 models, 2026-12-24): "substeps" 452.9 ms per training iteration against 463.0 for "none"
#: (within the spread of the repeats) and a shorter compile, "period" 1,241.7 ms (docs/performance.md).
UNROLLS = ("none", "substeps", "period")


@dataclasses.dataclass(frozen=True)
class SimConfig:
  """Physics settings (timestep study: docs/performance.md)."""

  # "jax" (MJX-JAX: any device, differentiable), "warp" (MuJoCo Warp: a CUDA GPU, or slowly the CPU) or "auto" (the
  # faster of the two for the scene's object type and batch size, from measured rates; docs/performance.md).
  impl: str = "jax"
  # MuJoCo Warp buffer sizes: contacts per world (the shared contact buffer holds worlds x this) and constraint rows
  # per world. A world that needs more is flagged as an overflow (EnvState.overflow), never silently truncated.
  warp_contacts_per_world: int = 24
  warp_constraints_per_world: int = 160
  # Who captures MuJoCo Warp's kernels into CUDA graphs: one of WARP_GRAPH_MODES (docs/performance.md).
  warp_graph_mode: str = "auto"
  # MuJoCo Warp on a GPU: its solver's iterations as a CUDA conditional while loop inside the step's graph (True,
  # MuJoCo Warp's default: it stops once every world converged) or as ``iterations`` plain launches in which converged
  # worlds return at once (False). Measured on an H200 (protocol's 280 models): 421.9 ms per training iteration with
  # the node, 422.6 ms without (docs/performance.md, "Where the device waits"). No effect on the CPU, where MuJoCo
  # Warp never uses it.
  warp_solver_conditional: bool = True
  # At which physics steps the sensors are evaluated: one of SENSOR_SUBSTEPS.
  sensor_substeps: str = "auto"
  # Which of the env's loops the compiled program unrolls: one of UNROLLS.
  unroll: str = "none"
  timestep: float = 1.0 / 480.0
  # Main solver (Newton) iterations and line-search iterations per iteration. With the elliptic cone below, MuJoCo C
  # needed 20 line-search iterations (15 and fewer knocked objects over while closing, 20 gave 50's outcomes) and
  # 10 iterations (4 knocked objects over; 20 gave 10's); benchmarks/contact_physics.py, docs/fidelity.md.
  iterations: int = 10
  # Sides of the prism that stands for the cylinder under MJX-JAX (no cylinder-box collider there); MuJoCo Warp
  # collides a true cylinder and ignores this.
  cylinder_sides: int = 16
  ls_iterations: int = 20
  integrator: str = "implicitfast"
  # Contact physics (docs/fidelity.md, "Contact physics"). MuJoCo's friction is soft: with a pyramidal cone, impratio 1
  # and no noslip an object held by friction alone creeps out of a squeezing hand, where the original's DART solved
  # a hard boxed LCP. ``cone``: "pyramidal" or "elliptic" (opt.cone). ``impratio``: ratio of frictional to normal
  # constraint impedance (opt.impratio; larger makes friction harder). ``noslip_iterations``: iterations of MuJoCo's
  # noslip solver (projected Gauss-Seidel over the friction rows, opt.noslip_iterations) after the main solver; MuJoCo
  # Warp and MuJoCo C have it, MJX-JAX has none and is refused with a value above 0.
  # The defaults (elliptic, impratio 10, no noslip) hold a squeezed sphere on every implementation, MJX-JAX included.
  cone: str = "elliptic"
  impratio: float = 10.0
  noslip_iterations: int = 0
  # MuJoCo's multiple-contact CCD (``<flag multiccd>``, on by default in MuJoCo 3.17): extra contact points for the
  # convex pairs that no primitive collider handles, here cylinder-pad. Off: for a pad's edge on the cylinder's side
  # it gives the pad face's normal instead of the cylinder's radial one (up to 89 degrees off), which squeezes the
  # cylinder out of the hand (docs/fidelity.md row 28). MuJoCo C and MuJoCo Warp honour it; MJX-JAX collides no
  # cylinder by CCD (its prism is a mesh with its own clipping collider) and is refused with True.
  multiccd: bool = False
  # solref (timeconst, dampratio) and solimp (dmin, dmax, width, midpoint, power) of every contact pair (MuJoCo's
  # pair solref / solimp; these defaults are MuJoCo's own).
  solref: tuple[float, ...] = (0.02, 1.0)
  solimp: tuple[float, ...] = (0.9, 0.95, 0.001, 0.5, 2.0)
  friction_hand_object: float = 1.0
  friction_ground: float = 0.5
  # Each of the 3 inner wrist/finger DoF gets this reflected rotor inertia (kg m^2); see docs/fidelity.md.
  finger_armature: float = 0.001
  inertia_scaling: float = 10.0


@dataclasses.dataclass(frozen=True)
class RewardConfig:
  """Reward assembly (SPEC §5, OI §2.5)."""

  framework: str = "eps_delta"
  mu: float = 1.0
  num_edges: int = 4
  eps_f_norm: float = 0.7
  eps_tau_norm: float = 0.03
  delta_clip: float = 12.0
  w_eps_torque: float = 5.0
  w_delta: float = 0.5
  # Fraction of each policy step (at its end) over which the reward is sampled.
  window_fraction: float = 0.7
  # Reward samples per policy step window (the original sampled at 60 Hz: 0.233 s * 60 = 14).
  samples: int = 14


@dataclasses.dataclass(frozen=True)
class SensingConfig:
  """Observation contents: a named framework plus declarative channel choices (SPEC §3)."""

  framework: str = "full"
  # Extra channel switches applied on top of the framework; None keeps the framework's choice.
  positions: bool | None = None
  normals: bool | None = None
  force_noise_std: float = 0.0  # N, Gaussian noise added to force channels
  position_quantization: float = 0.0  # m, grid of contact positions (0 = exact)
  # Sensing frameworks whose observations one padded layout holds (empty: the observation of ``framework`` alone).
  # Set, the observation has the blocks of the union of their channels, each model's framework is the per-model
  # ``EnvParams.sensing_framework`` (default ``framework``, which must be one of them) and the channels it lacks read
  # 0, so configurations of different sensing share one compiled program (sensing.Layout).
  layout_frameworks: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """Episode settings (SPEC §6, OI §3-4)."""

  # The policy period (s), a whole number of 1/60 s ticks (mjx_grasp.schedule).
  policy_dt: float = 1.0 / 3.0
  refine_steps: int = 15
  lift_steps: int = 6
  hold_steps: int = 6
  lift_height: float = 0.15
  close_increment: float = 0.1
  close_period: float = 0.05
  close_timeout: float = 6.0
  # Motor increment (rad) added to every finger once closing stops: the original's tighten_incr, 0 in the paper.
  close_tighten: float = 0.0
  settle_time: float = 0.5
  # How training draws the object type: "episode" uniformly per episode (the paper); "slot" gives each env slot of a
  # model one type for the whole run (num_envs split in three near-equal groups), so each group is stepped on the
  # scene of its type alone, without the other shapes' colliders. Test episodes are unaffected.
  object_sampling: str = "episode"
  max_wrist_translation: float = 0.005
  max_wrist_rotation_deg: float = 0.5
  max_finger_increment_deg: float = 8.0
  obj_shift_tol: float = 0.10
  joint_limit: float = 3.0
  knock_shift: float = 0.075
  knock_rotation_deg: float = 80.0
  knock_retries: int = 3
  sensing: SensingConfig = dataclasses.field(default_factory=SensingConfig)
  reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)


@dataclasses.dataclass(frozen=True)
class SACConfig:
  """SAC hyperparameters (paper preset, OI §5.1) and the vectorized protocol (SPEC §7)."""

  learning_rate: float = 1e-4
  batch_size: int = 64
  discounting: float = 0.99
  tau: float = 1e-4
  entropy_coef: float = 0.01
  hidden_layers: tuple[int, ...] = (256, 256)
  num_envs: int = 32
  grad_steps_per_iter: int = 32
  learning_starts: int = 100
  total_env_steps: int = 25_000
  replay_size: int = 25_032  # the budget plus one iteration's rows (num_envs): the queue never wraps
  reward_scaling: float = 1.0
  # Resets computed per iteration (0: every env whose episode ended is reset at once). Under vmap each reset slot
  # is computed every iteration, so a small cap saves work when resets are expensive; an ended env beyond the cap
  # waits (is not stepped) until a later iteration frees a slot.
  resets_per_step: int = 0
  # Share of a batch's models whose learning blocks one iteration computes when no more are due (train.learn_models):
  # under the model vmap a cond is a select, so otherwise every model computes a block in every iteration, and only
  # those due (about the share of env periods that are policy steps, 0.67 to 0.73 in the paper's protocol) keep it.
  # When more are due, every model computes one, as at 1.0. Results do not depend on it (beyond float rounding).
  learn_capacity: float = 0.8
  # Share of a group's models in the smaller chunk program that trains its last unfinished models (sweep.train_group):
  # once at most ceil(tail_share * M) models have budget left at a chunk boundary, those (with finished ones up to
  # that size) train alone, and the finished models' envs stop stepping along. 0 turns it off; it is used for
  # groups of at least 2 / tail_share models on one device with one scene (env.object_sampling = "episode").
  # Results do not depend on it (beyond float rounding).
  tail_share: float = 0.125
  # Iterations per jitted run_chunk call of a sweep (0: the whole run in one call, no intermediate checkpoint); the
  # sweep writes episodes after each chunk and a checkpoint after a chunk once its --checkpoint-every time is up.
  checkpoint_every_iters: int = 100
  # Iterations of a whole run (0: ceil(total_env_steps / num_envs), enough when every env step is a policy step).
  # Env steps spent in reset phases (state.acting False) are no policy steps, so such an env needs more; a model
  # stops collecting and learning once it has ceil(total_env_steps / num_envs) * num_envs policy steps, so extra
  # iterations only cost time.
  max_iterations: int = 0


@dataclasses.dataclass(frozen=True)
class Config:
  """One model's full configuration."""

  name: str = "eps_delta"
  sim: SimConfig = dataclasses.field(default_factory=SimConfig)
  env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
  sac: SACConfig = dataclasses.field(default_factory=SACConfig)


_CHOICES = {
    "sim.impl": SIM_IMPLS,
    "sim.warp_graph_mode": WARP_GRAPH_MODES,
    "sim.sensor_substeps": SENSOR_SUBSTEPS,
    "sim.unroll": UNROLLS,
    "sim.integrator": ("euler", "implicitfast", "rk4"),
    "sim.cone": ("pyramidal", "elliptic"),
    "env.sensing.framework": SENSING_FRAMEWORKS,
    "env.reward.framework": REWARD_FRAMEWORKS,
    "env.object_sampling": OBJECT_SAMPLINGS,
}


#: Contact-physics profiles that the sweep applies before its preset and ``--set`` (``--physics``), each a physics
#: that holds a squeezed object (docs/fidelity.md, "Contact physics"; benchmarks/results/contact_physics_*.json), all
#: with the SimConfig contact defaults:
#: "gpu": MuJoCo Warp at dt 1/240 (the timestep study's bound), each tick's physics steps unrolled (the setting of the
#: recorded full protocol of 2026-12-24);
#: "cpu": MuJoCo C, the reference physics, at the same dt 1/240 (1/240 against 1/960: 97.5% of the authors' cases
#: agree under the paper's rule, 99.2% at the maximum squeeze). Chosen over MJX-JAX by measurement: MJX-JAX agrees
#: with MuJoCo C on 92.9% of the scripted outcomes (boxes 91.2%, cylinders 88.8%) where MuJoCo Warp agrees on 98.3%,
#: and on the CPU C runs the env's episode 4.6x as fast, compile included (docs/performance.md, "Against MuJoCo C" and
#: "MuJoCo C as the physics");
#: "jax": the SimConfig defaults (MJX-JAX at dt 1/480): any device, the one differentiable physics; the automatic
#: choice on a GPU without MuJoCo Warp, where MuJoCo C (host-only) is refused.
PHYSICS_PROFILES: dict[str, tuple[str, ...]] = {
    "gpu": ("sim.impl=warp", "sim.timestep=1/240", "sim.unroll=substeps"),
    "cpu": ("sim.impl=c", "sim.timestep=1/240"),
    "jax": (),
}


def describe_physics(sim: SimConfig) -> str:
  """One line of the contact physics of ``sim`` (the report states the physics that ran)."""
  dt = sim.timestep
  dt_text = f"1/{round(1 / dt)}" if abs(1 / dt - round(1 / dt)) < 1e-6 else f"{dt:g}"
  return (f"dt {dt_text} s, {sim.integrator}, {sim.cone} cone, impratio {sim.impratio:g}, "
          f"noslip {sim.noslip_iterations} iterations, solver {sim.iterations} iterations / {sim.ls_iterations} "
          f"line search, solref {tuple(sim.solref)}, solimp {tuple(sim.solimp)}, friction hand-object "
          f"{sim.friction_hand_object:g}, multiccd {'on' if sim.multiccd else 'off'}")


def auto_physics_profile() -> str:
  """The ``PHYSICS_PROFILES`` entry for this machine: "gpu" where JAX runs on a CUDA GPU and MuJoCo Warp is
  installed, "cpu" where JAX runs on the CPU, else (another accelerator, or a GPU without MuJoCo Warp) "jax"."""
  import importlib.util

  import jax

  backend = jax.default_backend()
  if backend == "gpu" and importlib.util.find_spec("warp") is not None:
    return "gpu"
  return "cpu" if backend == "cpu" else "jax"


def default_config(name: str = "eps_delta", reward: str = "eps_delta", sensing: str = "full") -> Config:
  """A fresh default Config for a (reward, sensing) pair."""
  cfg = Config(name=name)
  return apply_overrides(cfg, [f"env.reward.framework={reward}", f"env.sensing.framework={sensing}"])


#: Tuple fields whose every entry must be one of the choices (no entry twice).
_TUPLE_CHOICES = {
    "env.sensing.layout_frameworks": SENSING_FRAMEWORKS,
}

@dataclasses.dataclass(frozen=True)
class _Interval:
  """Allowed values of a numeric field: finite numbers from ``lo`` to ``hi`` (``hi`` may be inf: no upper bound)."""

  lo: float
  hi: float = math.inf
  lo_open: bool = False
  hi_open: bool = False

  def __contains__(self, v: float) -> bool:
    if not math.isfinite(v):
      return False
    return (v > self.lo if self.lo_open else v >= self.lo) and (v < self.hi if self.hi_open else v <= self.hi)

  def __str__(self) -> str:
    if self.hi == math.inf:
      return f"{'>' if self.lo_open else '>='} {self.lo:g}"
    return f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"


def _at_least(lo: float) -> _Interval:
  return _Interval(lo)


def _above(lo: float) -> _Interval:
  return _Interval(lo, lo_open=True)


#: Numeric fields that must lie in an interval (finite values only; NaN and inf are refused everywhere);
#: ``sim.timestep`` and ``sac.hidden_layers`` have checks of their own.
_LIMITS: dict[str, _Interval] = {
    "sim.warp_contacts_per_world": _Interval(1, 10_000),
    "sim.cylinder_sides": _Interval(8, 128),
    "sim.warp_constraints_per_world": _Interval(1, 100_000),
    "sim.impratio": _Interval(1e-3, 1e3),
    "sim.noslip_iterations": _Interval(0, 1000),
    "env.close_tighten": _Interval(0.0, 3.55),
    "env.close_increment": _Interval(1e-3, 3.55),
    # At least one of a period's 20 ticks is a reward sample.
    "env.reward.window_fraction": _Interval(0.05, 1.0),
    "sim.iterations": _at_least(1),
    "sim.ls_iterations": _at_least(1),
    "sim.friction_hand_object": _at_least(0),
    "sim.friction_ground": _at_least(0),
    "sim.finger_armature": _at_least(0),
    "sim.inertia_scaling": _above(0),
    "env.policy_dt": _above(0),
    # 0 refine steps: a scripted run (no policy), straight to the lift.
    "env.refine_steps": _at_least(0),
    "env.lift_steps": _at_least(1),
    "env.hold_steps": _at_least(1),
    "env.lift_height": _above(0),
    "env.close_period": _above(0),
    "env.close_timeout": _above(0),
    "env.settle_time": _at_least(0),
    "env.max_wrist_translation": _at_least(0),
    "env.max_wrist_rotation_deg": _at_least(0),
    "env.max_finger_increment_deg": _at_least(0),
    "env.obj_shift_tol": _above(0),
    "env.joint_limit": _above(0),
    "env.knock_shift": _above(0),
    "env.knock_rotation_deg": _above(0),
    "env.knock_retries": _at_least(0),
    "env.sensing.force_noise_std": _at_least(0),
    "env.sensing.position_quantization": _at_least(0),
    "env.reward.mu": _at_least(0),
    "env.reward.num_edges": _at_least(1),
    "env.reward.eps_f_norm": _above(0),
    "env.reward.eps_tau_norm": _above(0),
    "env.reward.delta_clip": _above(0),
    "env.reward.w_eps_torque": _at_least(0),
    "env.reward.w_delta": _at_least(0),
    "env.reward.samples": _at_least(1),
    "sac.learning_rate": _above(0),
    "sac.batch_size": _at_least(1),
    "sac.discounting": _Interval(0, 1, lo_open=True),
    "sac.tau": _Interval(0, 1, lo_open=True),
    "sac.entropy_coef": _at_least(0),
    "sac.num_envs": _at_least(1),
    "sac.grad_steps_per_iter": _at_least(0),
    "sac.learning_starts": _at_least(0),
    "sac.total_env_steps": _at_least(1),
    "sac.replay_size": _at_least(1),
    "sac.reward_scaling": _above(0),
    "sac.resets_per_step": _at_least(0),
    "sac.learn_capacity": _Interval(0, 1, lo_open=True),
    "sac.tail_share": _Interval(0, 1, hi_open=True),
    "sac.checkpoint_every_iters": _at_least(0),
    "sac.max_iterations": _at_least(0),
}

def _numeric_fields(obj: Any, prefix: str = "") -> list[tuple[str, Any]]:
  """``(dotted key, annotation)`` of every int or float field of a config (dataclass) tree."""
  out = []
  hints = typing.get_type_hints(type(obj))
  for f in dataclasses.fields(obj):
    value = getattr(obj, f.name)
    if dataclasses.is_dataclass(value):
      out += _numeric_fields(value, f"{prefix}{f.name}.")
    elif hints[f.name] in (int, float):
      out.append((f"{prefix}{f.name}", hints[f.name]))
  return out


def _check_numbers(cfg: Config) -> None:
  """Raise ValueError naming the field, its value and the allowed values for a number of the wrong type, a NaN or
  inf, or one outside its interval (:data:`_LIMITS`), the timestep and the network widths."""
  for key, hint in _numeric_fields(cfg):
    value = get_field(cfg, key)
    kind = "an integer" if hint is int else "a number"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral if hint is int else numbers.Real):
      raise ValueError(f"{key} must be {kind}, got {value!r}")
    if not math.isfinite(value):
      raise ValueError(f"{key} must be a finite number, got {value!r}")
    limit = _LIMITS.get(key)
    if limit is not None and value not in limit:
      raise ValueError(f"{key} must be {kind} {limit}, got {value!r}")
  check_timestep(cfg.sim.timestep)
  whole_ticks(cfg.env.policy_dt, "env.policy_dt")
  layers = cfg.sac.hidden_layers
  if not (isinstance(layers, tuple) and len(layers) >= 1
          and all(isinstance(h, numbers.Integral) and not isinstance(h, bool) and h >= 1 for h in layers)):
    raise ValueError(f"sac.hidden_layers must be at least one layer width, each an integer >= 1, such as (256,256); "
                     f"got {layers!r}")


def validate(cfg: Config) -> Config:
  """Raise ValueError naming the field, the value and the allowed values for any out-of-set choice or number."""
  _check_numbers(cfg)
  for key, choices in _CHOICES.items():
    value = get_field(cfg, key)
    if value not in choices:
      raise ValueError(f"{key} must be one of {choices}, got {value!r}")
  for key, choices in _TUPLE_CHOICES.items():
    value = tuple(get_field(cfg, key))
    bad = [v for v in value if v not in choices]
    if bad or len(set(value)) != len(value):
      raise ValueError(f"{key} must hold distinct values from {choices}, got {value!r}")
  layout = cfg.env.sensing.layout_frameworks
  if layout and cfg.env.sensing.framework not in layout:
    raise ValueError(f"env.sensing.layout_frameworks must be empty or hold env.sensing.framework "
                     f"({cfg.env.sensing.framework!r}), got {tuple(layout)!r}")
  check_contact_physics(cfg.sim)
  return cfg


#: Implementations without MuJoCo's noslip solver (``sim.noslip_iterations`` must be 0 there).
NO_NOSLIP_IMPLS = ("jax",)
#: Implementations without MuJoCo's multiple-contact CCD (``sim.multiccd`` must be False there).
NO_MULTICCD_IMPLS = ("jax",)


def check_contact_physics(sim: SimConfig, impl: str | None = None) -> None:
  """Raise ValueError naming the field for contact settings MuJoCo rejects, or that implementation ``impl`` (default
  ``sim.impl``; "auto" is checked once resolved, ``model.build``) cannot honour."""
  ref = tuple(sim.solref)
  if len(ref) != 2 or not all(math.isfinite(v) for v in ref) or not (
      (ref[0] > 0 and ref[1] > 0) or (ref[0] < 0 and ref[1] <= 0)):
    raise ValueError("sim.solref must be 2 finite numbers: (timeconst > 0, dampratio > 0), or (-stiffness, -damping) "
                     f"with stiffness > 0, damping >= 0; got {ref!r}")
  imp = tuple(sim.solimp)
  ok = len(imp) == 5 and all(math.isfinite(v) for v in imp)
  if ok:
    dmin, dmax, width, mid, power = imp
    ok = 0 < dmin <= dmax < 1 and width > 0 and 0 < mid < 1 and power >= 1
  if not ok:
    raise ValueError("sim.solimp must be 5 numbers (dmin, dmax, width, midpoint, power) with 0 < dmin <= dmax < 1, "
                     f"width > 0, 0 < midpoint < 1, power >= 1; got {imp!r}")
  impl = sim.impl if impl is None else impl
  if impl in NO_MULTICCD_IMPLS and sim.multiccd:
    raise ValueError(f"sim.multiccd=True cannot be honoured by sim.impl={impl!r}: MJX-JAX has no multiple-contact CCD "
                     "(its cylinder is a mesh prism with its own collider); use sim.multiccd=False there, or "
                     "sim.impl=warp")
  if impl in NO_NOSLIP_IMPLS and sim.noslip_iterations > 0:
    raise ValueError(f"sim.noslip_iterations={sim.noslip_iterations} cannot be honoured by sim.impl={impl!r}: MJX-JAX "
                     "has no noslip solver (it would silently ignore it); use sim.noslip_iterations=0 there "
                     "(e.g. with sim.cone=elliptic and a larger sim.impratio), or sim.impl=warp")


def get_field(cfg: Any, dotted: str) -> Any:
  obj = cfg
  for part in dotted.split("."):
    obj = getattr(obj, part)
  return obj


def _field_names(obj: Any) -> list[str]:
  return [f.name for f in dataclasses.fields(obj)]


def _parse(value: str, annotation: Any, key: str) -> Any:
  hint = annotation if not isinstance(annotation, str) else annotation
  text = value.strip()
  if "bool" in str(hint) and text.lower() in ("true", "false", "none"):
    return None if text.lower() == "none" else text.lower() == "true"
  if "tuple" in str(hint):
    parts = [p.strip() for p in text.strip("()[]").split(",") if p.strip()]
    if "str" in str(hint):
      return tuple(p.strip("'\"") for p in parts)
    try:
      if "float" in str(hint):
        return tuple(_parse_float(p) for p in parts)
      return tuple(int(p) for p in parts)
    except ValueError:
      kind = "numbers" if "float" in str(hint) else "integers"
      raise ValueError(f"{key} must be a tuple of {kind} such as (1,2), got {value!r}") from None
  if hint in (int, "int"):
    try:
      return int(text)
    except ValueError:
      raise ValueError(f"{key} must be an integer, got {value!r}") from None
  if hint in (float, "float"):
    try:
      return _parse_float(text)
    except (ValueError, ZeroDivisionError):
      raise ValueError(f"{key} must be a number (a fraction such as 1/240 is allowed), got {value!r}") from None
  if hint in (str, "str"):
    return text
  try:
    return json.loads(text)
  except json.JSONDecodeError as e:
    raise ValueError(f"cannot parse value {value!r} for {key}") from e


def _parse_float(text: str) -> float:
  """A float, or a fraction such as 1/480 (timesteps)."""
  if "/" in text:
    num, den = text.split("/", 1)
    return float(num) / float(den)
  return float(text)


def apply_overrides(cfg: Config, overrides: list[str] | tuple[str, ...]) -> Config:
  """Return a new Config with dotted ``key=value`` overrides applied and validated."""
  for item in overrides:
    if "=" not in item:
      raise ValueError(f"override must look like key=value, got {item!r}")
    key, value = item.split("=", 1)
    cfg = _set(cfg, key.strip().split("."), value, key.strip())
  return validate(cfg)


def _set(obj: Any, path: list[str], value: str, key: str) -> Any:
  names = _field_names(obj)
  if path[0] not in names:
    raise ValueError(f"unknown config field {key!r}; {type(obj).__name__} has fields {names}")
  hints = typing.get_type_hints(type(obj))
  current = getattr(obj, path[0])
  if len(path) == 1:
    if dataclasses.is_dataclass(current):
      raise ValueError(f"{key} is a section; set one of its fields {_field_names(current)}")
    new = _parse(value, hints[path[0]], key)
  else:
    if not dataclasses.is_dataclass(current):
      raise ValueError(f"unknown config field {key!r}: {path[0]} has no sub-fields")
    new = _set(current, path[1:], value, key)
  return dataclasses.replace(obj, **{path[0]: new})


def to_dict(cfg: Any) -> dict:
  return dataclasses.asdict(cfg)


def from_dict(data: dict, cls: type = Config) -> Any:
  """Inverse of to_dict; unknown keys raise ValueError."""
  hints = typing.get_type_hints(cls)
  kwargs = {}
  for k, v in data.items():
    if k not in hints:
      raise ValueError(f"unknown config field {k!r} for {cls.__name__}")
    t = hints[k]
    if dataclasses.is_dataclass(t):
      kwargs[k] = from_dict(v, t)
    elif isinstance(v, list):
      kwargs[k] = tuple(v)
    else:
      kwargs[k] = v
  return validate(cls(**kwargs)) if cls is Config else cls(**kwargs)


def to_json(cfg: Config) -> str:
  return json.dumps(to_dict(cfg), indent=2)


def from_json(text: str) -> Config:
  return from_dict(json.loads(text))
