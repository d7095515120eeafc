"""What the runtime calls: the ``Policy`` protocol, an adapter from any velocity field, latency injection.

A policy is any object with ``horizon``, ``action_dim`` and
``infer(obs, prev_chunk, inference_delay, execution_horizon) -> chunk``: NumPy in, NumPy out,
``chunk`` shaped ``[horizon, action_dim]``. ``prev_chunk`` is ``None`` for the first call and for
methods that ignore it, else ``[horizon, action_dim]``: ``prev_chunk[i]`` is the current chunk's
action for the same control step as the new chunk's index i; entries at ``i >= H - s`` are padding.
JAX, torch and remote policies all plug in the same way. The JAX adapter, ``VelocityPolicy``,
lives beside the JAX samplers (``rtc.jax.policy``) and is re-exported here on first use, so that
importing the runtime never imports JAX.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    horizon: int
    action_dim: int

    def infer(
        self, obs: Any, prev_chunk: np.ndarray | None, inference_delay: int, execution_horizon: int
    ) -> np.ndarray: ...


@runtime_checkable
class BuiltForMethod(Protocol):
    """A policy built for one method (``VelocityPolicy``, ``RemotePolicy``, ``LatencyInjected``
    around one): the controller refuses to run it under a different guided method. A policy
    without ``method`` (any plain ``Policy``) is trusted to handle whatever it is handed."""

    method: str | None


@runtime_checkable
class CompilablePolicy(Protocol):
    """A policy that compiles ahead of its first request without drawing noise (``VelocityPolicy``);
    a server warms any other policy up by calling ``infer``."""

    def compile(self, obs: Any, batch_sizes: Sequence[int] = ()) -> None: ...


@runtime_checkable
class BatchedPolicy(Protocol):
    """A policy that answers several requests in one call (``VelocityPolicy``); the server's
    dynamic batching uses it, and serves any other policy one request at a time."""

    def infer_batch(
        self,
        obs: Sequence[Any],
        prev_chunks: Sequence[np.ndarray] | None,
        inference_delays: Sequence[int],
        execution_horizons: Sequence[int],
    ) -> np.ndarray: ...


class LatencyInjected:
    """Adds latency to every ``infer`` call, as the paper does (+100 ms, +200 ms).

    ``extra_latency_s``: seconds, or a callable ``rng -> seconds`` for a distribution, e.g.
    ``lambda rng: rng.uniform(0.08, 0.12)``. ``sleep`` is injectable for tests.
    """

    def __init__(
        self,
        policy: Policy,
        extra_latency_s: float | Callable[[np.random.Generator], float],
        seed: int = 0,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not callable(extra_latency_s) and extra_latency_s < 0:
            raise ValueError(f"extra_latency_s must be >= 0, got {extra_latency_s}")
        self.policy = policy
        self.horizon, self.action_dim = policy.horizon, policy.action_dim
        self.method = policy.method if isinstance(policy, BuiltForMethod) else None
        self._latency = extra_latency_s
        self._rng = np.random.default_rng(seed)
        self._sleep = sleep
        self.injected: list[float] = []

    def infer(
        self, obs: Any, prev_chunk: np.ndarray | None, inference_delay: int, execution_horizon: int
    ) -> np.ndarray:
        extra = float(self._latency(self._rng)) if callable(self._latency) else float(self._latency)
        extra = max(0.0, extra)
        self.injected.append(extra)
        self._sleep(extra)
        return self.policy.infer(obs, prev_chunk, inference_delay, execution_horizon)


def __getattr__(name: str) -> Any:  # PEP 562: ``rtc.runtime.policy.VelocityPolicy`` without importing JAX first
    if name == "VelocityPolicy":
        from rtc.jax.policy import VelocityPolicy

        return VelocityPolicy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
