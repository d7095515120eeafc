"""Conservative inference-delay estimation from a window of observed delays (paper Algorithm 1, Q)."""

from __future__ import annotations

import collections
import math

DELAY_BUFFER = 10  # b, the past delays the estimate looks at (the paper's Algorithm 1)


class DelayEstimator:
    """Predicts the next inference delay d (in control steps) from the last ``buffer_size`` observations.

    ``statistic="max"`` is the paper's choice (conservative: freeze at least as much as will run);
    a float in (0, 1] is a quantile of the window, rounded up. Before any observation the estimate
    is ``initial_delay``. The caller decides what to record: the controller never records the first
    (warm-up / compilation) inference, whose latency says nothing about the steady state.
    """

    def __init__(self, buffer_size: int = DELAY_BUFFER, statistic: str | float = "max", initial_delay: int = 0) -> None:
        if buffer_size < 1:
            raise ValueError(f"delay_buffer_size must be >= 1, got {buffer_size}")
        if statistic != "max" and not (isinstance(statistic, float) and 0.0 < statistic <= 1.0):
            raise ValueError(f"delay_statistic must be 'max' or a quantile in (0, 1], got {statistic!r}")
        if initial_delay < 0:
            raise ValueError(f"initial_delay must be >= 0, got {initial_delay}")
        self.statistic = statistic
        self.initial_delay = initial_delay
        self._window: collections.deque[int] = collections.deque(maxlen=buffer_size)

    def record(self, observed_delay: int) -> None:
        if observed_delay < 0:
            raise ValueError(f"observed delay must be >= 0, got {observed_delay}")
        self._window.append(int(observed_delay))

    @property
    def window(self) -> tuple[int, ...]:
        return tuple(self._window)

    def estimate(self) -> int:
        if not self._window:
            return self.initial_delay
        if self.statistic == "max":
            return max(self._window)
        ordered = sorted(self._window)
        # The smallest observed value with at least a `statistic` fraction of the window <= it.
        rank = max(1, math.ceil(self.statistic * len(ordered)))
        return ordered[rank - 1]
