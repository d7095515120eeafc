"""How long does ``RealTimeController.get_action`` take while inference runs in the background?

Run: ``.venv/bin/python benchmarks/runtime_get_action.py [--calls 2000] [--dt 0.002]``

For each method, a robot loop calls ``get_action`` every ``dt`` while a real JAX policy (the
analytic obstacle field, H = 16, guided sampling with VJPs) runs in the inference thread. The
baseline, measured in the same run, is the same controller logic with no thread at all
(``ExecutionState.next_action`` alone); the ratio shows what threading and locking add. The A2C2
rows (``a2c2``, ``rtc_a2c2``) also run the correction head (``rtc.models.correction``, default size,
random weights: timing only) inside every ``get_action``, as a robot would.
"""

from __future__ import annotations

import argparse
import time

import flax.nnx as nnx
import numpy as np

from rtc.dev import timing
from rtc.methods import get_method
from rtc.models.analytic import obstacle_field
from rtc.models.correction import CorrectionConfig, CorrectionHead, corrector
from rtc.runtime import DelayEstimator, ExecutionState, RealTimeController, VelocityPolicy, make_strategy
from rtc.testing import perturb

H = 16


def percentiles(samples: list[float]) -> tuple[float, float, float]:
    """p50, p99 and max in microseconds (``rtc.dev.timing``)."""
    p = timing.percentiles(samples, "us")
    return p["p50"], p["p99"], p["max"]


def head_for(method: str):
    """A correction head for the A2C2 methods (random weights), None for the others."""
    if not get_method(method).corrected:
        return None
    head = CorrectionHead(1, 2, H, CorrectionConfig(), rngs=nnx.Rngs(0))
    nnx.update(head, perturb(nnx.state(head, nnx.Param)))
    return corrector(head)


def baseline(method: str, policy: VelocityPolicy, calls: int) -> list[float]:
    state = ExecutionState(H, 2, make_strategy(method), 4, DelayEstimator(), corrector=head_for(method))
    req = state.begin(np.float32(0.0))
    state.finish(req, policy.infer(np.float32(0.0), None, 0, H))
    out = []
    for _ in range(calls):
        if state.ready_to_start():  # keep it running: re-finish with the same chunk, no model call
            req = state.begin(np.float32(state.step))
            state.finish(req, state.chunks[-1].actions)
        t0 = time.perf_counter()
        state.next_action(0.0, np.float32(0.0))
        out.append(time.perf_counter() - t0)
    return out


def threaded(method: str, policy: VelocityPolicy, calls: int, dt: float) -> tuple[list[float], int, float]:
    out = []
    with RealTimeController(policy, method=method, dt=dt, min_execution_horizon=4, corrector=head_for(method)) as ctrl:
        ctrl.get_action(np.float32(0.0))  # warm-up (compiles)
        next_tick = time.perf_counter()
        for k in range(calls):
            t0 = time.perf_counter()
            ctrl.get_action(np.float32(k))
            out.append(time.perf_counter() - t0)
            next_tick += dt
            time.sleep(max(0.0, next_tick - time.perf_counter()))
        n_inf = len(ctrl.inferences)
        infer_ms = float(np.median([r.latency_s for r in ctrl.inferences])) * 1e3
    return out, n_inf, infer_ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--dt", type=float, default=0.002)
    timing.add_json_argument(parser)
    args = parser.parse_args()
    print(f"get_action latency, {args.calls} calls at dt = {args.dt * 1e3:.1f} ms, H = {H} (microseconds)")
    print(
        f"{'method':<10} {'inferences':>10} {'p50':>8} {'p99':>8} {'max':>8} | {'base p50':>8} {'base p99':>8} | p50 ratio | infer ms"
    )
    rows = []
    for method in ("rtc", "naive", "te_dense", "bid", "a2c2", "rtc_a2c2"):
        policy_method = get_method(method).policy_method
        policy = VelocityPolicy(obstacle_field(H), H, 2, method=policy_method, bid_samples=16)
        base = percentiles(baseline(method, policy, args.calls))
        samples, n_inf, infer_ms = threaded(method, policy, args.calls, args.dt)
        p50, p99, mx = percentiles(samples)
        print(
            f"{method:<10} {n_inf:>10} {p50:>8.1f} {p99:>8.1f} {mx:>8.1f} | {base[0]:>8.1f} {base[1]:>8.1f} | "
            f"{p50 / base[0]:.2f}x | {infer_ms:.2f}"
        )
        rows.append(
            {"method": method, "inferences": n_inf, "p50_us": p50, "p99_us": p99, "max_us": mx}
            | {"base_p50_us": base[0], "base_p99_us": base[1], "inference_ms": infer_ms}
        )
    timing.write_json(args.json, "runtime_get_action", rows, calls=args.calls, dt=args.dt, horizon=H)


if __name__ == "__main__":
    main()
