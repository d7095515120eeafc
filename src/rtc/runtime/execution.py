"""The clock-agnostic core of Algorithm 1: which action runs at each control step, when the next
inference starts and with what (observation, rest of the current chunk, d, s).

Both clocks drive this one object, so the simulated benchmark protocol and the threaded robot
runtime cannot drift apart:

- the *simulated* clock calls ``begin`` and, exactly d steps later, ``finish``;
- the *wall* clock calls ``next_action`` from the robot's thread and ``begin``/``finish`` from the
  inference thread, under one lock.

Steps are counted from the first action (step 0). A chunk's index 0 belongs to the step at which
its inference started (its observation's step), so swapping in a chunk that arrives after
``observed_delay`` steps skips exactly the actions that ran meanwhile.

Choices where Algorithm 1 is silent (and the inputs can violate ``d <= s <= H - d``):

- the predicted delay is clamped to ``min(estimate, H // 2, H - s_exec)`` (cannot freeze more
  than half the chunk, nor more than what is left of the current one); ``s_exec`` is the index
  reached in the current chunk when inference starts;
- the policy is handed ``s = min(max(s_exec, d, 1), H - d)``: its last ``s`` actions are free,
  so the overlap never extends past what is left of the current chunk;
- on an underrun (the executing chunk has run out) the last action is held and counted (or the
  user's ``fallback``: a safe action, or a function of the observation); if a newer chunk has
  meanwhile landed already used up (latency > H dt), its last action is held;
- an inference that failed (``abandon``) swaps nothing in; the next may start at the next step;
- a correction or a fallback function that raises or returns a non-finite action (a NaN frame)
  executes the uncorrected action (the last action), counted in ``step_faults``; a forecast
  (VLASH) runs with the policy (``policy_obs``), so its failure is a failed inference;
- the rest of the current chunk is right-padded to ``[H, action_dim]`` by repeating its last
  action (those entries are outside the overlap: a policy must ignore them).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from rtc.runtime.delay import DelayEstimator
from rtc.runtime.forecast import Forecaster
from rtc.runtime.strategies import Chunk, Strategy

log = logging.getLogger("rtc.runtime")


@dataclasses.dataclass(frozen=True)
class InferenceRequest:
    chunk_id: int
    start_step: int  # the step whose observation conditions the chunk
    obs: Any  # as observed at start_step (``ExecutionState.policy_obs`` gives what the policy sees)
    prev_chunk: np.ndarray | None  # [H, A]: rest of the current chunk (padded); None if unused
    inference_delay: int  # d handed to the policy
    execution_horizon: int  # s handed to the policy
    predicted_delay: int  # the estimator's raw prediction
    warmup: bool  # the first inference: no previous chunk, not recorded as a delay
    committed: np.ndarray | None = None  # [d, A]: what a forecasting strategy rolls obs forward over


@dataclasses.dataclass(frozen=True)
class InferenceRecord:
    chunk_id: int
    start_step: int
    end_step: int  # the step at which it was swapped in
    predicted_delay: int
    inference_delay: int
    execution_horizon: int
    observed_delay: int  # actions that ran from older chunks while it was computed
    latency_s: float
    warmup: bool


@dataclasses.dataclass(frozen=True)
class StepRecord:
    step: int
    time: float
    action: np.ndarray  # [A]
    chunk_id: int  # the (newest) chunk the action came from
    index: int  # index into that chunk (>= H on an underrun)
    inference_delay: int  # d in force (of the chunk being executed)
    execution_horizon: int  # s in force
    underrun: bool  # the chunk had run out: the last action was held
    boundary_jump: float  # at the first step of a new chunk: ||action - old chunk's plan||; else NaN


# (latest obs, base action [A], position in its chunk, the chunk's d) -> the executed action [A]
Corrector = Callable[[Any, np.ndarray, int, int], np.ndarray]
# what an underrun executes: a fixed safe action [A], or one computed from the latest observation
Fallback = np.ndarray | Callable[[Any], np.ndarray]


class ExecutionState:
    """Chunks on a timeline, a strategy, and a delay estimator. Not thread-safe by itself."""

    def __init__(
        self,
        horizon: int,
        action_dim: int,
        strategy: Strategy,
        min_execution_horizon: int,
        estimator: DelayEstimator,
        history: int | None = None,
        corrector: Corrector | None = None,
        fallback: Fallback | None = None,
        forecaster: Forecaster | None = None,
    ) -> None:
        """``history``: keep only the last this many step and inference records (``None``: all,
        as the simulated clock needs); ``step`` and ``inference_count`` count every one.
        ``corrector``: what a corrected strategy (A2C2) applies to every executed action
        (``rtc.models.correction.corrector`` of a trained head); required by those, refused by others.
        ``fallback``: what an underrun executes instead of holding the last action.
        ``forecaster``: what a forecasting strategy (VLASH) rolls the observation forward with
        over the committed prefix (``rtc.runtime.forecast``); required by those, refused by others."""
        if strategy.corrected and corrector is None:
            raise ValueError(
                f"method {strategy.name!r} needs a corrector (rtc.models.correction.corrector of a trained head)"
            )
        if corrector is not None and not strategy.corrected:
            raise ValueError(f"method {strategy.name!r} executes its chunks as they are: it takes no corrector")
        if strategy.forecasts and forecaster is None:
            raise ValueError(
                f"method {strategy.name!r} needs a forecaster (rtc.runtime.forecast: the robot's state over the delay)"
            )
        if forecaster is not None and not strategy.forecasts:
            raise ValueError(f"method {strategy.name!r} conditions on the observation as seen: it takes no forecaster")
        if history is not None and history < 1:
            raise ValueError(f"history must be >= 1 (or None for unbounded), got {history}")
        if horizon < 2:
            raise ValueError(f"horizon must be >= 2, got {horizon}")
        if not 1 <= min_execution_horizon <= horizon:
            raise ValueError(
                f"min_execution_horizon must satisfy 1 <= s_min <= H = {horizon}, got {min_execution_horizon}"
            )
        self.horizon = horizon
        self.action_dim = action_dim
        self.strategy = strategy
        self.min_execution_horizon = min_execution_horizon
        self.estimator = estimator
        self.corrector = corrector
        self.forecaster = forecaster
        if fallback is not None and not callable(fallback):
            fallback = np.asarray(fallback, dtype=float)
            if fallback.shape != (action_dim,) or not np.all(np.isfinite(fallback)):
                raise ValueError(f"fallback must be a finite action of shape ({action_dim},), got {fallback}")
        self.fallback = fallback
        self._retry = False  # the last inference failed: the next may start at once
        self.step = 0
        self.chunks: list[Chunk] = []
        self.in_flight: InferenceRequest | None = None
        self.underruns = 0
        self.step_faults = 0  # steps whose correction or fallback failed (``_guarded``)
        self.last_step_fault: Exception | None = None
        self._step_fault_run = 0
        self.inferences: collections.deque[InferenceRecord] = collections.deque(maxlen=history)
        self.steps: collections.deque[StepRecord] = collections.deque(maxlen=history)
        self.inference_count = 0
        self._last_start = 0
        self._next_id = 0
        self._last_action: np.ndarray | None = None
        self._last_chunk: Chunk | None = None
        self._in_force = (0, horizon)

    @property
    def has_chunk(self) -> bool:
        return bool(self.chunks)

    def ready_to_start(self) -> bool:
        if self.in_flight is not None:
            return False
        if not self.chunks or self._retry:
            return True
        return self.strategy.ready(self.step - self._last_start, self.min_execution_horizon)

    def paused(self) -> bool:
        """A blocking (synchronous) strategy emits nothing while inference runs; nor does any before the first chunk."""
        return not self.chunks or (self.strategy.blocking and self.in_flight is not None)

    def begin(self, obs: Any) -> InferenceRequest:
        if self.in_flight is not None:
            raise RuntimeError("an inference is already in flight")
        h = self.horizon
        warmup = not self.chunks
        predicted = self.estimator.estimate()
        current = self.chunks[-1] if self.chunks else None
        s_exec = h if current is None else min(max(self.step - current.start_step, 0), h)
        remaining = h - s_exec
        d = min(predicted, h // 2, remaining)
        s = min(max(s_exec, d, 1), h - d)
        prev = None
        if self.strategy.uses_prev_chunk and current is not None and remaining > 0:
            rest = current.actions[s_exec:]
            prev = np.concatenate([rest, np.repeat(rest[-1:], s_exec, axis=0)], axis=0)
        committed = prev[:d] if self.forecaster is not None and prev is not None else None
        req = InferenceRequest(self._next_id, self.step, obs, prev, d, s, predicted, warmup, committed)
        self._next_id += 1
        self._last_start = self.step
        self.in_flight = req
        self._retry = False
        return req

    def policy_obs(self, req: InferenceRequest) -> Any:
        """The observation the policy is called with: as observed, or (VLASH) what the robot will
        be when the chunk starts. Whoever runs the policy calls it, so the forecast runs in the
        inference thread with the model (never in ``get_action``) and a forecast that raises, or
        comes back with NaN or inf, is one failed inference like a failed model call."""
        if req.committed is None:
            return req.obs
        obs = self.forecaster(req.obs, req.committed)
        values = np.asarray(obs)
        if values.dtype.kind in "fc" and not np.all(np.isfinite(values)):
            raise ValueError("the forecaster returned an observation with NaN or inf")
        return obs

    def abandon(self, req: InferenceRequest) -> None:
        """The inference for ``req`` failed: nothing is swapped in, the delay is not recorded, and
        the next inference may start at once (from whatever is left of the current chunk)."""
        if self.in_flight is None or req.chunk_id != self.in_flight.chunk_id:
            raise RuntimeError("abandon() called for a request that is not in flight")
        self.in_flight = None
        self._retry = True

    @property
    def last_swap_step(self) -> int | None:
        """The step at which the newest chunk was swapped in (``None`` before the first)."""
        return self.inferences[-1].end_step if self.inferences else None

    def finish(self, req: InferenceRequest, actions: Any, latency_s: float = 0.0) -> InferenceRecord:
        """Swap in (or, for ensembles, add) the chunk computed for ``req``."""
        if self.in_flight is None or req.chunk_id != self.in_flight.chunk_id:
            raise RuntimeError("finish() called for a request that is not in flight")
        actions = np.asarray(actions)
        expected = (self.horizon, self.action_dim)
        if actions.shape != expected:
            raise ValueError(
                f"policy.infer must return a chunk of shape {expected} [horizon, action_dim], got {actions.shape}"
            )
        if not np.all(np.isfinite(actions)):
            raise ValueError("policy.infer returned a chunk with NaN or inf actions")
        observed = self.step - req.start_step
        if not req.warmup:
            self.estimator.record(observed)
        self.chunks.append(Chunk(req.chunk_id, req.start_step, actions, req.inference_delay))
        if self.strategy.ensembles:
            self.chunks = [c for c in self.chunks if c.start_step + self.horizon > self.step]
        else:
            self.chunks = self.chunks[-1:]
        self.in_flight = None
        self._in_force = (req.inference_delay, req.execution_horizon)
        record = InferenceRecord(
            req.chunk_id,
            req.start_step,
            self.step,
            req.predicted_delay,
            req.inference_delay,
            req.execution_horizon,
            observed,
            latency_s,
            req.warmup,
        )
        self.inferences.append(record)
        self.inference_count += 1
        return record

    def _guarded(self, name: str, fn: Callable[..., Any], default: np.ndarray, *args: Any) -> np.ndarray:
        """``fn(*args)``, the action a user's function computes on the robot's thread from the latest
        observation (a correction, a fallback); ``default`` if it raises or returns anything but a
        finite ``[action_dim]`` action. One bad frame (a NaN observation) then costs that step's
        correction, never a NaN command or an exception in the robot's loop: counted in
        ``step_faults`` and logged (the first of a run of them, then at 2, 4, 8, ...)."""
        try:
            out = np.asarray(fn(*args))  # its own dtype, as the action it replaces had
            if out.shape == (self.action_dim,) and np.all(np.isfinite(out)):
                self._step_fault_run = 0
                return out
            fault: Exception = ValueError(
                f"{name} must return a finite action of shape ({self.action_dim},), got {out!r:.80}"
            )
        except Exception as exc:  # any failure of the user's function is one step's fault
            fault = exc
        self.step_faults += 1
        self.last_step_fault = fault
        self._step_fault_run += 1
        n = self._step_fault_run
        if n & (n - 1) == 0:
            instead = "the uncorrected action" if name == "corrector" else "the last action"
            log.warning("%s failed at step %d (%d in a row), executing %s: %r", name, self.step, n, instead, fault)
        return default

    def next_action(self, time: float = math.nan, obs: Any = None) -> StepRecord:
        """The action for the current step; advances the step. Holds the last action on an underrun.
        ``obs``: the latest observation, which a corrected strategy's corrector reads (required then)."""
        if not self.chunks:
            raise RuntimeError("no chunk yet: the first inference has not finished")
        picked = self.strategy.action(self.chunks, self.step)
        underrun = picked is None
        if picked is None:
            # Hold the last action; if a newer chunk has landed already used up (latency > H dt),
            # hold *its* last action instead: the freshest plan we have.
            self.underruns += 1
            chunk = self.chunks[-1]
            fresh = self._last_chunk is None or chunk.chunk_id != self._last_chunk.chunk_id
            action = chunk.actions[-1] if fresh or self._last_action is None else self._last_action
            if callable(self.fallback):
                action = self._guarded("fallback", self.fallback, action, obs)
            elif self.fallback is not None:
                action = self.fallback
        else:
            action, chunk = picked
            if self.corrector is not None:
                if obs is None:
                    raise ValueError(
                        f"method {self.strategy.name!r} corrects every action from the latest obs: pass obs"
                    )
                position = self.step - chunk.start_step
                action = self._guarded(
                    "corrector", self.corrector, action, obs, action, position, chunk.inference_delay
                )
        action = np.array(action, copy=True)
        jump = math.nan
        if self._last_chunk is not None and chunk.chunk_id != self._last_chunk.chunk_id:
            old = self._last_chunk
            plan = old.at(self.step) if old.covers(self.step) else old.actions[-1]
            jump = float(np.linalg.norm(action - plan))
        d, s = self._in_force
        rec = StepRecord(self.step, time, action, chunk.chunk_id, self.step - chunk.start_step, d, s, underrun, jump)
        self.steps.append(rec)
        self._last_action, self._last_chunk = action, chunk
        self.step += 1
        return rec
