"""Smoothness metrics of executed action sequences (paper Fig. 1 bottom, Fig. 7 right).

Finite differences of the executed actions ``[..., T, action_dim]`` (leading batch axes allowed):
velocity, acceleration and jerk, each summarised per sequence by the max and the RMS of its L2
norm over action dimensions. Written against an array namespace so the JAX benchmark engine uses
the same definitions as the NumPy runtime.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from rtc.masks import array_namespace

DERIVATIVES = ("vel", "acc", "jerk")


def smoothness(actions: Any, dt: float = 1.0, *, xp: Any = None) -> dict[str, Any]:
    """``{vel,acc,jerk}_{max,rms}`` of ``actions [..., T, A]``; differences divided by ``dt^k``.

    A sequence too short for a derivative gives 0 for it (nothing moved that we could see).
    """
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    xp = xp or array_namespace(actions)
    out: dict[str, Any] = {}
    diff = actions
    for order, name in enumerate(DERIVATIVES, start=1):
        diff = diff[..., 1:, :] - diff[..., :-1, :]
        if diff.shape[-2] == 0:
            zero = xp.zeros(actions.shape[:-2])
            out[f"{name}_max"], out[f"{name}_rms"] = zero, zero
            continue
        norm = xp.sqrt(xp.sum(diff**2, axis=-1)) / dt**order
        out[f"{name}_max"] = xp.max(norm, axis=-1)
        out[f"{name}_rms"] = xp.sqrt(xp.mean(norm**2, axis=-1))
    return out


def episode_metrics(steps: Sequence[Any], dt: float = 1.0, pauses: int = 0) -> dict[str, float]:
    """Per-episode summary of a runtime step log (``rtc.runtime.StepRecord`` list).

    Adds the chunk-boundary jump (max and mean of ``||executed - old chunk's plan||`` at the first
    step of each new chunk), the underrun count and the number of paused control periods.
    """
    if not steps:
        raise ValueError("steps is empty: nothing was executed")
    actions = np.stack([s.action for s in steps]).astype(np.float64)
    out = {k: float(v) for k, v in smoothness(actions, dt).items()}
    jumps = [s.boundary_jump for s in steps if not math.isnan(s.boundary_jump)]
    out["jump_max"] = max(jumps) if jumps else 0.0
    out["jump_mean"] = float(np.mean(jumps)) if jumps else 0.0
    out["switches"] = float(len(jumps))
    out["underruns"] = float(sum(s.underrun for s in steps))
    out["pauses"] = float(pauses)
    return out
