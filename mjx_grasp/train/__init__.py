"""SAC for one model as jittable pure functions, built from brax.training pieces; vmapped over models by the sweep.

The package in pieces, each importing only those before it: ``state`` (TrainState, EpisodeLog, the function
tables), ``protocol`` (iterations, budgets, capacity tiers, config checks), ``networks``, ``shards`` (the model axis
over devices), ``replay`` (one model's queue), ``learner`` (gradient steps, learning blocks, capacity tiers), ``sac``
(``make_train``, ``make_batched``: an iteration composed of them), ``episodes`` (the episode table) and
``checkpoints``.
The names below are re-exported here.

Pieces reused from brax: ``agents.sac.networks`` (tanh-Gaussian actor, twin Q critics, inference function),
``agents.sac.losses`` (critic and actor losses), ``gradients.gradient_update_fn`` and
``replay_buffers.UniformSamplingQueue`` (used through its jit-safe ``*_internal`` methods; the public ``insert`` and
``sample`` keep host-side counters and cannot run under jit or vmap).

Vectorized protocol (SPEC §7): a model steps E = ``num_envs`` envs; one iteration is one batched env step (up to E
policy transitions) followed, whenever another E policy steps have been collected, by ``grad_steps_per_iter``
gradient steps, which start once the buffer holds ``learning_starts`` transitions (SB3's ``train_freq`` /
``gradient_steps`` / ``learning_starts``, with E in place of 32). Until ``learning_starts`` policy steps, actions are
uniform in [-1, 1] (SB3's warmup, decided per transition index). A model's budget is
``ceil(total_env_steps / num_envs) * num_envs`` policy steps; after it the model neither stores nor learns. With the
paper preset (E = 32, 32 gradient steps, learning starts at 100, 25,000 steps) and an env whose every step is a policy
step, the run is 782 iterations, 25,024 env steps and 24,928 gradient steps, the counts of the authors' stored models
(OI §5.1). An env that runs reset phases inside ``step`` (``state.acting`` False) needs ``max_iterations`` beyond 782
to fill the budget; such steps are neither stored nor counted.

Each gradient step follows SB3's SAC with a fixed entropy coefficient: one batch, critic update (targets from the
target critics and a fresh next-action sample), then actor update against the just-updated critics, then a Polyak
update of the target critics with ``tau``.

Every function here is for ONE model. ``make_batched`` returns the jitted versions vmapped over a leading model axis
(seeds and configurations of equal shapes), the train-vmap site of the design. A model's randomness derives only
from its own key, so a seed gives the same result alone and inside a batch. Given a device mesh (``model_mesh``),
``make_batched`` partitions the model axis over the devices: each device runs the vmapped program on its own
models, with no communication between devices (``pad_models``, ``shard_models`` and ``gather_models`` move
model-batched trees to and from the devices).

Example:
  >>> fns = make_train(env, SACConfig())                          # doctest: +SKIP
  >>> batched = make_batched(fns)                                 # doctest: +SKIP
  >>> state, log = batched.train(jax.vmap(jax.random.PRNGKey)(jnp.arange(40)))  # doctest: +SKIP
  >>> rows = episode_rows(log, seed_ids=list(range(40)), config_names=["eps_delta"] * 40)  # doctest: +SKIP
"""

from __future__ import annotations

from mjx_grasp.train.state import (SCOPE_ACT, SCOPE_REPLAY, SCOPE_LEARN, TrainState, EpisodeLog, TrainFns,
                                   BatchedTrainFns)
from mjx_grasp.train.protocol import (num_iterations, step_budget, finished, learn_capacity, SMALL_TIER_DIVISOR,
                                      learn_capacities, tail_size, validate)
from mjx_grasp.train.networks import make_networks, embed_inputs, make_policy_fn
from mjx_grasp.train.shards import (MODEL_AXIS, model_mesh, model_sharding, replicated_sharding, per_device,
                                    padded_size, pad_models, take_models, put_models, shard_models, replicate,
                                    gather_models)
from mjx_grasp.train.replay import Replay
from mjx_grasp.train.learner import Learner
from mjx_grasp.train.sac import make_train, make_batched
from mjx_grasp.train.episodes import episode_rows
from mjx_grasp.train.checkpoints import save_checkpoint, load_checkpoint

__all__ = [
    "BatchedTrainFns",
    "EpisodeLog",
    "Learner",
    "MODEL_AXIS",
    "Replay",
    "SCOPE_ACT",
    "SCOPE_LEARN",
    "SCOPE_REPLAY",
    "SMALL_TIER_DIVISOR",
    "TrainFns",
    "TrainState",
    "embed_inputs",
    "episode_rows",
    "finished",
    "gather_models",
    "learn_capacities",
    "learn_capacity",
    "load_checkpoint",
    "make_batched",
    "make_networks",
    "make_policy_fn",
    "make_train",
    "model_mesh",
    "model_sharding",
    "num_iterations",
    "pad_models",
    "padded_size",
    "per_device",
    "put_models",
    "replicate",
    "replicated_sharding",
    "save_checkpoint",
    "shard_models",
    "step_budget",
    "tail_size",
    "take_models",
    "validate",
]
