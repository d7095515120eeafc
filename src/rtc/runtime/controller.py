"""The wall-clock real-time controller (paper Algorithm 1): ``get_action`` never waits for inference.

The robot loop calls ``get_action(obs)`` every ``dt``. A background thread runs the policy; under
one lock the two share an ``ExecutionState`` (the same core as the simulated clock). Choices:

- An inference *starts inside* ``get_action`` (a snapshot: observation, rest of the current chunk,
  predicted d, s; no model work), so every chunk is conditioned on the observation of the step its
  index 0 belongs to, exactly as in the simulated protocol. When a chunk arrives after ``s_min``
  steps have already passed, the next inference therefore starts at the next control tick (at
  most ``dt`` later).
- The observed delay is the number of ``get_action`` calls between start and swap. The first
  (warm-up / compilation) inference is never recorded into the delay buffer.
- ``start(obs)`` runs the warm-up inference in the caller's thread; without an observation the
  first ``get_action`` waits for it (the only wait outside ``synchronous``, which by definition
  pauses after every s actions).
- A failed inference is a *fault*, not the end: an exception from the policy (a server outage,
  an observation it refuses, a timeout, a VLASH forecast that fails) or a chunk of the wrong
  shape or with NaN is logged, counted in ``health``, and nothing is swapped in; the robot keeps
  executing what is left of the current chunk, then holds its last action (or executes
  ``fallback``), and the next inference starts at the next ``get_action`` after a short backoff
  (doubling from 50 ms to 1 s while the faults go on), so fresh chunks resume as soon as the policy answers again. Only an
  exception of a type in ``fatal_errors`` (or one that is not an ``Exception``, such as
  ``KeyboardInterrupt``) ends the thread; then every later ``get_action`` raises a fresh
  ``InferenceFailed`` chained to it (``__cause__`` is the original with its own traceback), so
  the traceback does not grow with each call as a re-raised object's would. What runs on the
  robot's thread from each step's observation (A2C2's correction, a fallback function) cannot
  fail a step either: the uncorrected action (the last action) runs instead, counted in
  ``health.step_faults`` (``ExecutionState``).
- ``close()`` waits at most ``close_timeout_s`` for the thread (it is a daemon: a model stuck in
  a kernel cannot hang exit).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

from rtc.methods import ENSEMBLE_DECAY
from rtc.runtime.delay import DELAY_BUFFER, DelayEstimator
from rtc.runtime.execution import Corrector, ExecutionState, Fallback, InferenceRecord, InferenceRequest, StepRecord
from rtc.runtime.forecast import Forecaster
from rtc.runtime.policy import BuiltForMethod, Policy
from rtc.runtime.strategies import make_strategy

log = logging.getLogger("rtc.runtime")

# after a failed inference, the next waits this long, doubling while the faults go on, up to the cap
RETRY_BACKOFF_S = 0.05
RETRY_BACKOFF_MAX_S = 1.0


class InferenceFailed(RuntimeError):
    """The policy raised a fatal error in the inference thread; ``__cause__`` is what it raised."""


@dataclasses.dataclass(frozen=True)
class ControllerHealth:
    """Where a controller stands, for a robot's status display or a metrics exporter."""

    status: Literal["starting", "ok", "degraded", "failed", "closed"]  # degraded: the latest inference failed
    faults: int  # failed inferences since start
    consecutive_faults: int  # failed inferences since the last chunk swapped in
    last_fault: str | None  # repr of the latest fault
    steps_since_fresh_chunk: int | None  # control steps since the latest chunk was swapped in
    underruns: int  # steps that held (or fell back) because the chunk had run out
    step_faults: int  # steps whose correction (A2C2) or fallback function failed: the uncorrected action ran


