"""The paper's Figure-2 situation as a task: a point mass, pushed by noisy forces, must pass a round
obstacle above or below to reach the finish line. The expert heads straight at the obstacle, then
swerves to a side it picked at random per episode: the decision is made late, at speed, where two
chunks planned a few steps apart can disagree."""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from rtc.tasks.base import noisy, random_sign


class ObstacleState(NamedTuple):
    pos: jax.Array  # [2]
    vel: jax.Array  # [2]
    side: jax.Array  # +1 above, -1 below: the expert's hidden choice
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """Force control of a damped point mass; obstacle disk at the origin; success: cross x = finish."""

    name: str = "obstacle"
    obs_dim: int = 4
    action_dim: int = 2
    max_steps: int = 60
    action_noise: float = 0.1  # N(0, 0.1^2) on every executed force, as the paper's Kinetix levels
    dt: float = 0.1
    force: float = 3.0  # acceleration per unit of action
    damping: float = 1.0
    radius: float = 0.45
    waypoint_y: float = 0.8
    swerve_x: float = -0.8  # the expert heads straight at the obstacle until here: a late decision
    finish_x: float = 1.0
    speed: float = 1.0  # the expert's cruise speed

    robot_obs: tuple[int, ...] = (0, 1, 2, 3)  # the point mass is the robot: the whole observation
    # a relative action space's reference: each force relative to the velocity along it (a
    # class constant, not a field: the demonstrations' cache key stays what it was)
    action_state: ClassVar[tuple[int | None, ...]] = (2, 3)

    def _obs(self, s: ObstacleState) -> jax.Array:
        return jnp.concatenate([s.pos, s.vel])

    def _move(self, pos: jax.Array, vel: jax.Array, force: jax.Array) -> tuple[jax.Array, jax.Array]:
        vel = vel + (self.force * force - self.damping * vel) * self.dt
        return pos + vel * self.dt, vel

    def robot_step(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The point mass one noise-free step on (``rtc.tasks.base``'s robot model)."""
        return jnp.concatenate(self._move(obs[:2], obs[2:4], jnp.clip(action, -1.0, 1.0)))

    def reset(self, key: jax.Array) -> tuple[ObstacleState, jax.Array]:
        k_pos, k_side = jax.random.split(key)
        pos = jnp.array([-1.2, 0.0]) + jax.random.uniform(k_pos, (2,), minval=-0.05, maxval=0.05)
        s = ObstacleState(pos, jnp.zeros(2), random_sign(k_side), jnp.int32(0))
        return s, self._obs(s)

    def step(self, key: jax.Array, s: ObstacleState, action: jax.Array):
        pos, vel = self._move(s.pos, s.vel, noisy(key, action, self.action_noise))
        s = ObstacleState(pos, vel, s.side, s.t + 1)
        crashed = (jnp.linalg.norm(pos) < self.radius) | (jnp.abs(pos[1]) > 1.5)
        success = (pos[0] >= self.finish_x) & ~crashed
        done = crashed | success | (s.t >= self.max_steps)
        return s, self._obs(s), done, success

    def expert(self, key: jax.Array, s: ObstacleState) -> jax.Array:
        del key
        approach = jnp.array([self.swerve_x + 0.1, 0.0])
        waypoint = jnp.array([0.0, self.waypoint_y]) * jnp.array([1.0, s.side])
        goal = jnp.array([self.finish_x + 0.3, 0.0])
        target = jnp.where(s.pos[0] < self.swerve_x, approach, jnp.where(s.pos[0] < -0.05, waypoint, goal))
        direction = target - s.pos
        v_des = self.speed * direction / (jnp.linalg.norm(direction) + 1e-6)
        # Invert the dynamics for the force that reaches v_des in one step, then clip.
        a = (v_des - s.vel) / (self.force * self.dt) + self.damping * s.vel / self.force
        return jnp.clip(a, -1.0, 1.0)
