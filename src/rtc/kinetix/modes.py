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

``measure`` takes both on a level's demonstrators and flow policy at the states the
demonstrators visit (``rtc kinetix modes`` writes them beside the sweep's rows). The two
functions are pure functions of arrays; ``measure`` also rolls the experts to find the states.
"""

from __future__ import annotations

import dataclasses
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


@dataclasses.dataclass(frozen=True)
class ModesConfig:
    """How ``measure`` samples: ``episodes`` expert episodes give the states, ``observations`` of
    them (evenly spaced) get ``draws`` chunks each from fresh noise; ``far`` as in ``chunk_modes``;
    ``measure_policy`` False: the demonstrators' ``seed_disagreement`` alone (minutes: no flow policy is
    trained), e.g. to see whether a fresh multi-seed run's seeds act differently before paying
    for its demonstrations and sweep."""

    episodes: int = 16
    observations: int = 64
    draws: int = 16
    far: float = 2.0
    measure_policy: bool = True

    def __post_init__(self) -> None:
        for name in ("episodes", "observations"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.draws < 3:
            raise ValueError(f"draws must be >= 3 (chunk_modes needs 3 chunks per observation), got {self.draws}")
        if self.far <= 1:
            raise ValueError(f"far must be > 1 (a multiple of the median distance), got {self.far}")


def measure(
    task: Any, sample: Any, horizon: int, cfg: ModesConfig = ModesConfig(), key: jax.Array | None = None
) -> dict[str, Any]:
    """Both measurements on a Kinetix ``task`` (its ``expert_params`` are the demonstrators) and
    a policy's ``sample(obs [N, O], noise [N, H, A]) -> chunks [N, H, A]`` (``None``: the
    demonstrators' alone), at the states of ``cfg.episodes`` closed-loop episodes of the
    demonstrator mixture (``modes_at``)."""
    from rtc.training.data import expert_visits

    key = jax.random.key(0) if key is None else key
    k_states, k_noise = jax.random.split(key)
    obs, features = expert_visits(task, k_states, cfg.episodes, task.features)
    return modes_at(
        task.expert_params, obs, features, sample, (horizon, task.action_dim), cfg, k_noise, getattr(task, "clip", None)
    )


def modes_at(
    expert_params: Any,
    obs: np.ndarray,
    features: np.ndarray,
    sample: Any,
    chunk_shape: tuple[int, int],
    cfg: ModesConfig,
    key: jax.Array,
    clip: Any = None,
) -> dict[str, Any]:
    """``seed_disagreement`` of ``expert_params`` (stacked over seeds) at all ``features``
    ``[N, F]`` (None with one seed: there is nothing to disagree with), and ``chunk_modes`` of
    ``sample`` (None without one) at ``cfg.observations`` of ``obs`` ``[N, O]`` (evenly spaced), ``cfg.draws``
    chunks ``[H, A]`` (``chunk_shape``) each from fresh noise; with ``clip`` (chunks -> what the
    engine executes of them) also ``chunk_modes`` of the clipped chunks, ``executed``: a policy
    trained on unbounded expert actions differs in units the engine never executes."""
    seeds = int(jax.tree.leaves(expert_params)[0].shape[0])
    disagreement = seed_disagreement(expert_params, jnp.asarray(features)) if seeds >= 2 else None
    out = {
        "seeds": seeds,
        "states": len(obs),
        "seed_disagreement": disagreement,
        "chunk_modes": None,
        "config": dataclasses.asdict(cfg),
    }
    if sample is None:
        return out
    picked = np.linspace(0, len(obs) - 1, min(cfg.observations, len(obs))).round().astype(int)
    n = len(picked)
    noise = jax.random.normal(key, (n * cfg.draws, *chunk_shape))
    repeated = jnp.repeat(jnp.asarray(obs[picked]), cfg.draws, axis=0)  # [n * draws, O]
    chunks = jnp.reshape(sample(repeated, noise), (n, cfg.draws, *chunk_shape))
    out["chunk_modes"] = chunk_modes(chunks, cfg.far)
    if clip is not None:
        out["executed"] = chunk_modes(clip(chunks), cfg.far)
    return out
