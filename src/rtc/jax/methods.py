"""One chunk for any registered method (``rtc.methods``), in JAX: the runtime's ``VelocityPolicy``
and the benchmark engine both sample through here, so a method means the same in both."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from rtc.jax.bid import sample_bid
from rtc.jax.sampling import VelocityFn, sample_flow, sample_inpaint, sample_rtc
from rtc.jax.training_time import sample_training_time
from rtc.jax.vlash import sample_vlash
from rtc.methods import BID_MODE_SIZE, BID_SAMPLES, GUIDANCE_LIMIT, Method, sample_chunk_with, sampler_table

# this backend's samplers, by kind (``rtc.methods.Sampler``)
SAMPLERS = sampler_table(sample_flow, sample_rtc, sample_bid, sample_inpaint, sample_training_time, sample_vlash)


def sample_chunk(
    method: Method,
    velocity_fn: VelocityFn,
    obs: Any,
    key: jax.Array,
    prev_chunk: jax.Array | None,
    inference_delay: Any,
    execution_horizon: Any,
    num_steps: Any,
    shape: tuple[int, int, int],
    max_guidance_weight: Any = GUIDANCE_LIMIT,
    bid_samples: int = BID_SAMPLES,
    bid_mode_size: int = BID_MODE_SIZE,
    weak_velocity_fn: VelocityFn | None = None,
    rows: jax.Array | None = None,
) -> jax.Array:
    """``[batch, horizon, action_dim]`` (``shape``) from the noise ``normal(key, shape)``
    (BID: ``[bid_samples, *shape]``); the dispatch is ``rtc.methods.sample_chunk_with``'s.
    ``rows``: sample only these rows of that batch (their noise is the full draw's rows, so a
    batch that dropped some rollouts samples the others exactly as the whole batch would)."""

    def noise(*lead: int) -> jax.Array:
        draw = jax.random.normal(key, (*lead, *shape))
        return draw if rows is None else jnp.take(draw, rows, axis=len(lead))

    return sample_chunk_with(
        SAMPLERS,
        method,
        velocity_fn,
        obs,
        noise,
        prev_chunk,
        inference_delay,
        execution_horizon,
        num_steps,
        max_guidance_weight,
        bid_samples,
        bid_mode_size,
        weak_velocity_fn,
    )
