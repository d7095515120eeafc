"""PyTorch backend of guided inference (optional extra ``rtc[torch]``), numerically equal to ``rtc.jax``."""

from rtc.torch.policy import TorchVelocityPolicy
from rtc.torch.sampling import (
    VelocityFn,
    guided_velocity,
    reversed_time,
    sample_bid,
    sample_flow,
    sample_inpaint,
    sample_rtc,
    sample_training_time,
)

__all__ = [
    "TorchVelocityPolicy",
    "VelocityFn",
    "guided_velocity",
    "reversed_time",
    "sample_bid",
    "sample_flow",
    "sample_inpaint",
    "sample_rtc",
    "sample_training_time",
]
