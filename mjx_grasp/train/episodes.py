"""Host side: the episode table of a chunk's log."""

from __future__ import annotations

from typing import Sequence

import jax
import numpy as np

from mjx_grasp.train.state import EpisodeLog
from mjx_grasp.types import END_REASONS, OBJECT_TYPES


def _concat_logs(log: EpisodeLog | Sequence[EpisodeLog]) -> EpisodeLog:
  """One log from one or several chunks' logs, each (M, T_i, ...), joined along the iteration axis."""
  if isinstance(log, EpisodeLog):
    return jax.tree_util.tree_map(np.asarray, log)
  logs = [jax.tree_util.tree_map(np.asarray, l) for l in log]
  return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=1), *logs)


def episode_rows(log: EpisodeLog | Sequence[EpisodeLog], seed_ids: Sequence[int],
                 config_names: Sequence[str], term_names: Sequence[str] = ()) -> list[dict]:
  """One row per finished episode, in the order the episodes ended.

  Args:
    log: EpisodeLog with leading axes (M, T, E) as ``BatchedTrainFns`` returns it, or a sequence of such logs of
      consecutive chunks (joined along T).
    seed_ids: (M,) seed of each model.
    config_names: (M,) configuration name of each model.
    term_names: names of the env's K reward terms (``log.episode.episode_terms``); each gives a column ``mean_<name>``,
      the term's mean over the episode's policy steps. Left out when empty.

  Returns:
    Rows with keys ``config``, ``seed``, ``episode`` (0-based index among the model's episodes), ``env_step``,
    ``object_type`` (int), ``object`` (name), ``lift_success``, ``hold_success``, ``return``, ``length``,
    ``nonfinite``, ``invalid``, ``end_reason`` (a name of ``types.END_REASONS``) and ``hold_slip_mm`` (the in-hand
    slip over the hold, NaN without a hold). Episodes ended by a non-finite physics state or declared invalid by the
    env are kept (flagged, with both successes False) so that they are counted and reported, never silently scored; drop
    rows with ``row['nonfinite'] or row['invalid']`` before computing success rates.
  """
  log = _concat_logs(log)
  ep = log.episode
  done = ep.done
  if done.ndim != 3:
    raise ValueError(f"episode_rows expects a log with axes (models, iterations, envs), got done.shape={done.shape}")
  num_models = done.shape[0]
  if len(seed_ids) != num_models or len(config_names) != num_models:
    raise ValueError(f"episode_rows: {num_models} models in the log but {len(seed_ids)} seed_ids and "
                     f"{len(config_names)} config_names")
  if term_names and ep.episode_terms.shape[-1] != len(term_names):
    raise ValueError(f"episode_rows: {len(term_names)} term_names for {ep.episode_terms.shape[-1]} logged terms")
  rows = []
  for m in range(num_models):
    # Row-major (iteration, env) order is the order in which the model's episodes ended.
    t_idx, e_idx = np.nonzero(done[m])
    for i, (t, e) in enumerate(zip(t_idx, e_idx)):
      obj = int(ep.object_type[m, t, e])
      rows.append({
          "config": str(config_names[m]),
          "seed": int(seed_ids[m]),
          "episode": i,
          "env_step": int(log.env_step[m, t, e]),
          "object_type": obj,
          "object": OBJECT_TYPES[obj] if 0 <= obj < len(OBJECT_TYPES) else str(obj),
          "lift_success": bool(ep.lift_success[m, t, e]),
          "hold_success": bool(ep.hold_success[m, t, e]),
          "return": float(ep.episode_return[m, t, e]),
          "length": int(ep.length[m, t, e]),
          "nonfinite": bool(ep.nonfinite[m, t, e]),
          "invalid": bool(ep.invalid[m, t, e]),
          "end_reason": END_REASONS[int(ep.end_reason[m, t, e])],
          "hold_slip_mm": 1000.0 * float(ep.hold_slip[m, t, e]),
      })
      if term_names:
        n = max(int(ep.length[m, t, e]), 1)
        rows[-1].update({f"mean_{name}": float(ep.episode_terms[m, t, e, k]) / n
                         for k, name in enumerate(term_names)})
  return rows
