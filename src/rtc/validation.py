"""Argument checks shared by every sampler, backend and the runtime.

Each check runs only on concrete values: inside ``jax.jit`` a traced delay cannot be inspected,
so it is the caller's job (the sweep builds only valid grids). Errors name the parameter and
the valid range, as the paper states it (``d <= s <= H - d``).
"""

from __future__ import annotations

import math
from typing import Any


def concrete_int(value: Any) -> int | None:
    """The value as an ``int`` if it is concrete, ``None`` if it is a tracer."""
    try:
        return int(value)
    except Exception:  # jax raises ConcretizationTypeError / TracerIntegerConversionError
        return None


def concrete_float(value: Any) -> float | None:
    try:
        return float(value)
    except Exception:
        return None


def check_chunk_args(inference_delay: Any, execution_horizon: Any, horizon: int) -> None:
    """``0 <= d``, ``max(1, d) <= s <= H - d`` (paper section 4.7), for whichever are concrete."""
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    d = concrete_int(inference_delay)
    s = concrete_int(execution_horizon)
    if d is not None and not 0 <= d <= horizon // 2:
        raise ValueError(
            f"inference_delay must satisfy 0 <= d <= horizon // 2 = {horizon // 2} "
            f"(real-time operation needs d <= s <= H - d), got d={d}"
        )
    if s is not None and not 1 <= s <= horizon:
        raise ValueError(f"execution_horizon must satisfy 1 <= s <= horizon = {horizon}, got s={s}")
    if d is not None and s is not None and not max(1, d) <= s <= horizon - d:
        raise ValueError(
            "execution_horizon must satisfy max(1, d) <= s <= H - d "
            f"= [{max(1, d)}, {horizon - d}] for inference_delay d={d}, horizon H={horizon}; got s={s}"
        )


def check_num_steps(num_steps: Any) -> None:
    n = concrete_int(num_steps)
    if n is not None and n < 1:
        raise ValueError(f"num_steps must be >= 1, got {n}")


def check_guidance_weight(max_guidance_weight: Any) -> None:
    beta = concrete_float(max_guidance_weight)
    if beta is not None and not (beta >= 0 and math.isfinite(beta)):
        raise ValueError(f"max_guidance_weight (beta) must be finite and >= 0, got {beta}")


def check_shape(name: str, shape: tuple[int, ...], expected: tuple[int, ...]) -> None:
    if tuple(shape) != tuple(expected):
        raise ValueError(f"{name} must have shape {tuple(expected)}, got {tuple(shape)}")


def check_chunk_ndim(name: str, shape: tuple[int, ...], ndim: int = 3) -> None:
    if len(shape) != ndim:
        layout = "[batch, horizon, action_dim]" if ndim == 3 else "[num_samples, batch, horizon, action_dim]"
        raise ValueError(f"{name} must be {ndim}-D {layout}, got shape {tuple(shape)}")
