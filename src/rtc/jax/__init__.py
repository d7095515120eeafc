"""JAX backend of guided inference: every sampler takes an explicit ``noise`` and is jit-able."""

from rtc.jax.bid import sample_bid
from rtc.jax.methods import sample_chunk
from rtc.jax.sampling import VelocityFn, guided_velocity, sample_flow, sample_inpaint, sample_rtc
from rtc.jax.training_time import sample_training_time, training_time_loss
from rtc.jax.vlash import roll_forward, sample_vlash

__all__ = [
    "VelocityFn",
    "guided_velocity",
    "roll_forward",
    "sample_bid",
    "sample_chunk",
    "sample_flow",
    "sample_inpaint",
    "sample_rtc",
    "sample_training_time",
    "sample_vlash",
    "training_time_loss",
]
