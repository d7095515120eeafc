"""Soak: does the real-time controller's memory stay flat, and ``get_action`` fast, for a long run?

Run: ``.venv/bin/python benchmarks/soak_controller.py [--seconds 180] [--dt 0.002] [--history 10000]``

A fast fake policy (NumPy, ~1 ms per chunk) behind ``RealTimeController`` with ``rtc``; the robot
loop calls ``get_action`` every ``dt`` and, once a second, reads ``ctrl.steps`` and
``ctrl.inferences`` as a monitoring thread would. Printed: resident memory at the start (after a
warm-up that fills both record buffers, ``history`` steps and inferences) and at the end, the steps run, and
``get_action`` p50 / p99 / max, each for the first and the last tenth of the run in the same run
(the baseline): a leak shows as memory growth, a lock held too long as a p99 that grows.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rtc.dev.timing import percentiles, rss_mb
from rtc.runtime import RealTimeController

H, A = 16, 2


class FastPolicy:
    horizon, action_dim, method = H, A, "rtc"

    def infer(self, obs, prev_chunk, inference_delay, execution_horizon):
        time.sleep(0.001)
        return np.tile(np.asarray(obs, np.float32).reshape(1, 1), (H, A))


def percentiles_us(samples: np.ndarray) -> str:
    p = percentiles(samples, "us")
    return f"p50 {p['p50']:7.1f}  p99 {p['p99']:7.1f}  max {p['max']:8.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=180.0)
    parser.add_argument("--dt", type=float, default=0.002)
    parser.add_argument("--history", type=int, default=10_000)
    args = parser.parse_args()
    ctrl = RealTimeController(FastPolicy(), method="rtc", dt=args.dt, min_execution_horizon=4, history=args.history)
    times = np.zeros(int(args.seconds / args.dt) + 1)  # preallocated: the benchmark's own memory stays put
    n = 0
    with ctrl:
        k = 0  # fill both record buffers first (steps and inferences): the start is the steady state
        while len(ctrl.inferences) < args.history or len(ctrl.steps) < args.history:
            ctrl.get_action(np.float32(k))
            k += 1
            time.sleep(0.0002)
        start_mb, t_end, last_read = rss_mb(), time.monotonic() + args.seconds, time.monotonic()
        while time.monotonic() < t_end and n < len(times):
            t0 = time.perf_counter()
            ctrl.get_action(np.float32(k))
            times[n] = time.perf_counter() - t0
            k, n = k + 1, n + 1
            if time.monotonic() - last_read > 1.0:  # a monitor reading the logs
                assert len(ctrl.steps) <= args.history and len(ctrl.inferences) <= args.history
                last_read = time.monotonic()
            time.sleep(max(0.0, args.dt - (time.perf_counter() - t0)))
        end_mb = rss_mb()
    times = times[:n]
    tenth = max(1, n // 10)
    print(
        f"soak: {args.seconds:.0f} s at dt = {args.dt * 1e3:.1f} ms, {ctrl.step_count} steps, "
        f"{ctrl.inference_count} inferences, history {args.history}"
    )
    print(f"resident memory: start {start_mb:.1f} MB, end {end_mb:.1f} MB (growth {end_mb - start_mb:+.1f} MB)")
    print(f"get_action us, first tenth: {percentiles_us(times[:tenth])}")
    print(f"get_action us, last tenth:  {percentiles_us(times[-tenth:])}")
    print(f"p99 ratio last / first tenth: {np.percentile(times[-tenth:], 99) / np.percentile(times[:tenth], 99):.2f}x")


if __name__ == "__main__":
    main()
