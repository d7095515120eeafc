"""The deterministic simulated clock: inference takes exactly d control steps (the paper's protocol).

Each tick is one control period. An inference that starts at step k is conditioned on the
observation of step k and arrives at tick k + d: steps k .. k+d-1 run the previous chunk, steps
k+d .. k+s-1 the new one (from its index d), and the next inference starts at step k + s. The first
chunk is computed before the episode starts (no delay), as in the paper's evaluation. A
synchronous strategy freezes the world for d ticks instead (a robot that stops and waits): those
ticks are counted as pauses, and no environment step happens during them.

This drives the same ``ExecutionState`` as the threaded controller.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from rtc.methods import ENSEMBLE_DECAY
from rtc.runtime.delay import DELAY_BUFFER, DelayEstimator
from rtc.runtime.execution import Corrector, ExecutionState, InferenceRecord, StepRecord
from rtc.runtime.forecast import Forecaster
from rtc.runtime.policy import Policy
from rtc.runtime.strategies import make_strategy


@dataclasses.dataclass(frozen=True)
class SimulatedRun:
    steps: list[StepRecord]
    inferences: list[InferenceRecord]
    actions: np.ndarray  # [num_steps, action_dim]
    ticks: int  # control periods elapsed, pauses included
    pause_ticks: int  # periods in which the world stood still (synchronous only)
    underruns: int


def simulate(
    policy: Policy,
    method: str,
    obs: Any,
    env_step: Callable[[np.ndarray], Any],
    num_steps: int,
    inference_delay: int | Callable[[int], int],
    min_execution_horizon: int,
    delay_buffer_size: int = DELAY_BUFFER,
    delay_statistic: str | float = "max",
    ensemble_decay: float = ENSEMBLE_DECAY,
    corrector: Corrector | None = None,
    forecaster: Forecaster | None = None,
) -> SimulatedRun:
    """Run ``num_steps`` actions of ``method`` against ``env_step(action) -> next_obs``.

    ``inference_delay``: steps each inference takes, fixed or ``start_step -> d``. The estimator
    starts at the first delay, so with a fixed d the prediction is always exactly d.
    ``corrector``: the correction a corrected method (A2C2) applies at every step;
    ``forecaster``: the roll-forward a forecasting method (VLASH) starts every inference from.
    """
    delay_of = inference_delay if callable(inference_delay) else (lambda _step: inference_delay)
    state = ExecutionState(
        policy.horizon,
        policy.action_dim,
        make_strategy(method, ensemble_decay),
        min_execution_horizon,
        DelayEstimator(delay_buffer_size, delay_statistic, initial_delay=int(delay_of(0))),
        corrector=corrector,
        forecaster=forecaster,
    )

    def infer(req: Any) -> np.ndarray:
        return policy.infer(state.policy_obs(req), req.prev_chunk, req.inference_delay, req.execution_horizon)

    warm = state.begin(obs)
    state.finish(warm, infer(warm))
    pending: tuple[Any, np.ndarray, int] | None = None  # (request, chunk, arrival tick)
    tick = pauses = 0
    while state.step < num_steps:
        if pending is not None and pending[2] <= tick:
            state.finish(pending[0], pending[1])
            pending = None
        if state.ready_to_start():
            req = state.begin(obs)
            delay = int(delay_of(state.step))
            if delay < 0:
                raise ValueError(f"inference_delay must be >= 0, got {delay} at step {state.step}")
            if delay == 0:
                state.finish(req, infer(req))
            else:
                pending = (req, infer(req), tick + delay)
        if state.paused():
            pauses += 1
        else:
            obs = env_step(state.next_action(float(tick), obs).action)
        tick += 1
    actions = np.stack([r.action for r in state.steps]) if state.steps else np.zeros((0, policy.action_dim))
    return SimulatedRun(list(state.steps), list(state.inferences), actions, tick, pauses, state.underruns)
