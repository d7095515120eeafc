"""Analytic velocity fields with known answers: the demo and ``rtc serve --policy obstacle`` run on
them, and tests use them so that they are about the algorithm, not a network.

- ``GaussianMixtureField``: the *exact* marginal velocity of flow matching with the linear path
  ``x_t = (1 - t) x0 + t x1``, ``x0 ~ N(0, I)``, from noise to a Gaussian mixture over chunks.
  Non-linear in ``x_t`` (the mode posterior is a softmax), so its Jacobian is not the identity.
- ``obstacle_field``: the paper's Figure 2 situation as such a mixture: a 2-D path that passes an
  obstacle either above or below (50/50), observed through its phase (the control step).
- ``NonlinearField``: a fixed random tanh MLP over the whole chunk, whose Jacobian is dense
  across the horizon; the exact-VJP tests use it.

Parameters are NumPy arrays so other backends (torch) can rebuild the same fields.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

MeansFn = Callable[[Any], jax.Array]  # obs -> [batch, modes, horizon, action_dim]


@dataclasses.dataclass(frozen=True)
class GaussianMixtureField:
    """Exact flow-matching velocity towards ``sum_k w_k N(mu_k(obs), std_k^2 I)``.

    Per mode, ``x_t | k ~ N(t mu_k, var_k I)`` with ``var_k = (1-t)^2 + t^2 std_k^2`` and
    ``E[x1 - x0 | x_t, k] = mu_k + (t std_k^2 - (1 - t)) / var_k * (x_t - t mu_k)``; the field is the
    posterior-weighted mean of these.
    """

    means_fn: MeansFn
    stds: tuple[float, ...]
    mode_weights: tuple[float, ...]

    def _modes(self, obs: Any, x: jax.Array, a: jax.Array, sigma: jax.Array) -> tuple[jax.Array, ...]:
        """Per mode on the path ``a x1 + sigma eps``: ``(mu, posterior, std^2, var, x - a mu)``,
        broadcast to ``[B, K, H, A]``; ``a``, ``sigma``: ``[batch]``."""
        mu = self.means_fn(obs)  # [B, K, H, A]
        a, sigma = (jnp.asarray(c, jnp.float32)[:, None, None, None] for c in (a, sigma))
        std2 = jnp.asarray(self.stds, jnp.float32)[None, :, None, None] ** 2
        var = a**2 * std2 + sigma**2  # [B, K, 1, 1]
        diff = x.astype(jnp.float32)[:, None] - a * mu
        dim = x.shape[1] * x.shape[2]
        log_w = jnp.log(jnp.asarray(self.mode_weights, jnp.float32))[None, :]
        log_p = log_w - 0.5 * jnp.sum(diff**2, axis=(2, 3)) / var[:, :, 0, 0] - 0.5 * dim * jnp.log(var[:, :, 0, 0])
        return mu, jax.nn.softmax(log_p, axis=1)[:, :, None, None], std2, var, diff

    def __call__(self, obs: Any, x_t: jax.Array, t: jax.Array) -> jax.Array:
        t = t.astype(jnp.float32)
        mu, post, std2, var, diff = self._modes(obs, x_t, t, 1.0 - t)
        t = t[:, None, None, None]
        return jnp.sum(post * (mu + (t * std2 - (1.0 - t)) / var * diff), axis=1).astype(x_t.dtype)

    def posterior_mean(self, obs: Any, x: jax.Array, a: jax.Array, sigma: jax.Array) -> jax.Array:
        """``E[x1 | a x1 + sigma eps = x]`` for any path (``a``, ``sigma``: ``[batch]``): per mode
        ``x | k ~ N(a mu_k, (a^2 std_k^2 + sigma^2) I)`` and ``E[x1 | x, k] = mu_k + a std_k^2 /
        (a^2 std_k^2 + sigma^2) (x - a mu_k)``. It makes exact diffusion predictors (``rtc.diffusion``)."""
        mu, post, std2, var, diff = self._modes(obs, x, a, sigma)
        a = jnp.asarray(a, jnp.float32)[:, None, None, None]
        return jnp.sum(post * (mu + a * std2 / var * diff), axis=1)

    def mode_of(self, obs: Any, chunks: jax.Array, upto: int | None = None) -> jax.Array:
        """Index of the nearest mode mean for each chunk ``[batch, H, A]`` (over the first ``upto`` actions)."""
        mu = self.means_fn(obs)[:, :, :upto]
        dist = jnp.sum((chunks[:, None, :upto] - mu) ** 2, axis=(2, 3))
        return jnp.argmin(dist, axis=1)

    def sample(self, key: jax.Array, obs: Any) -> tuple[jax.Array, jax.Array]:
        """Exact samples of the target, one per batch element: ``(chunks, modes)``."""
        mu = self.means_fn(obs)
        k_mode, k_noise = jax.random.split(key)
        modes = jax.random.categorical(k_mode, jnp.log(jnp.asarray(self.mode_weights)), shape=mu.shape[:1])
        stds = jnp.asarray(self.stds)[modes][:, None, None]
        chosen = jnp.take_along_axis(mu, modes[:, None, None, None], axis=1)[:, 0]
        return chosen + stds * jax.random.normal(k_noise, chosen.shape), modes


@dataclasses.dataclass(frozen=True)
class ObstaclePaths:
    """Mode means of the Figure-2 course: x advances ``speed`` per step, y bumps by one of
    ``heights`` around the obstacle at ``obstacle_x`` (Gaussian bump of width ``width``), above
    (modes ``0 .. len(heights) - 1``) or below (the rest). ``obs``: phase (control step) ``[batch]``.
    Several clearances per side make within-side modes that only the later overlap tells apart.
    """

    horizon: int = 16
    speed: float = 1.0 / 16
    obstacle_x: float = 0.85
    width: float = 0.2
    heights: tuple[float, ...] = (0.6, 1.0, 1.4)

    @property
    def num_modes(self) -> int:
        return 2 * len(self.heights)

    def __call__(self, obs: jax.Array) -> jax.Array:
        steps = jnp.asarray(obs, jnp.float32)[:, None] + jnp.arange(self.horizon, dtype=jnp.float32)[None]
        x = steps * self.speed
        bump = jnp.exp(-0.5 * ((x - self.obstacle_x) / self.width) ** 2)
        signed = jnp.asarray(self.heights + tuple(-h for h in self.heights), jnp.float32)
        y = signed[None, :, None] * bump[:, None, :]
        return jnp.stack([jnp.broadcast_to(x[:, None], y.shape), y], axis=-1)  # [B, K, H, 2]

    def side(self, modes: jax.Array) -> jax.Array:
        """0 for a mode that passes above, 1 below."""
        return (jnp.asarray(modes) >= len(self.heights)).astype(jnp.int32)


def obstacle_field(horizon: int = 16, std: float = 0.05, **course: Any) -> GaussianMixtureField:
    """Equally likely ways round an obstacle (side x clearance); ``action_dim`` = 2."""
    paths = ObstaclePaths(horizon=horizon, **course)
    k = paths.num_modes
    return GaussianMixtureField(paths, stds=(std,) * k, mode_weights=(1.0 / k,) * k)


@dataclasses.dataclass(frozen=True, eq=False)
class NonlinearField:
    """``v = W2 tanh(W1 [vec(x_t), obs, t] + b1) - x_t``: dense, non-linear coupling across the chunk.

    ``obs``: ``[batch, obs_dim]``; ``t``: ``[batch]`` or per token ``[batch, horizon]`` (broadcast to
    the latter), so it also serves training-time RTC. Built by ``NonlinearField.random``; NumPy params.
    """

    w1: np.ndarray  # [H*A + obs_dim + H, hidden]
    b1: np.ndarray  # [hidden]
    w2: np.ndarray  # [hidden, H*A]
    horizon: int
    action_dim: int

    @classmethod
    def random(cls, seed: int, horizon: int, action_dim: int, obs_dim: int, hidden: int = 32) -> NonlinearField:
        rng = np.random.default_rng(seed)
        fan_in = horizon * action_dim + obs_dim + horizon
        return cls(
            w1=(rng.standard_normal((fan_in, hidden)) / np.sqrt(fan_in)).astype(np.float32) * 2.0,
            b1=(rng.standard_normal(hidden) * 0.5).astype(np.float32),
            w2=(rng.standard_normal((hidden, horizon * action_dim)) / np.sqrt(hidden)).astype(np.float32) * 2.0,
            horizon=horizon,
            action_dim=action_dim,
        )

    def __call__(self, obs: jax.Array, x_t: jax.Array, t: jax.Array) -> jax.Array:
        b = x_t.shape[0]
        t = jnp.broadcast_to(t[:, None] if t.ndim == 1 else t, (b, self.horizon)).astype(jnp.float32)
        inp = jnp.concatenate([x_t.reshape(b, -1).astype(jnp.float32), obs, t], axis=-1)
        h = jnp.tanh(inp @ self.w1 + self.b1)
        return (h @ self.w2).reshape(x_t.shape).astype(x_t.dtype) - x_t
