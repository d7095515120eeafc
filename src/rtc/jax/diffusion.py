"""A JAX diffusion network as a velocity field (``rtc.diffusion`` has the derivation), and DDIM.

``net(obs, x_k, k) -> prediction``: ``x_k`` ``[batch, horizon, action_dim]`` on the VP path,
``k`` ``[batch]`` (float32 fractional timesteps, or int32 for ``timestep="nearest"``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from rtc.diffusion import DEFAULT_SPEC, DiffusionSpec, NoiseSchedule, estimates, prediction_target, vp_coefficients
from rtc.jax.sampling import VelocityFn
from rtc.validation import check_num_steps

DiffusionNet = Callable[[Any, jax.Array, jax.Array], jax.Array]


def timestep_of(schedule: NoiseSchedule, tau: jax.Array, spec: DiffusionSpec) -> tuple[jax.Array, jax.Array]:
    """``(k, tau read)``: the network timestep for flow time ``tau`` ``[batch]`` and the flow time
    the point is read at (``tau`` clamped to the schedule's range; snapped, for ``"nearest"``)."""
    times = jnp.asarray(schedule.flow_times, jnp.float32)
    tau = jnp.clip(tau.astype(jnp.float32), times[-1], times[0])
    a, _, _ = vp_coefficients(tau)
    abar = jnp.asarray(schedule.alphas_cumprod[::-1], jnp.float32)  # increasing, for interp
    ks = jnp.arange(schedule.num_train_timesteps - 1, -1, -1, dtype=jnp.float32)
    k = jnp.interp(a * a, abar, ks)
    if spec.timestep == "nearest":
        k = jnp.round(k).astype(jnp.int32)
        tau = times[k]
    return k, tau


def velocity_field(net: DiffusionNet, schedule: NoiseSchedule, spec: DiffusionSpec = DEFAULT_SPEC) -> VelocityFn:
    """``v(obs, x_tau, tau)`` of this package's flow convention for a diffusion network."""
    clip = None if spec.clip_sample is None else (lambda x1: jnp.clip(x1, -spec.clip_sample, spec.clip_sample))

    def velocity(obs: Any, x: jax.Array, t: jax.Array) -> jax.Array:
        k, tau = timestep_of(schedule, t, spec)
        a, sigma, n = (c[:, None, None] for c in vp_coefficients(tau))
        x_vp = x.astype(jnp.float32) / n
        pred = net(obs, x_vp.astype(x.dtype), k).astype(jnp.float32)
        x1, eps = estimates(pred, x_vp, a, sigma, spec.prediction, clip)
        return (x1 - eps).astype(x.dtype)

    return velocity


def sample_ddim(
    net: DiffusionNet,
    schedule: NoiseSchedule,
    obs: Any,
    noise: jax.Array,
    num_steps: int,
    spec: DiffusionSpec = DEFAULT_SPEC,
) -> jax.Array:
    """Deterministic DDIM (eta = 0) from ``x = noise`` at ``k = K-1`` down to ``k = 0``, ``num_steps``
    evenly spaced integer timesteps, ending at ``abar = 1`` (``diffusers``' ``set_alpha_to_one``):
    the native sampler the converted field is checked against. ``[batch, horizon, action_dim]``."""
    if not isinstance(num_steps, int):
        raise ValueError(f"num_steps must be a Python int (the timesteps are a table), got {num_steps!r}")
    check_num_steps(num_steps)
    K = schedule.num_train_timesteps
    steps = jnp.asarray([round(K - 1 - i * (K - 1) / max(num_steps - 1, 1)) for i in range(num_steps)])
    abar = jnp.asarray(schedule.alphas_cumprod, jnp.float32)
    clip = None if spec.clip_sample is None else (lambda x1: jnp.clip(x1, -spec.clip_sample, spec.clip_sample))

    def step(x: jax.Array, i: jax.Array) -> tuple[jax.Array, None]:
        k = steps[i]
        a, sigma = jnp.sqrt(abar[k]), jnp.sqrt(1.0 - abar[k])
        k_in = jnp.full((x.shape[0],), k, jnp.int32 if spec.timestep == "nearest" else jnp.float32)
        x1, eps = estimates(net(obs, x, k_in).astype(jnp.float32), x, a, sigma, spec.prediction, clip)
        abar_next = jnp.where(i + 1 < num_steps, abar[steps[jnp.minimum(i + 1, num_steps - 1)]], 1.0)
        return (jnp.sqrt(abar_next) * x1 + jnp.sqrt(1.0 - abar_next) * eps).astype(x.dtype), None

    return jax.lax.scan(step, noise, jnp.arange(num_steps))[0]


def mixture_network(field: Any, schedule: NoiseSchedule, prediction: str = "epsilon") -> DiffusionNet:
    """The exact diffusion network of a ``GaussianMixtureField``'s target, for known-answer tests:
    at timestep ``k`` (fractional ones read the table linearly, as ``timestep_of`` inverts it) the
    posterior mean gives ``x1`` and ``eps``, and the prediction follows from them."""
    table = jnp.asarray(schedule.alphas_cumprod, jnp.float32)
    steps = jnp.arange(schedule.num_train_timesteps, dtype=jnp.float32)

    def net(obs: Any, x: jax.Array, k: jax.Array) -> jax.Array:
        abar = jnp.interp(k.astype(jnp.float32), steps, table)
        a, sigma = jnp.sqrt(abar), jnp.sqrt(1.0 - abar)
        x1 = field.posterior_mean(obs, x, a, sigma)
        a, sigma = a[:, None, None], sigma[:, None, None]
        return prediction_target(x1, (x - a * x1) / sigma, a, sigma, prediction).astype(x.dtype)

    return net
