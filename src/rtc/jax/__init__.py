"""JAX backend of guided inference: every sampler takes an explicit ``noise`` and is jit-able."""

from rtc.jax.bid import sample_bid
from rtc.jax.sampling import VelocityFn, guided_velocity, sample_flow, sample_inpaint, sample_rtc

__all__ = ["VelocityFn", "guided_velocity", "sample_bid", "sample_flow", "sample_inpaint", "sample_rtc"]
