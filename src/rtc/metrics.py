"""Smoothness metrics of executed action sequences (paper Fig. 1 bottom, Fig. 7 right).

Finite differences of the executed actions ``[..., T, action_dim]`` (leading batch axes allowed):
velocity, acceleration and jerk, each summarised per sequence by the max and the RMS of its L2
norm over action dimensions. Two forms of one definition, both written against an array
namespace: ``smoothness`` over a whole sequence (the runtime's step logs), and the online
``Smoothness`` accumulator, one action at a time (the JAX benchmark engine's scan, which never
holds the sequence); a test runs both on the same sequences.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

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


class Smoothness(NamedTuple):
    """Running velocity / acceleration / jerk statistics of a batch of action sequences, fed one
    step at a time; every field ``[batch, 3]`` (vel, acc, jerk) except ``hist``."""

    hist: Any  # [batch, 3, action_dim]: the last three actions, newest first
    peak: Any  # max of the norm
    sq: Any  # sum of the squared norm
    count: Any  # steps counted

    @staticmethod
    def init(batch: int, action_dim: int, xp: Any = np) -> Smoothness:
        zeros = xp.zeros((batch, 3))
        return Smoothness(xp.zeros((batch, 3, action_dim)), zeros, zeros, zeros)

    def update(self, action: Any, t: Any, counted: Any, xp: Any = None) -> Smoothness:
        """Step ``t`` (0-based) executed ``action`` ``[batch, A]``; ``counted`` ``[batch]``: the
        rollouts whose statistics this step enters (running ones). A derivative of order k is
        defined from step k on."""
        xp = xp or array_namespace(action)
        h = xp.concatenate([action[:, None], self.hist[:, :2]], axis=1)  # a_t, a_{t-1}, a_{t-2}
        a3 = self.hist[:, 2]  # a_{t-3}
        diffs = xp.stack(
            [h[:, 0] - h[:, 1], h[:, 0] - 2 * h[:, 1] + h[:, 2], action - 3 * h[:, 1] + 3 * h[:, 2] - a3], axis=1
        )
        norms = xp.linalg.norm(diffs, axis=-1)  # [batch, 3]
        valid = counted[:, None] & (t >= xp.arange(1, 4))[None]
        return Smoothness(
            h,
            xp.where(valid, xp.maximum(self.peak, norms), self.peak),
            self.sq + valid * norms**2,
            self.count + valid,
        )

    def result(self, xp: Any = None) -> dict[str, Any]:
        """``{vel,acc,jerk}_{max,rms}``, ``[batch]`` each (0 where a derivative never existed)."""
        xp = xp or array_namespace(self.sq)
        rms = xp.sqrt(self.sq / xp.maximum(self.count, 1))
        out = {}
        for k, name in enumerate(DERIVATIVES):
            out[f"{name}_max"], out[f"{name}_rms"] = self.peak[:, k], rms[:, k]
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