class RealTimeController:
    """Non-blocking action source for a robot loop.

    Args:
        policy: any ``rtc.runtime.Policy``.
        method: one of ``rtc.runtime.METHODS``.
        dt: control period in seconds (used for timestamps and reports; the robot owns the loop).
        min_execution_horizon: s_min, actions executed between inference starts (default H // 2).
        delay_buffer_size: b, how many past delays the estimate looks at (paper: 10).
        delay_statistic: ``"max"`` (paper) or a quantile in (0, 1].
        initial_delay: the delay predicted before any non-warm-up inference was observed.
        ensemble_decay: temporal-ensembling weight decay (``te_*`` only).
        corrector: for a corrected method (``a2c2``, ``rtc_a2c2``), the per-step correction
            (``rtc.models.correction.corrector(head)``); it runs in ``get_action``, on the robot's side
            of any server, since it reads every step's observation.
        history: how many of the latest step and inference records ``steps`` and
            ``inferences`` keep (default 10,000: the last 200 s at 50 Hz), so that
            memory stays flat for hours; ``step_count``, ``inference_count`` and ``underruns``
            count everything.
        fallback: what a step executes when the chunk has run out (a fixed safe action
            ``[action_dim]``, or a function of the observation); default: hold the last action.
        forecaster: for a forecasting method (``vlash``), the robot's state rolled forward over
            the committed prefix (``rtc.runtime.forecast``); it runs in the inference thread,
            robot-side, before the policy is called, so a server sees only the forecast
            observation and a forecast that fails is one failed inference.
        fatal_errors: exception types that end the controller (every later ``get_action``
            raises ``InferenceFailed``); any other failure of an inference is a fault it
            recovers from.
    """

    def __init__(
        self,
        policy: Policy,
        method: str = "rtc",
        dt: float = 0.02,
        min_execution_horizon: int | None = None,
        delay_buffer_size: int = DELAY_BUFFER,
        delay_statistic: str | float = "max",
        initial_delay: int = 0,
        ensemble_decay: float = ENSEMBLE_DECAY,
        close_timeout_s: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
        history: int = 10_000,
        corrector: Corrector | None = None,
        fallback: Fallback | None = None,
        fatal_errors: tuple[type[BaseException], ...] = (),
        forecaster: Forecaster | None = None,
    ) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be > 0 seconds, got {dt}")
        strategy = make_strategy(method, ensemble_decay)
        policy_method = policy.method if isinstance(policy, BuiltForMethod) else None
        if strategy.policy_method is not None and policy_method not in (None, strategy.policy_method):
            raise ValueError(
                f"method {method!r} needs a policy built for {strategy.policy_method!r}, "
                f"but the policy's method is {policy_method!r}"
            )
        s_min = policy.horizon // 2 if min_execution_horizon is None else min_execution_horizon
        self.policy = policy
        self.method = method
        self.dt = dt
        self._state = ExecutionState(
            policy.horizon,
            policy.action_dim,
            strategy,
            s_min,
            DelayEstimator(delay_buffer_size, delay_statistic, initial_delay),
            history=history,
            corrector=corrector,
            fallback=fallback,
            forecaster=forecaster,
        )
        self._fatal_errors = tuple(fatal_errors)
        self._clock = clock
        self._cond = threading.Condition()
        self._pending: InferenceRequest | None = None
        self._error: BaseException | None = None
        self._faults = 0
        self._consecutive_faults = 0
        self._last_fault: BaseException | None = None
        self._retry_at = 0.0  # time.monotonic() before which no inference starts again after a fault
        self._closing = False
        self._thread: threading.Thread | None = None
        self._close_timeout_s = close_timeout_s
        self._t0 = clock()
        self.waits = 0  # get_action calls that had to wait (warm-up, synchronous pauses)

    # --- lifecycle -------------------------------------------------------------------------
    def start(self, obs: Any = None) -> RealTimeController:
        """Start the inference thread; with ``obs``, first run the warm-up inference here."""
        if self._thread is not None:
            raise RuntimeError("controller already started")
        if obs is not None:
            with self._cond:
                req = self._state.begin(obs)
            try:
                self._finish(req, *self._run_policy(req))
            except BaseException:  # the caller sees it; a later start() begins afresh
                with self._cond:
                    self._state.abandon(req)
                raise
        self._t0 = self._clock()
        self._thread = threading.Thread(target=self._loop, name="rtc-inference", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(self._close_timeout_s)

    def __enter__(self) -> RealTimeController:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the robot's side ------------------------------------------------------------------
    def get_action(self, obs: Any, block: bool = True) -> np.ndarray | None:
        """The action to apply now, ``[action_dim]``. Thread-safe; never waits for inference
        except for the warm-up and the pauses of ``synchronous``. With ``block=False`` those
        return ``None`` instead (no action consumed): a simulator that must not wait holds the
        previous action, as a robot holds position while the model thinks."""
        with self._cond:
            self._check_alive()
            waited = False
            while True:
                if self._state.ready_to_start() and time.monotonic() >= self._retry_at:
                    self._pending = self._state.begin(obs)
                    self._cond.notify_all()
                if not self._state.paused():
                    break
                if not block:
                    return None
                if not waited:
                    self.waits += 1
                    waited = True
                # woken by a chunk, a fault (then begin again here after the backoff) or close()
                retrying = self._retry_at and self._state.in_flight is None
                self._cond.wait(timeout=max(self._retry_at - time.monotonic(), 0.001) if retrying else None)
                self._check_alive()
            return self._state.next_action(self._clock() - self._t0, obs).action

    @property
    def health(self) -> ControllerHealth:
        """Faults, underruns and how fresh the executing chunk is."""
        with self._cond:
            last_swap = self._state.last_swap_step
            if self._error is not None:
                status = "failed"
            elif self._closing:
                status = "closed"
            elif self._consecutive_faults:
                status = "degraded"
            else:
                status = "ok" if last_swap is not None else "starting"
            return ControllerHealth(
                status,
                self._faults,
                self._consecutive_faults,
                None if self._last_fault is None else repr(self._last_fault),
                None if last_swap is None else self._state.step - last_swap,
                self._state.underruns,
                self._state.step_faults,
            )

    # --- records ---------------------------------------------------------------------------
    @property
    def steps(self) -> list[StepRecord]:
        with self._cond:
            return list(self._state.steps)

    @property
    def inferences(self) -> list[InferenceRecord]:
        with self._cond:
            return list(self._state.inferences)

    @property
    def step_count(self) -> int:
        """Every ``get_action`` that returned an action, also those no longer in ``steps``."""
        return self._state.step

    @property
    def inference_count(self) -> int:
        return self._state.inference_count

    @property
    def underruns(self) -> int:
        return self._state.underruns

    @property
    def delay_window(self) -> tuple[int, ...]:
        return self._state.estimator.window

    # --- the inference thread --------------------------------------------------------------
    def _check_alive(self) -> None:
        if self._error is not None:
            raise InferenceFailed(f"the inference thread failed: {self._error!r}") from self._error
        if self._closing:
            raise RuntimeError("controller is closed")
        if self._thread is None:
            raise RuntimeError("call start() (or use the controller as a context manager) before get_action")

    def _run_policy(self, req: InferenceRequest) -> tuple[np.ndarray, float]:
        t0 = self._clock()
        chunk = self.policy.infer(
            self._state.policy_obs(req), req.prev_chunk, req.inference_delay, req.execution_horizon
        )
        return np.asarray(chunk), self._clock() - t0

    def _finish(self, req: InferenceRequest, chunk: np.ndarray, latency: float) -> None:
        with self._cond:
            self._state.finish(req, chunk, latency)  # checks shape and finiteness before it changes anything
            if self._consecutive_faults:
                log.info("inference recovered after %d failed attempts", self._consecutive_faults)
            self._consecutive_faults, self._retry_at = 0, 0.0
            self._cond.notify_all()

    def _fault(self, req: InferenceRequest, exc: Exception) -> None:
        """A failed inference: counted, logged (the first of a run of them, then at 2, 4, 8, ...),
        and retried after the backoff."""
        with self._cond:
            self._state.abandon(req)
            self._faults += 1
            self._consecutive_faults += 1
            self._last_fault = exc
            n = self._consecutive_faults
            self._retry_at = time.monotonic() + min(RETRY_BACKOFF_S * 2 ** (n - 1), RETRY_BACKOFF_MAX_S)
            self._cond.notify_all()
        if n & (n - 1) == 0:
            log.warning("inference failed (%d in a row), executing what is left and retrying: %r", n, exc)

    def _loop(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._closing or self._pending is not None)
                if self._closing:
                    return
                req, self._pending = self._pending, None
            try:
                self._finish(req, *self._run_policy(req))
            except Exception as exc:
                if not isinstance(exc, self._fatal_errors):
                    self._fault(req, exc)
                    continue
                self._fail(req, exc)
                return
            except BaseException as exc:  # KeyboardInterrupt and the like end it, surfaced from get_action
                self._fail(req, exc)
                return

    def _fail(self, req: InferenceRequest, exc: BaseException) -> None:
        with self._cond:
            self._state.abandon(req)
            self._error = exc
            self._cond.notify_all()
