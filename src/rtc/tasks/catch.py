"""Two balls fall; a force-controlled paddle must be under one of them when it lands. The expert
waits in the middle, then goes for a ball it picked at random per episode: averaging the two plans
(TE) or switching mid-way misses both."""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from rtc.tasks.base import noisy


class CatchState(NamedTuple):
    paddle: jax.Array  # [2]: x, vx
    balls: jax.Array  # [2 balls, 4]: x, y, vx, vy
    landed: jax.Array  # [2] bool
    caught: jax.Array  # bool
    target: jax.Array  # int: the ball the expert goes for
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class Catch:
    name: str = "catch"
    obs_dim: int = 10
    action_dim: int = 1
    max_steps: int = 40
    action_noise: float = 0.1  # N(0, 0.1^2) on every executed force, as the paper's Kinetix levels
    dt: float = 0.05
    gravity: float = 1.2
    force: float = 8.0
    damping: float = 2.0
    half_width: float = 0.12
    commit_time: float = 0.8  # the expert waits in the middle until its ball is this close to landing

    robot_obs: tuple[int, ...] = (0, 1)  # the paddle's x and vx; the balls are the environment
    action_state: ClassVar[tuple[int | None, ...]] = (1,)  # a relative action space: the force relative to vx

    def _obs(self, s: CatchState) -> jax.Array:
        return jnp.concatenate([s.paddle, s.balls.reshape(-1)])

    def _move(self, paddle: jax.Array, force: jax.Array) -> jax.Array:
        vx = paddle[1] + (self.force * force - self.damping * paddle[1]) * self.dt
        return jnp.stack([jnp.clip(paddle[0] + vx * self.dt, -1.0, 1.0), vx])

    def robot_step(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The paddle one noise-free step on; the balls as last observed (``rtc.tasks.base``)."""
        return obs.at[:2].set(self._move(obs[:2], jnp.clip(action, -1.0, 1.0)[0]))

    def reset(self, key: jax.Array) -> tuple[CatchState, jax.Array]:
        k_x, k_y, k_v, k_t = jax.random.split(key, 4)
        # one ball on each half, so the two landing spots are far apart
        x = jnp.array([-0.55, 0.55]) + jax.random.uniform(k_x, (2,), minval=-0.15, maxval=0.15)
        y = 1.0 + jax.random.uniform(k_y, (2,), minval=0.0, maxval=0.1)
        vx = jax.random.uniform(k_v, (2,), minval=-0.2, maxval=0.2)
        balls = jnp.stack([x, y, vx, jnp.zeros(2)], axis=-1)
        s = CatchState(
            jnp.zeros(2), balls, jnp.zeros(2, bool), jnp.bool_(False), jax.random.randint(k_t, (), 0, 2), jnp.int32(0)
        )
        return s, self._obs(s)

    def step(self, key: jax.Array, s: CatchState, action: jax.Array):
        paddle = self._move(s.paddle, noisy(key, action, self.action_noise)[0])
        x = paddle[0]
        b = s.balls
        vy = b[:, 3] - self.gravity * self.dt
        moved = jnp.stack([b[:, 0] + b[:, 2] * self.dt, b[:, 1] + vy * self.dt, b[:, 2], vy], axis=-1)
        balls = jnp.where(s.landed[:, None], b, moved)
        landing = (balls[:, 1] <= 0.0) & ~s.landed
        caught = s.caught | jnp.any(landing & (jnp.abs(balls[:, 0] - x) <= self.half_width))
        landed = s.landed | landing
        s = CatchState(paddle, balls, landed, caught, s.target, s.t + 1)
        done = caught | jnp.all(landed) | (s.t >= self.max_steps)
        return s, self._obs(s), done, caught

    def expert(self, key: jax.Array, s: CatchState) -> jax.Array:
        del key
        ball = s.balls[s.target]
        # time to land: y + vy t - g t^2 / 2 = 0
        t_land = (ball[3] + jnp.sqrt(ball[3] ** 2 + 2 * self.gravity * jnp.maximum(ball[1], 0.0))) / self.gravity
        x_land = jnp.where(t_land > self.commit_time, 0.0, ball[0] + ball[2] * t_land)
        v_des = jnp.clip((x_land - s.paddle[0]) / jnp.maximum(t_land, 0.15), -2.0, 2.0)
        a = (v_des - s.paddle[1]) / (self.force * self.dt) + self.damping * s.paddle[1] / self.force
        return jnp.clip(a, -1.0, 1.0)[None]
