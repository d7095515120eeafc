"""rtc: real-time chunking for action-chunking flow policies.

``rtc.prefix_weights`` and ``rtc.guidance_weight`` are the paper's two schedules (NumPy or JAX,
following their inputs). Backends and layers are imported on first use, so that a robot computer
importing ``rtc.runtime`` never imports JAX: ``rtc.jax`` (samplers), ``rtc.models`` (the flow
policy, A2C2's head, analytic velocity fields), ``rtc.methods`` (the method registry),
``rtc.runtime`` (the real-time controller), ``rtc.metrics``.
"""

from __future__ import annotations

import importlib
from typing import Any

from rtc.masks import SCHEDULES, guidance_weight, prefix_weights

__version__ = "0.1.0"
__all__ = ["SCHEDULES", "guidance_weight", "prefix_weights"]

_LAZY_SUBMODULES = {"jax", "models", "analytic", "methods", "testing", "runtime", "metrics", "demo", "cli"}


def __getattr__(name: str) -> Any:
    if name in _LAZY_SUBMODULES:
        return importlib.import_module(f"rtc.{name}")
    raise AttributeError(f"module 'rtc' has no attribute {name!r}")
