"""The real-time runtime: Algorithm 1 as a non-blocking controller, with every execution strategy.

NumPy at its boundaries and no JAX import unless a ``VelocityPolicy`` is built, so a robot computer
can run it against a remote policy with NumPy alone.
"""

from rtc.methods import GUIDED_METHODS, METHODS, POLICY_METHODS
from rtc.runtime.controller import InferenceFailed, RealTimeController
from rtc.runtime.delay import DelayEstimator
from rtc.runtime.execution import ExecutionState, InferenceRecord, InferenceRequest, StepRecord
from rtc.runtime.policy import LatencyInjected, Policy
from rtc.runtime.simulated import SimulatedRun, simulate
from rtc.runtime.strategies import Chunk, make_strategy, te_weights

__all__ = [
    "GUIDED_METHODS",
    "METHODS",
    "POLICY_METHODS",
    "Chunk",
    "DelayEstimator",
    "ExecutionState",
    "InferenceFailed",
    "InferenceRecord",
    "InferenceRequest",
    "LatencyInjected",
    "Policy",
    "RealTimeController",
    "SimulatedRun",
    "StepRecord",
    "VelocityPolicy",
    "make_strategy",
    "simulate",
    "te_weights",
]


def __getattr__(name: str) -> object:  # PEP 562: the JAX adapter only when asked for (rtc.jax.policy)
    if name == "VelocityPolicy":
        from rtc.jax.policy import VelocityPolicy

        return VelocityPolicy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
