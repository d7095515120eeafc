"""A user's own benchmark task, written only against the ``rtc.tasks.Task`` attributes.

Run it through the whole benchmark (data, training recipe, sweep, claims, figures) with::

    rtc bench --task examples/fork_task.py:Fork

A damped cart under a noisy force must come to rest on one of two pads (left or right). The
expert holds the cart in the middle for a while, then picks a pad at random per episode: a late
multimodal decision, so chunks planned a few steps apart can disagree about the side.

The optional robot model (``robot_obs``, ``robot_step``: the cart's own noise-free dynamics) is
what lets ``vlash`` roll the cart's state forward over the delay; without it that one method is
refused and every other runs.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp


class ForkState(NamedTuple):
    x: jax.Array
    v: jax.Array
    side: jax.Array  # +1 right, -1 left: the expert's hidden choice
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class Fork:
    name: str = "fork"
    obs_dim: int = 3  # position, velocity, time
    action_dim: int = 1
    max_steps: int = 50
    action_noise: float = 0.1
    dt: float = 0.1
    force: float = 4.0
    damping: float = 1.5
    pad: float = 0.8  # the pads sit at +-pad
    tolerance: float = 0.1  # rest within this distance of a pad ...
    rest_speed: float = 0.15  # ... slower than this
    wait_steps: int = 8  # the expert decides after this many steps

    robot_obs: tuple[int, ...] = (0, 1)  # the cart's position and velocity; the clock is not the robot's

    def _obs(self, s: ForkState) -> jax.Array:
        return jnp.stack([s.x, s.v, s.t / self.max_steps])

    def _move(self, x: jax.Array, v: jax.Array, force: jax.Array) -> tuple[jax.Array, jax.Array]:
        v = v + (self.force * force - self.damping * v) * self.dt
        return x + v * self.dt, v

    def robot_step(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The cart one noise-free step on; the clock entry as last observed."""
        x, v = self._move(obs[0], obs[1], jnp.clip(action[0], -1.0, 1.0))
        return obs.at[0].set(x).at[1].set(v)

    def reset(self, key: jax.Array) -> tuple[ForkState, jax.Array]:
        k_x, k_side = jax.random.split(key)
        side = jnp.where(jax.random.bernoulli(k_side), 1.0, -1.0)
        s = ForkState(jax.random.uniform(k_x, (), minval=-0.05, maxval=0.05), jnp.float32(0.0), side, jnp.int32(0))
        return s, self._obs(s)

    def step(self, key: jax.Array, s: ForkState, action: jax.Array):
        x, v = self._move(s.x, s.v, jnp.clip(action[0], -1.0, 1.0) + self.action_noise * jax.random.normal(key))
        s = ForkState(x, v, s.side, s.t + 1)
        rest = (jnp.abs(jnp.abs(x) - self.pad) < self.tolerance) & (jnp.abs(v) < self.rest_speed)
        out = jnp.abs(x) > 1.2
        return s, self._obs(s), rest | out | (s.t >= self.max_steps), rest

    def expert(self, key: jax.Array, s: ForkState) -> jax.Array:
        del key
        target = jnp.where(s.t < self.wait_steps, 0.0, s.side * self.pad)
        v_des = jnp.clip(2.0 * (target - s.x), -1.0, 1.0)
        a = (v_des - s.v) / (self.force * self.dt) + self.damping * s.v / self.force
        return jnp.clip(a, -1.0, 1.0)[None]
