"""The compiled programs of a group (env, training and test functions), kept in a :class:`ProgramCache` that the
caller owns and shares between the runs it makes with the same static settings, and the devices a run spreads its
models over.
"""

from __future__ import annotations

import dataclasses
import os
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_grasp.config import Config
from mjx_grasp.study.plan import Group, UserError


class TrainingEnv:
  """GraspEnv as the rollout sees it: ``reset(key, params)`` draws a fresh training case.

  Args:
    env: the grasp env.
  """

  uses_params = True

  def __init__(self, env: Any):
    self.env = env

  @property
  def observation_size(self) -> int:
    return self.env.observation_size

  @property
  def action_size(self) -> int:
    return self.env.action_size

  @property
  def observation_maps(self):
    return self.env.observation_maps

  def observation_variant(self, params=None):
    return self.env.observation_variant(params)

  def reset(self, key, params=None):
    return self.env.reset_training(key, params)

  def step(self, state, action, params=None):
    return self.env.step(state, action, params)


def typed_envs(cfg: Config, worlds: int | None = None) -> tuple[Any, ...]:
  """One GraspEnv per object type (OBJECT_TYPES order), each on the scene of its type alone (``worlds``: see
  ``GraspEnv.create``)."""
  from mjx_grasp.env import GraspEnv
  from mjx_grasp.types import OBJECT_TYPES

  return tuple(GraspEnv.create(cfg, object_type=t, worlds=worlds) for t in OBJECT_TYPES)


def training_env(env: Any, typed: Sequence[Any] | None = None) -> Any:
  """What a model's training steps: ``env`` itself when ``typed`` is None (``env.object_sampling = "episode"``), else
  the envs of ``typed`` (:func:`typed_envs`: one per object type, each on its type's scene) on consecutive slot
  groups of ``env.cfg.sac.num_envs`` (``"slot"``)."""
  if typed is None:
    return TrainingEnv(env)
  from mjx_grasp import rollout

  envs = [TrainingEnv(e) for e in typed]
  return rollout.EnvGroups(envs, rollout.split_sizes(env.cfg.sac.num_envs, len(envs)))


@dataclasses.dataclass
class Programs:
  """The env and jitted functions of one group's static settings.

  Attributes:
    env: the GraspEnv.
    fns: one model's TrainFns.
    batched: model-batched jitted TrainFns.
    eval_fns: ``evaluate.make_batched(env, policy, over_models=True)``.
    typed: with ``env.object_sampling = "slot"``, ``(env, eval_fns)`` of each object type's own scene (the test
      cases of a type run there); None otherwise.
  """

  env: Any
  fns: Any
  batched: Any
  eval_fns: Any
  typed: tuple[tuple[Any, Any], ...] | None = None
  #: The physics implementation of the training envs and of the test envs (``sim.impl`` resolved per scene).
  impls: str = "jax"
  #: The GraspEnv the models train on (``env`` is the test env; under MuJoCo Warp they differ in their buffer sizes).
  train_env: Any = None


