"""VLASH's offset-aware training examples (``rtc.jax.vlash`` for the method).

For a transition at step t of an episode and an offset o drawn uniformly from {0 .. max_offset},
the example is: the observation at t with its robot entries (``robot_obs``) replaced by the
*recorded* ones at t + o, and the target chunk that starts at t + o. The environment stays as it
was seen at t, exactly what the policy meets at inference, where the robot's state is rolled
forward over the delay and the rest of the observation is stale. Offset 0 is the base policy's
example exactly. An offset that would run past the episode's last transition stops there (the
demonstration ends; its chunks repeat the last action past the end, ``rtc.training.data``).
"""

from __future__ import annotations

import numpy as np


def episode_last_index(episode: np.ndarray | None, n: int) -> np.ndarray:
    """``[n]``: for each transition, the index of its episode's last one. ``episode`` must number
    each episode's transitions as one contiguous block in time order (``collect`` does)."""
    if episode is None:
        raise ValueError("VLASH's offsets need each transition's episode (Dataset.episode); this dataset has none")
    episode = np.asarray(episode)
    if episode.shape != (n,):
        raise ValueError(f"episode must have shape ({n},), got {episode.shape}")
    ends = np.append(np.flatnonzero(episode[1:] != episode[:-1]), n - 1)  # the last index of every block
    if len(np.unique(episode)) != len(ends):
        raise ValueError("episode must number each episode's transitions as one contiguous block")
    return ends[np.searchsorted(ends, np.arange(n))]


def offset_examples(
    obs: np.ndarray,
    chunks: np.ndarray,
    last: np.ndarray,
    idx: np.ndarray,
    offsets: np.ndarray,
    robot_obs: tuple[int, ...],
) -> tuple[np.ndarray, np.ndarray]:
    """The examples at transitions ``idx [B]`` with ``offsets [B]`` (module doc): ``obs [B, O]``
    and ``chunks [B, H, A]``. ``obs [N, O]``, ``chunks [N, H, A]``, ``last``: ``episode_last_index``."""
    later = np.minimum(idx + offsets, last[idx])
    x = obs[idx].copy()
    robot = list(robot_obs)
    x[:, robot] = obs[later][:, robot]
    return x, chunks[later]
