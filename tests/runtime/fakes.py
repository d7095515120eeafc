"""Test doubles for the runtime: deterministic chunks that say who made them."""

from __future__ import annotations

import threading
import time

import numpy as np


class CountingPolicy:
    """Chunk n (0-based call count) is ``n + 1 + 0.01 * index`` in every action dimension (never 0).

    Records every call's arguments; ``latency_s`` sleeps per call (``first_latency_s`` for call 0);
    ``fail_on`` raises on that call (or on each call in a collection of them); an observation with
    NaN is refused with ``ValueError``, as ``RemotePolicy`` refuses one against a server's spec.
    """

    def __init__(self, horizon=8, action_dim=2, latency_s=0.0, first_latency_s=None, fail_on=None, method=None):
        self.horizon, self.action_dim = horizon, action_dim
        self.latency_s, self.first_latency_s, self.fail_on = latency_s, first_latency_s, fail_on
        self.method = method
        self.calls = []
        self._lock = threading.Lock()

    def chunk(self, n):
        return np.full((self.horizon, self.action_dim), float(n + 1)) + 0.01 * np.arange(self.horizon)[:, None]

    def infer(self, obs, prev_chunk, inference_delay, execution_horizon):
        with self._lock:
            n = len(self.calls)
            self.calls.append(
                (obs, None if prev_chunk is None else prev_chunk.copy(), inference_delay, execution_horizon)
            )
        latency = self.first_latency_s if (n == 0 and self.first_latency_s is not None) else self.latency_s
        if latency:
            time.sleep(latency)
        if n in (self.fail_on if isinstance(self.fail_on, (set, range, list, tuple)) else {self.fail_on}):
            raise ZeroDivisionError("injected failure in infer")
        if np.any(np.isnan(np.asarray(obs, dtype=float))):
            raise ValueError("state contains NaN or inf")
        return self.chunk(n)