class ProgramCache:
  """The compiled programs a caller keeps between the sweeps it runs in one process (a resume, a retest on other
  cases, the tests), keyed by their static settings: a group's programs (:meth:`programs`) and anything else built
  once per key (:meth:`get`: the test programs compiled ahead, the rendering programs). The jitted functions keep
  their compilations, so a second run with the same settings compiles nothing again. A sweep given none makes its
  own, which lives as long as the call; dropping a cache (with ``jax.clear_caches()``) gives back the memory of
  its compiled code. Thread-safe."""

  def __init__(self):
    self._items: dict[Any, Any] = {}
    self._building: dict[Any, threading.Lock] = {}
    self._lock = threading.Lock()

  def get(self, key: Any, build: Callable[[], Any]) -> Any:
    """The item under ``key``, built by ``build()`` the first time. Builds of different keys run at once (the
    test programs compile in a thread while the training's tail program is built); a second caller of the same key
    waits for the first one's build."""
    with self._lock:
      if key in self._items:
        return self._items[key]
      building = self._building.setdefault(key, threading.Lock())
    with building:
      with self._lock:
        if key in self._items:
          return self._items[key]
      item = build()
      with self._lock:
        self._items[key] = item
        self._building.pop(key, None)
      return item

  def clear(self) -> None:
    with self._lock:
      self._items.clear()

  def programs(self, cfg: Config, mesh: Any = None, num_models: int | None = None,
               num_cases: int | None = None) -> Programs:
    """Env and jitted functions for a group's static Config (over ``mesh``'s devices): :func:`build_programs`,
    once per key.

    Args:
      num_models, num_cases: MuJoCo Warp only (``sim.impl``): models per device and test cases, which size the
        contact buffers of the training envs (models x num_envs worlds) and of the test envs (models x cases
        worlds). MJX-JAX ignores them and one set of programs serves every batch.
    """
    import jax

    from mjx_grasp import model as model_lib

    # Warp's buffers are sized by the counts, so they key the programs wherever Warp may run ("auto" on a CUDA GPU).
    warp = cfg.sim.impl == "warp" or (cfg.sim.impl == "auto" and jax.default_backend() == "gpu"
                                      and model_lib.warp_available())
    if mesh is not None and model_lib.resolve_impl(cfg.sim, None, num_models) == "warp":
      raise ValueError("sim.impl: MuJoCo Warp runs a sweep on one device here (its contact buffer is shared by all "
                       "worlds of a call); pass --devices 1 or sim.impl=jax")
    counts = (num_models, num_cases) if warp else (None, None)
    # ``sac.tail_share`` decides which models a run's tail program takes (``driver.tail_program`` reads it from the
    # group's own Config), never what a program computes: runs that differ in it alone share their programs.
    cfg = dataclasses.replace(cfg, sac=dataclasses.replace(cfg.sac, tail_share=0.0))
    return self.get(("programs", cfg, mesh, warp, *counts), lambda: build_programs(cfg, mesh, *counts, warp=warp))


def build_programs(cfg: Config, mesh: Any = None, num_models: int | None = None, num_cases: int | None = None, *,
                   warp: bool = False) -> Programs:
  """Env and jitted functions for a group's static Config (over ``mesh``'s devices); with ``warp`` (the scenes may
  run on MuJoCo Warp) the test env is a scene of its own and ``num_models`` and ``num_cases`` size the buffers
  (None: the scene's default; see :meth:`ProgramCache.programs`)."""
  from mjx_grasp import evaluate, train
  from mjx_grasp.env import GraspEnv

  def worlds(per_model):
    return None if not warp or num_models is None or per_model is None else num_models * per_model

  train_worlds, eval_worlds = worlds(cfg.sac.num_envs), worlds(num_cases)
  env = GraspEnv.create(cfg, worlds=train_worlds)
  typed = typed_envs(cfg, train_worlds) if cfg.env.object_sampling == "slot" else None
  fns = train.make_train(training_env(env, typed), cfg.sac)

  def policy(policy_params, obs):
    return fns.policy_fn(policy_params, obs)

  batched_eval = lambda e: evaluate.make_batched(e, policy, over_models=True, mesh=mesh)
  test_env = env if not warp else GraspEnv.create(cfg, worlds=eval_worlds)
  test_typed = typed if not warp or typed is None else typed_envs(cfg, eval_worlds)
  names = {"jax": "MJX-JAX", "warp": "MuJoCo Warp", "c": "MuJoCo C"}
  scenes = [env] + list(typed or []) + [test_env] + list(test_typed or [])
  used = sorted({names[e.scene.impl] for e in scenes})
  return Programs(
      env=test_env, fns=fns, batched=train.make_batched(fns, mesh), eval_fns=batched_eval(test_env),
      typed=None if test_typed is None else tuple((e, batched_eval(e)) for e in test_typed),
      impls=" + ".join(used), train_env=env)


