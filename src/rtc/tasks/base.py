"""The task interface of the benchmark engine, shared by the fast suite and Kinetix.

A task is any object with ``obs_dim``, ``action_dim``, ``max_steps`` and three pure, jittable,
*unbatched* functions (the engine ``vmap``s them):

- ``reset(key) -> (state, obs)``
- ``step(key, state, action) -> (state, obs, done, success)``: applies the commanded action plus
  the task's Gaussian action noise (drawn from ``key``); ``done`` ends the episode, ``success``
  says whether it ended well;
- ``expert(key, state) -> action``: the scripted demonstrator (it may read hidden state, such as
  which way round it decided to go).

``state`` is any pytree. A user's own task plugs in by providing the same attributes.
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
import jax.numpy as jnp


class Task(Protocol):
    name: str
    obs_dim: int
    action_dim: int
    max_steps: int
    action_noise: float

    def reset(self, key: jax.Array) -> tuple[Any, jax.Array]: ...

    def step(self, key: jax.Array, state: Any, action: jax.Array) -> tuple[Any, jax.Array, jax.Array, jax.Array]: ...

    def expert(self, key: jax.Array, state: Any) -> jax.Array: ...


def noisy(key: jax.Array, action: jax.Array, scale: float) -> jax.Array:
    """The executed force: the command clipped to [-1, 1], plus N(0, scale^2) noise."""
    return jnp.clip(action, -1.0, 1.0) + scale * jax.random.normal(key, action.shape)


def random_sign(key: jax.Array) -> jax.Array:
    return jnp.where(jax.random.bernoulli(key), 1.0, -1.0)
