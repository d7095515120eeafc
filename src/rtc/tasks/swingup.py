"""Torque-limited pendulum swing-up and balance under noisy torque. The expert pumps energy starting
to the left or to the right (chosen at random), then balances: balancing needs closed-loop control."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from rtc.tasks.base import noisy, random_sign


class SwingState(NamedTuple):
    theta: jax.Array  # 0 = hanging down
    omega: jax.Array
    first_push: jax.Array  # +-1: the expert's hidden choice
    upright_for: jax.Array  # consecutive steps balanced
    t: jax.Array


def _wrap(x: jax.Array) -> jax.Array:
    return (x + jnp.pi) % (2 * jnp.pi) - jnp.pi


@dataclasses.dataclass(frozen=True)
class Swingup:
    name: str = "swingup"
    obs_dim: int = 3
    action_dim: int = 1
    max_steps: int = 100
    action_noise: float = 0.1  # N(0, 0.1^2) on every executed force, as the paper's Kinetix levels
    dt: float = 0.05
    g_over_l: float = 10.0
    max_torque: float = 5.0
    friction: float = 0.1
    hold_steps: int = 15  # balanced this long = success

    robot_obs: tuple[int, ...] = (0, 1, 2)  # the pendulum is the robot: the whole observation

    def _obs_of(self, theta: jax.Array, omega: jax.Array) -> jax.Array:
        return jnp.stack([jnp.cos(theta), jnp.sin(theta), omega / 5.0])

    def _obs(self, s: SwingState) -> jax.Array:
        return self._obs_of(s.theta, s.omega)

    def _move(self, theta: jax.Array, omega: jax.Array, torque: jax.Array) -> tuple[jax.Array, jax.Array]:
        alpha = -self.g_over_l * jnp.sin(theta) - self.friction * omega + torque * self.max_torque
        omega = omega + alpha * self.dt
        return theta + omega * self.dt, omega

    def robot_step(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The pendulum one noise-free step on, from its observed angle and rate (``rtc.tasks.base``)."""
        theta, omega = jnp.arctan2(obs[1], obs[0]), obs[2] * 5.0
        return self._obs_of(*self._move(theta, omega, jnp.clip(action, -1.0, 1.0)[0]))

    def reset(self, key: jax.Array) -> tuple[SwingState, jax.Array]:
        k_th, k_dir = jax.random.split(key)
        theta = jax.random.uniform(k_th, (), minval=-0.05, maxval=0.05)
        s = SwingState(theta, jnp.float32(0.0), random_sign(k_dir), jnp.int32(0), jnp.int32(0))
        return s, self._obs(s)

    def step(self, key: jax.Array, s: SwingState, action: jax.Array):
        theta, omega = self._move(s.theta, s.omega, noisy(key, action, self.action_noise)[0])
        up = (jnp.abs(_wrap(theta - jnp.pi)) < 0.3) & (jnp.abs(omega) < 2.0)
        upright_for = jnp.where(up, s.upright_for + 1, 0)
        s = SwingState(theta, omega, s.first_push, upright_for, s.t + 1)
        success = upright_for >= self.hold_steps
        return s, self._obs(s), success | (s.t >= self.max_steps), success

    def expert(self, key: jax.Array, s: SwingState) -> jax.Array:
        del key
        err = _wrap(s.theta - jnp.pi)
        balance = -(12.0 * err + 3.0 * s.omega) / self.max_torque
        energy = 0.5 * s.omega**2 + self.g_over_l * (1 - jnp.cos(s.theta))
        gap = 2 * self.g_over_l - energy
        direction = jnp.where(jnp.abs(s.omega) < 0.3, s.first_push, jnp.sign(s.omega))
        pump = jnp.clip(gap, -1.0, 1.0) * direction
        return jnp.clip(jnp.where(jnp.abs(err) < 0.6, balance, pump), -1.0, 1.0)[None]
