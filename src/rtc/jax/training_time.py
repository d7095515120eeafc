"""Training-time RTC (Black, Ren, Equi, Levine 2025, "Training-Time Action Conditioning for Efficient
Real-Time Chunking"): simulate the delay in training, so inference needs no VJP and no beta.

Training: per example a delay d is drawn from {0 .. d_max}; the first d action tokens are the
ground truth at flow time 1 (clean), the rest follow the usual path; the loss covers the non-prefix
tokens only. Inference: at every Euler step the first d tokens are the committed actions at time 1.
Only a hard prefix is conditioned; the later overlap is free. The model must accept a per-token flow
time ``t: [batch, horizon]`` (``rtc.models.FlowMixer`` does).

A per-token time here takes two values per example (1 on the prefix, tau elsewhere): a field
that accepts ``rtc.jax.times.TokenTimes`` gets them factored (the loss and the sampler alike), so
it can condition once per distinct time, not once per token.
"""

from __future__ import annotations

from typing import Any, Literal

import jax
import jax.numpy as jnp

from rtc.jax.sampling import VelocityFn, checked_velocity, integrate
from rtc.jax.times import TokenTimes, times_for
from rtc.validation import check_chunk_ndim, check_num_steps, check_shape, concrete_int

DelayWeighting = Literal["uniform", "exp"]


def prefix_times(prefix: jax.Array, tau: jax.Array) -> TokenTimes:
    """Time 1 on the ``prefix`` tokens (``[batch, horizon]`` bool), ``tau`` on the rest:
    ``values = [tau, 1]``, ``index = prefix``. A scalar ``tau`` (sampling: one flow time for the
    whole batch) gives ``values [1, 2]``, shared by the batch; a ``[batch]`` one (training),
    ``values [batch, 2]``."""
    tau = jnp.asarray(tau, jnp.float32).reshape(-1)
    return TokenTimes(jnp.stack([tau, jnp.ones_like(tau)], axis=1), prefix.astype(jnp.int32))


def delay_probabilities(max_delay: int, weighting: DelayWeighting = "exp") -> jax.Array:
    """P(d) for d = 0 .. max_delay: uniform, or ``exp(-d)``-decreasing weights (normalised)."""
    if max_delay < 0:
        raise ValueError(f"max_delay must be >= 0, got {max_delay}")
    if weighting not in ("uniform", "exp"):
        raise ValueError(f"delay weighting must be 'uniform' or 'exp', got {weighting!r}")
    w = jnp.ones(max_delay + 1) if weighting == "uniform" else jnp.exp(-jnp.arange(max_delay + 1.0))
    return w / w.sum()


def prefix_mask(delays: jax.Array, horizon: int) -> jax.Array:
    """``[batch]`` delays -> ``[batch, horizon]`` bool, True on the first d tokens."""
    return jnp.arange(horizon)[None, :] < jnp.asarray(delays).reshape(-1, 1)


def training_time_loss(
    velocity_fn: VelocityFn,
    obs: Any,
    actions: jax.Array,
    key: jax.Array,
    max_delay: int,
    weighting: DelayWeighting = "exp",
) -> jax.Array:
    """Flow matching with a clean, unpenalised prefix of random length (``actions``: ``[B, H, A]``)."""
    k_t, k_n, k_d = jax.random.split(key, 3)
    b, h, _ = actions.shape
    delays = jax.random.choice(k_d, max_delay + 1, (b,), p=delay_probabilities(max_delay, weighting))
    prefix = prefix_mask(delays, h)
    times = prefix_times(prefix, jax.random.uniform(k_t, (b,)))
    t = times.dense(b)  # [B, H]
    noise = jax.random.normal(k_n, actions.shape)
    x_t = (1 - t[..., None]) * noise + t[..., None] * actions
    err = (velocity_fn(obs, x_t, times_for(velocity_fn, times, b)) - (actions - noise)) ** 2
    free = (~prefix)[..., None]
    return jnp.sum(err * free) / jnp.maximum(jnp.sum(free) * actions.shape[-1], 1.0)


def sample_training_time(
    velocity_fn: VelocityFn,
    obs: Any,
    noise: jax.Array,
    prev_chunk: jax.Array,
    inference_delay: Any,
    num_steps: Any,
) -> jax.Array:
    """Euler sampling with the first d actions held at ``prev_chunk`` (time 1 there). ``[B, H, A]``.

    Returns the prefix exactly; ``d = 0`` is plain ``sample_flow``.
    """
    check_chunk_ndim("noise", noise.shape)
    check_shape("prev_chunk", prev_chunk.shape, noise.shape)
    check_num_steps(num_steps)
    h = noise.shape[1]
    d = concrete_int(inference_delay)
    if d is not None and not 0 <= d <= h:
        raise ValueError(f"inference_delay must satisfy 0 <= d <= horizon = {h}, got {d}")
    prefix = prefix_mask(jnp.asarray(inference_delay), h)  # [1, H]
    target = jnp.where(prefix[..., None], prev_chunk.astype(noise.dtype), 0.0)

    def clamp(x: jax.Array) -> jax.Array:
        return jnp.where(prefix[..., None], target, x)

    def update(x: jax.Array, i: jax.Array, tau: jax.Array, dt: jax.Array) -> jax.Array:
        x = clamp(x)
        times = prefix_times(prefix, tau)  # values [1, 2], index [1 or B, H]
        return x + dt * checked_velocity(velocity_fn(obs, x, times_for(velocity_fn, times, x.shape[0])), x)

    return clamp(integrate(update, noise, num_steps))
