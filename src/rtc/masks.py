"""The two scalar schedules of guided inference: the prefix mask W (paper eq. 5) and the
guidance weight (paper eq. 2, clipped at beta).

Both are written once against an array namespace, so the JAX samplers (traced delays inside
``jit``), the NumPy runtime and the torch backend share one definition. The namespace is chosen
from the inputs: if any input is a ``jax.Array`` (tracers included) the result is a JAX array,
otherwise a NumPy array. Pass ``xp`` to force one.
"""

from __future__ import annotations

import math
import sys
from typing import Any, Literal

import numpy as np

from rtc.validation import check_chunk_args, check_guidance_weight

Schedule = Literal["exp", "linear", "hard", "ones"]
SCHEDULES: tuple[str, ...] = ("exp", "linear", "hard", "ones")


def array_namespace(*values: Any) -> Any:
    """``jax.numpy`` if any value is a JAX array or tracer, else ``numpy``.

    JAX is only looked up if it was already imported, so NumPy-only users (the runtime on a robot
    computer) never pay for importing it.
    """
    jax = sys.modules.get("jax")
    if jax is not None and any(isinstance(v, jax.Array) for v in values):
        return jax.numpy
    return np


def check_schedule(schedule: str) -> None:
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")


def prefix_weights(
    inference_delay: Any,
    execution_horizon: Any,
    horizon: int,
    schedule: Schedule = "exp",
    *,
    xp: Any = None,
) -> Any:
    """Per-action guidance weights W, shape ``[horizon]``.

    With d = ``inference_delay``, s = ``execution_horizon``, H = ``horizon`` (paper eq. 5):

    - ``"exp"``: 1 for i < d; ``c_i (e^{c_i} - 1) / (e - 1)`` for d <= i < H - s with
      ``c_i = (H - s - i) / (H - s - d + 1)``; 0 for i >= H - s.
    - ``"linear"``: as ``"exp"`` but ``c_i`` alone in the middle region.
    - ``"hard"``: 1 for i < d, else 0 (the paper's "hard masking": only the frozen prefix).
    - ``"ones"``: 1 for i < H - s, else 0 (the whole overlap, no decay).

    ``inference_delay`` and ``execution_horizon`` may be Python ints or (traced) integer scalars;
    concrete values are checked against ``max(1, d) <= s <= H - d``.
    """
    check_schedule(schedule)
    check_chunk_args(inference_delay, execution_horizon, horizon)
    if xp is None:
        xp = array_namespace(inference_delay, execution_horizon)
    i = xp.arange(horizon)
    d = inference_delay
    end = horizon - execution_horizon  # first index outside the overlap
    frozen = i < d
    overlap = i < end
    if schedule == "hard":
        w = xp.where(frozen, 1.0, 0.0)
    elif schedule == "ones":
        w = xp.where(overlap, 1.0, 0.0)
    else:
        # Denominator >= 1 whenever s <= H - d, so this never divides by zero on valid input.
        c = (end - i) / (end - d + 1)
        middle = c * xp.expm1(c) / (math.e - 1.0) if schedule == "exp" else c
        w = xp.where(frozen, 1.0, xp.where(overlap, middle, 0.0))
    return w.astype(xp.float32)


def guidance_weight(tau: Any, max_guidance_weight: float, *, xp: Any = None) -> Any:
    """``min(beta, (1 - tau) / (tau * r_tau^2))`` with ``r_tau^2 = (1-tau)^2 / (tau^2 + (1-tau)^2)``.

    Written in the algebraically equal form ``(tau^2 + (1-tau)^2) / (tau (1 - tau))`` so that it
    is finite everywhere: the unclipped weight diverges at tau = 0 (and tau = 1), where the
    result is exactly ``beta``. ``tau`` may be a scalar or an array (element-wise).
    """
    check_guidance_weight(max_guidance_weight)
    if xp is None:
        xp = array_namespace(tau)
    tau = xp.asarray(tau, dtype=xp.float32)
    den = tau * (1.0 - tau)
    num = tau**2 + (1.0 - tau) ** 2
    safe = den > 0
    unclipped = xp.where(safe, num / xp.where(safe, den, 1.0), xp.inf)
    return xp.minimum(unclipped, xp.asarray(max_guidance_weight, dtype=xp.float32))
