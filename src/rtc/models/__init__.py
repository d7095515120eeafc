"""The models: the paper's flow policy (``flow``), A2C2's correction head (``correction``) and
the analytic velocity fields (``analytic``).

The flow policy's names are re-exported here (``from rtc.models import FlowMixer`` is the public
path), imported on first use so that ``rtc.models.analytic`` does not load Flax.
"""

from __future__ import annotations

import importlib
from typing import Any

_FLOW = (
    "DIFFUSION_SPEC",
    "Conditioning",
    "FlowMixer",
    "MixerBlock",
    "MixerConfig",
    "ObsNorm",
    "as_velocity_fn",
    "bind",
    "dense",
    "diffusion_time",
    "policy_velocity",
    "time_embedding",
)
__all__ = list(_FLOW)


def __getattr__(name: str) -> Any:
    if name in _FLOW:
        return getattr(importlib.import_module("rtc.models.flow"), name)
    raise AttributeError(f"module 'rtc.models' has no attribute {name!r}")
