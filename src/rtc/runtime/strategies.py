"""Execution strategies: how chunks become executed actions (the paper's methods, section 5.2).

Each strategy answers three questions for the clock-agnostic ``ExecutionState``:
when may the next inference start, does the policy see the previous chunk, and which action runs
at a step given the chunks that have arrived. A strategy is built from the method's entry in
``rtc.methods`` (its ``execution``, ``dense`` and ``uses_prev_chunk``); the controller never
branches on the method.

- ``switch`` (naive and every guided method): asynchronous, execute the newest arrived chunk.
- ``synchronous``: the same, but ``get_action`` *pauses* until the next chunk exists.
- ``switch`` with ``corrected`` (``a2c2``, ``rtc_a2c2``): the same chunks, each executed action
  adjusted by a correction head from the latest observation (``ExecutionState``'s ``corrector``).
- ``switch`` with ``forecasts`` (``vlash``): the same, the observation an inference starts from
  rolled forward over the committed prefix first (``ExecutionState``'s ``forecaster``).
- ``ensemble`` (``te_sparse`` / ``te_dense``): temporal ensembling (ACT, Zhao et al. 2023): every
  arrived chunk that covers a step votes for it with weight ``exp(-decay * k)``, k = 0 for the
  oldest; sparse infers every s steps like RTC, dense as often as it can.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from rtc.methods import ENSEMBLE_DECAY, get_method
from rtc.timeline import ensemble_weights, executed_action, min_interval


@dataclasses.dataclass
class Chunk:
    """An action chunk placed on the control timeline."""

    chunk_id: int
    start_step: int  # control step of index 0 (the step whose observation conditioned it)
    actions: np.ndarray  # [horizon, action_dim]
    inference_delay: int = 0  # the d it was generated under (a correction head reads it)

    def covers(self, step: int) -> bool:
        return 0 <= step - self.start_step < len(self.actions)

    def at(self, step: int) -> np.ndarray:
        return self.actions[step - self.start_step]


def te_weights(num_chunks: int, decay: float) -> np.ndarray:
    """Normalised ensembling weights of ``num_chunks`` live chunks, oldest first
    (``rtc.timeline.ensemble_weights``, which the engine reads too)."""
    return ensemble_weights(np.arange(num_chunks), decay=decay)


def _executed(
    chunks: Sequence[Chunk], step: int, ensemble: bool, decay: float = ENSEMBLE_DECAY
) -> tuple[np.ndarray, Chunk] | None:
    """``rtc.timeline.executed_action`` over the arrived chunks (oldest first); ``None`` when none
    covers ``step`` (an underrun)."""
    live = np.array([c.covers(step) for c in chunks])
    if not live.any():
        return None
    h = len(chunks[0].actions)
    plans = np.stack([c.actions[min(max(step - c.start_step, 0), h - 1)] for c in chunks])  # [K, A]
    starts = np.array([c.start_step for c in chunks])
    action, newest = executed_action(plans, live, starts, ensemble, decay)
    return action.astype(plans.dtype), chunks[int(newest)]


class Strategy(Protocol):
    name: str
    uses_prev_chunk: bool  # the policy is handed the rest of the current chunk
    blocking: bool  # get_action waits while inference runs (synchronous only)
    policy_method: str | None  # the VelocityPolicy method it needs, None if any works
    ensembles: bool  # several arrived chunks stay alive and vote
    corrected: bool  # a correction head adjusts every executed action (A2C2)
    forecasts: bool  # the observation is rolled forward over the committed prefix (VLASH)

    def ready(self, steps_since_start: int, min_execution_horizon: int) -> bool: ...

    def action(self, chunks: Sequence[Chunk], step: int) -> tuple[np.ndarray, Chunk] | None: ...


@dataclasses.dataclass(frozen=True)
class Switch:
    """Execute the newest chunk that has arrived; guided variants hand the policy the previous one."""

    name: str
    uses_prev_chunk: bool
    policy_method: str | None
    blocking: bool = False
    ensembles: bool = False
    corrected: bool = False
    forecasts: bool = False

    def ready(self, steps_since_start: int, min_execution_horizon: int) -> bool:
        return steps_since_start >= min_interval(False, min_execution_horizon)

    def action(self, chunks: Sequence[Chunk], step: int) -> tuple[np.ndarray, Chunk] | None:
        return _executed(chunks, step, ensemble=False)


@dataclasses.dataclass(frozen=True)
class TemporalEnsemble:
    """Average every arrived chunk that covers the step, ACT weights (oldest first)."""

    name: str
    dense: bool
    decay: float = ENSEMBLE_DECAY
    uses_prev_chunk: bool = False
    policy_method: str | None = None
    blocking: bool = False
    ensembles: bool = True
    corrected: bool = False
    forecasts: bool = False

    def ready(self, steps_since_start: int, min_execution_horizon: int) -> bool:
        return steps_since_start >= min_interval(self.dense, min_execution_horizon)

    def action(self, chunks: Sequence[Chunk], step: int) -> tuple[np.ndarray, Chunk] | None:
        return _executed(chunks, step, ensemble=True, decay=self.decay)


def make_strategy(method: str, ensemble_decay: float = ENSEMBLE_DECAY) -> Strategy:
    """The strategy for ``method`` (one of ``rtc.methods.METHODS``)."""
    spec = get_method(method)
    if spec.execution == "ensemble":
        return TemporalEnsemble(spec.name, dense=spec.dense, decay=ensemble_decay)
    policy_method = spec.policy_method if spec.uses_prev_chunk else None  # a corrected method's: its base's
    return Switch(
        spec.name,
        spec.uses_prev_chunk,
        policy_method,
        blocking=spec.execution == "synchronous",
        corrected=spec.corrected,
        forecasts=spec.forecasts,
    )
