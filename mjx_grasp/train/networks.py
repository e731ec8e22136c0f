"""brax's SAC networks for one model, the embedding of a smaller observation's parameters into a padded layout, and
the policy function."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.training.agents.sac import networks as sac_networks
from flax import linen

from mjx_grasp.config import SACConfig
from mjx_grasp.train.state import PyTree


def make_networks(observation_size: int, action_size: int, sac_cfg: SACConfig) -> sac_networks.SACNetworks:
  """brax SAC networks: tanh-Gaussian actor and twin Q critics, MLPs of ``hidden_layers`` with ReLU."""
  return sac_networks.make_sac_networks(
      observation_size=observation_size,
      action_size=action_size,
      hidden_layer_sizes=tuple(sac_cfg.hidden_layers),
      activation=linen.relu,
  )


def embed_inputs(params: PyTree, padded_like: PyTree, index_map: np.ndarray, obs_size: int) -> PyTree:
  """Parameters of a network of an n-input observation as those of the same network of a padded observation.

  The two trees differ only in the first layer's kernel, (n + a, H) against (obs_size + a, H), where the a inputs
  after the observation (the critics' action, a = 0 for the actor) are the same. Its row i moves to row
  ``index_map[i]`` (an observation input) or ``obs_size + i - n`` (one after it); every other row is 0. Every other
  leaf is kept as it is, so on a padded observation that is 0 off ``index_map`` the network computes what the
  n-input network computes on ``padded[index_map]``.

  Args:
    params: parameters of the network of the n = len(index_map) inputs.
    padded_like: parameters (or shapes) of the network of the padded observation.
    index_map: (n,) positions of the n inputs in the padded observation.
    obs_size: size of the padded observation.

  Raises:
    ValueError: the trees differ in another way.
  """
  n = len(index_map)

  def embed(small, like):
    if tuple(small.shape) == tuple(like.shape):
      return small
    extra = small.shape[0] - n
    if small.ndim != 2 or tuple(small.shape[1:]) != tuple(like.shape[1:]) or extra < 0 or \
        like.shape[0] != obs_size + extra:
      raise ValueError(f"embed_inputs: a leaf of shape {tuple(small.shape)} cannot become {tuple(like.shape)} "
                       f"({n} of {obs_size} observation inputs)")
    rows = np.concatenate([np.asarray(index_map, np.int64), obs_size + np.arange(extra)])
    return jnp.zeros(like.shape, small.dtype).at[rows].set(small)

  return jax.tree_util.tree_map(embed, params, padded_like)


def make_policy_fn(networks: sac_networks.SACNetworks) -> Callable[..., jax.Array]:
  """Action function for evaluation and acting.

  Returns:
    ``policy_fn(policy_params, obs, deterministic=True, key=None) -> action``: ``obs`` is (..., O) float32 and the
    action (..., A) float32 in [-1, 1]; deterministic means tanh of the Gaussian mean; a stochastic action needs
    ``key``.
  """
  make_policy = sac_networks.make_inference_fn(networks)

  def policy_fn(policy_params: PyTree, obs: jax.Array, deterministic: bool = True,
                key: jax.Array | None = None) -> jax.Array:
    if not deterministic and key is None:
      raise ValueError("policy_fn: a stochastic action (deterministic=False) needs a key")
    key = jax.random.PRNGKey(0) if key is None else key  # unused by the deterministic mode
    # brax networks take (normalizer_params, params); observations are not normalized (OI §5.1), hence None.
    action, _ = make_policy((None, policy_params), deterministic=deterministic)(obs, key)
    return action

  return policy_fn
