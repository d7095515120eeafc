"""One chunk for any registered method (``rtc.methods``), in JAX: the runtime's ``VelocityPolicy``
and the benchmark engine both sample through here, so a method means the same in both."""

from __future__ import annotations

from typing import Any

import jax

from rtc.jax.bid import sample_bid
from rtc.jax.sampling import VelocityFn, sample_flow, sample_inpaint, sample_rtc
from rtc.jax.training_time import sample_training_time
from rtc.jax.vlash import sample_vlash
from rtc.methods import BID_MODE_SIZE, BID_SAMPLES, GUIDANCE_LIMIT, Method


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
) -> jax.Array:
    """``[batch, horizon, action_dim]`` (``shape``) from the noise ``normal(key, shape)``
    (BID: ``[bid_samples, *shape]``). Plain flow sampling when the method ignores the previous
    chunk or ``prev_chunk`` is None (an episode's first chunk)."""
    if prev_chunk is None or not method.uses_prev_chunk:
        return sample_flow(velocity_fn, obs, jax.random.normal(key, shape), num_steps)
    d, s = inference_delay, execution_horizon
    if method.sampler == "bid":
        noise = jax.random.normal(key, (bid_samples, *shape))
        weak = method.weak_field(weak_velocity_fn)
        return sample_bid(velocity_fn, obs, noise, prev_chunk, d, s, num_steps, bid_mode_size, weak)
    noise = jax.random.normal(key, shape)
    if method.sampler == "guided":
        return sample_rtc(
            velocity_fn,
            obs,
            noise,
            prev_chunk,
            d,
            s,
            num_steps,
            method.schedule,
            max_guidance_weight,
            method.jacobian,
            method.guided_steps,
        )
    if method.sampler == "inpaint":
        return sample_inpaint(velocity_fn, obs, noise, prev_chunk, d, s, num_steps, method.schedule)
    if method.sampler == "training_time":
        return sample_training_time(velocity_fn, obs, noise, prev_chunk, d, num_steps)
    if method.sampler == "vlash":  # obs is the forecast one (rtc.jax.vlash.roll_forward, the caller's)
        return sample_vlash(velocity_fn, obs, noise, prev_chunk, d, num_steps)
    raise ValueError(f"method {method.name!r}: unknown sampler {method.sampler!r}")
