"""A straightforward reference of exact RTC guidance: one VJP per example under ``jax.vmap``.

This is how the paper's own JAX code takes the guidance gradient (a per-example ``jax.vjp``,
vmapped over the batch, inside a ``fori_loop`` of Euler steps). ``rtc.jax.sample_rtc`` takes one
VJP of the whole batch instead, which equals this exactly when batch elements are independent.
Kept for two jobs: a test oracle for ``sample_rtc`` and the baseline that
``benchmarks/sampler_latency.py`` prints next to it. Not registered as a method.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rtc.jax.sampling import VelocityFn
from rtc.masks import guidance_weight, prefix_weights
from rtc.methods import GUIDANCE_LIMIT


def reference_sample_rtc(
    velocity_fn: VelocityFn,
    obs: jax.Array,
    noise: jax.Array,
    prev_chunk: jax.Array,
    inference_delay: int,
    execution_horizon: int,
    num_steps: int,
    max_guidance_weight: float = GUIDANCE_LIMIT,
) -> jax.Array:
    """Exact RTC (exp schedule) example by example. ``obs``: ``[batch, obs_dim]``; ``noise``,
    ``prev_chunk`` and the result: ``[batch, horizon, action_dim]``."""
    weights = prefix_weights(inference_delay, execution_horizon, noise.shape[1], "exp", xp=jnp)[:, None]
    dt = 1.0 / num_steps

    def one(o: jax.Array, x0: jax.Array, y: jax.Array) -> jax.Array:  # unbatched: [O], [H, A], [H, A]
        def step(i: jax.Array, x: jax.Array) -> jax.Array:
            tau = i.astype(jnp.float32) * dt

            def denoise(x_: jax.Array) -> tuple[jax.Array, jax.Array]:
                v = velocity_fn(o[None], x_[None], jnp.full((1,), tau))[0]
                return x_ + (1.0 - tau) * v, v

            x1_hat, vjp_fn, v = jax.vjp(denoise, x, has_aux=True)
            (correction,) = vjp_fn((y - x1_hat) * weights)
            return x + dt * (v + guidance_weight(tau, max_guidance_weight, xp=jnp) * correction)

        return jax.lax.fori_loop(0, num_steps, step, x0)

    return jax.vmap(one)(obs, noise, prev_chunk)