@dataclasses.dataclass(frozen=True)
class Devices:
  """The devices a run spreads its models over, and the moves of model-batched trees to and from them.

  Attributes:
    devices: the jax devices, in mesh order.
    mesh: one-axis mesh over them (``train.model_mesh``), or None for a single device of a single process (the
      plain jitted programs, no sharding).
  """

  devices: tuple[Any, ...]
  mesh: Any = None

  @property
  def count(self) -> int:
    return len(self.devices)

  def padded(self, num_models: int) -> int:
    """Models per group on the devices: ``num_models`` rounded up to a multiple of the device count."""
    from mjx_grasp import train

    return train.padded_size(num_models, self.count) if self.mesh is not None else num_models

  def put(self, tree: Any, num_models: int) -> Any:
    """A tree of ``num_models`` models (model axis leading), padded and sharded over the mesh."""
    if self.mesh is None:
      return tree
    from mjx_grasp import train

    return train.shard_models(train.pad_models(tree, self.padded(num_models)), self.mesh)

  def placer(self, num_models: int) -> Callable[[np.ndarray], Any] | None:
    """``put`` for one host leaf (for ``train.load_checkpoint``); None without a mesh."""
    if self.mesh is None:
      return None
    return lambda leaf: self.put(leaf, num_models)

  def replicate(self, tree: Any) -> Any:
    """A tree that every device needs whole (the test cases)."""
    if self.mesh is None:
      return tree
    from mjx_grasp import train

    return train.replicate(tree, self.mesh)

  def host(self, tree: Any, num_models: int) -> Any:
    """Host (numpy) copy of the first ``num_models`` models of a model-batched tree: padding dropped."""
    from mjx_grasp import train

    return train.gather_models(tree, num_models)

  def describe(self) -> dict[str, Any]:
    """JSON record of the devices (config.json, DONE, checkpoint metadata)."""
    import jax

    d = self.devices[0]
    return {"count": self.count, "platform": d.platform, "device_kind": getattr(d, "device_kind", str(d)),
            "processes": jax.process_count(), "sharded": self.mesh is not None}


def select_devices(count: int | None = None) -> Devices:
  """The first ``count`` visible devices (default: all of them, of every process of a distributed run).

  Raises:
    UserError: ``count`` is outside 1..visible, or a subset was asked for in a run of several processes.
  """
  import jax

  from mjx_grasp import train

  visible = jax.devices()
  n = len(visible) if count is None else count
  if not 1 <= n <= len(visible):
    raise UserError(f"--devices {n}: this process sees {len(visible)} {visible[0].platform} device(s); choose "
                    f"1 to {len(visible)} (or leave --devices out to use them all)")
  if jax.process_count() > 1 and n != len(visible):
    raise UserError(f"--devices {n}: a run of {jax.process_count()} processes uses all {len(visible)} devices of "
                    "all of them; leave --devices out (or limit each host's devices, e.g. CUDA_VISIBLE_DEVICES)")
  chosen = tuple(visible[:n])
  mesh = train.model_mesh(chosen) if n > 1 or jax.process_count() > 1 else None
  return Devices(devices=chosen, mesh=mesh)


def model_keys(base_seed: int, seeds: Sequence[int]):
  """(M, 2) uint32 key of each seed: ``fold_in(PRNGKey(base_seed), seed)``, independent of the other seeds."""
  import jax
  import jax.numpy as jnp

  root = jax.random.PRNGKey(base_seed)
  return jax.vmap(lambda s: jax.random.fold_in(root, s))(jnp.asarray(list(seeds), jnp.uint32))


def group_params(group: Group):
  """EnvParams with the (M,) reward and sensing framework of each model.

  Raises:
    ValueError: a model's sensing framework is outside the group's observation (see :func:`make_groups`).
  """
  import jax.numpy as jnp

  from mjx_grasp import rewards, sensing
  from mjx_grasp.env import EnvParams
  from mjx_grasp.types import SENSING_FRAMEWORKS

  for name, s in zip(group.configs, group.sensings):
    try:
      sensing.check_observable(group.cfg.env.sensing, s)
    except ValueError as e:
      raise ValueError(f"configuration {name} in group {group.name}: {e}") from e
  return EnvParams(reward=rewards.stack_weights([rewards.reward_weights(r, group.cfg.env.reward)
                                                 for r in group.model_rewards]),
                   sensing_framework=jnp.asarray([SENSING_FRAMEWORKS.index(s) for s in group.model_sensings],
                                                 jnp.int32))


def setup_compile_cache(option: str | None) -> None:
  """JAX's persistent compilation cache in ``option`` (a directory; "off": none; None: $MJX_GRASP_JAX_CACHE or
  ~/.cache/mjx_grasp/jax), unless the embedding program set one already."""
  import jax

  if option == "off" or (option is None and jax.config.jax_compilation_cache_dir):
    return  # off, or already set by the embedding program (e.g. the tests)
  path = option or os.environ.get("MJX_GRASP_JAX_CACHE") or str(Path.home() / ".cache" / "mjx_grasp" / "jax")
  jax.config.update("jax_compilation_cache_dir", path)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
