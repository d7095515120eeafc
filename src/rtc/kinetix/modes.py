"""How many ways of acting do the demonstrators and the flow policy have? Two measurements.

RTC exists for the case where consecutive chunks can come from different modes (above or below
the obstacle); a policy with one mode gives naive asynchronous execution nothing to be
inconsistent about. So before reading a Kinetix sweep, measure:

- ``seed_disagreement``: the PPO seeds' mean actions at the *same* states (the states the
  mixture visits), pairwise, against the spread of one seed's own sampling: seeds that solve a
  level in different ways disagree by more than their own noise.
- ``chunk_modes``: chunks drawn from fresh noise for the same observation, pairwise distances
  per observation. ``gap`` is the share of pairs farther apart than ``far`` times the median
  nearest-neighbour distance of their observation (the scale of one mode's cloud): in a
  unimodal cloud pairwise distances concentrate near that scale and few pairs are that far, while
  two separated, equally likely modes put about half the pairs across the gap.

Pure functions of arrays; the CLI and the notes call them on a level's experts and policy.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from rtc.kinetix.ppo import actor_mean


def seed_disagreement(params: Any, features: jax.Array) -> dict[str, float]:
    """``params`` stacked over seeds ``[seeds, ...]``, ``features`` ``[N, F]`` (states the
    mixture visited): the mean over states of each pair's action distance ``||a_i - a_j||``,
    the largest pair's, and the mean sampling std of one seed (``exp(log_std)``, its norm over
    the action: the distance two draws of the same seed have on average is ``sqrt(2)`` times it)."""
    actions = jax.vmap(lambda p: actor_mean(p, features))(params)  # [seeds, N, A]
    seeds = actions.shape[0]
    if seeds < 2:
        raise ValueError(f"seed_disagreement needs at least 2 seeds, got {seeds}")
    dist = jnp.linalg.norm(actions[:, None] - actions[None], axis=-1).mean(axis=-1)  # [seeds, seeds]
    pairs = np.asarray(dist)[np.triu_indices(seeds, k=1)]
    out = {"mean_pair_distance": float(pairs.mean()), "max_pair_distance": float(pairs.max())}
    if "log_std" in params:
        out["sampling_std_norm"] = float(jnp.linalg.norm(jnp.exp(params["log_std"]), axis=-1).mean())
    return out


def chunk_modes(chunks: jax.Array, far: float = 2.0) -> dict[str, float]:
    """``chunks`` ``[N, K, H, A]``: K chunks drawn from fresh noise for each of N observations.
    Per observation the pairwise distances (root mean square over the chunk); returned: their
    mean and median over all pairs, and ``gap``, the share of pairs farther apart than ``far``
    times their observation's median nearest-neighbour distance (module doc)."""
    n, k = chunks.shape[:2]
    if k < 3:
        raise ValueError(f"chunk_modes needs at least 3 chunks per observation, got {k}")
    if far <= 1:
        raise ValueError(f"far must be > 1 (a multiple of the median distance), got {far}")
    flat = jnp.reshape(chunks, (n, k, -1))
    dist = jnp.sqrt(jnp.mean((flat[:, :, None] - flat[:, None]) ** 2, axis=-1))  # [N, K, K]
    iu = np.triu_indices(k, k=1)
    full = np.asarray(dist)
    pairs = full[:, iu[0], iu[1]]  # [N, pairs]
    nearest = np.where(np.eye(k, dtype=bool)[None], np.inf, full).min(axis=2)  # [N, K]
    scale = np.median(nearest, axis=1, keepdims=True)
    gap = np.mean(pairs > far * np.maximum(scale, 1e-12))
    return {"mean_distance": float(pairs.mean()), "median_distance": float(np.median(pairs)), "gap": float(gap)}
