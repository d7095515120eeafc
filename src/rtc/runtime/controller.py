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
- An exception in the inference thread ends it; every later ``get_action`` raises a fresh
  ``InferenceFailed`` chained to it (``__cause__`` is the original with its own traceback), so
  the traceback does not grow with each call as a re-raised object's would. ``close()`` waits at most
  ``close_timeout_s`` for the thread (it is a daemon: a model stuck in a kernel cannot hang exit).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rtc.methods import ENSEMBLE_DECAY
from rtc.runtime.delay import DelayEstimator
from rtc.runtime.execution import Corrector, ExecutionState, InferenceRecord, InferenceRequest, StepRecord
from rtc.runtime.policy import BuiltForMethod, Policy
from rtc.runtime.strategies import make_strategy


class InferenceFailed(RuntimeError):
    """The policy raised in the inference thread; ``__cause__`` is what it raised."""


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
            (``rtc.correction.corrector(head)``); it runs in ``get_action``, on the robot's side
            of any server, since it reads every step's observation.
        history: how many of the latest step and inference records ``steps`` and
            ``inferences`` keep (default 10,000: the last 200 s at 50 Hz), so that
            memory stays flat for hours; ``step_count``, ``inference_count`` and ``underruns``
            count everything.
    """

    def __init__(
        self,
        policy: Policy,
        method: str = "rtc",
        dt: float = 0.02,
        min_execution_horizon: int | None = None,
        delay_buffer_size: int = 10,
        delay_statistic: str | float = "max",
        initial_delay: int = 0,
        ensemble_decay: float = ENSEMBLE_DECAY,
        close_timeout_s: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
        history: int = 10_000,
        corrector: Corrector | None = None,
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
        )
        self._clock = clock
        self._cond = threading.Condition()
        self._pending: InferenceRequest | None = None
        self._error: BaseException | None = None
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
            self._finish(req, *self._run_policy(req))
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
            if self._state.ready_to_start():
                self._pending = self._state.begin(obs)
                self._cond.notify_all()
            if self._state.paused():
                if not block:
                    return None
                self.waits += 1
                self._cond.wait_for(lambda: not self._state.paused() or self._error is not None or self._closing)
                self._check_alive()
            return self._state.next_action(self._clock() - self._t0, obs).action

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
        chunk = self.policy.infer(req.obs, req.prev_chunk, req.inference_delay, req.execution_horizon)
        return np.asarray(chunk), self._clock() - t0

    def _finish(self, req: InferenceRequest, chunk: np.ndarray, latency: float) -> None:
        with self._cond:
            self._state.finish(req, chunk, latency)
            self._cond.notify_all()

    def _loop(self) -> None:
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(lambda: self._closing or self._pending is not None)
                    if self._closing:
                        return
                    req, self._pending = self._pending, None
                self._finish(req, *self._run_policy(req))
        except BaseException as exc:  # surfaced from get_action, never lost
            with self._cond:
                self._error = exc
                self._cond.notify_all()
