"""What does remote inference cost on top of the model? Loopback round trips vs in-process calls.

Run: ``.venv/bin/python benchmarks/remote_overhead.py [--calls 300]``

A constant policy returning H = 50 x 14 float32 chunks (the paper's real-world shape) isolates the
transport: msgpack encode/decode, WebSocket framing and loopback sockets. The same policy is called
in-process in the same run as the baseline. RTC requests also carry ``prev_chunk`` (another
50 x 14 array) upstream.
"""

from __future__ import annotations

import argparse
import multiprocessing
import time

import numpy as np

from rtc.dev.timing import add_json_argument, time_calls, write_json
from rtc.serving import RemotePolicy, timing_table
from rtc.serving.server import PolicyServer, ServerConfig

H, A = 50, 14


class Constant:
    horizon, action_dim, method = H, A, None

    def infer(self, obs, prev_chunk, inference_delay, execution_horizon):
        return np.zeros((H, A), np.float32)


def measure(fn, calls: int) -> np.ndarray:
    """Milliseconds per call (``rtc.dev.timing``, one untimed call first)."""
    return time_calls(fn, calls) * 1e3


def _robot(url: str, calls: int, barrier, out) -> None:
    """One client process: connect, warm up, wait for the others, then send ``calls`` RTC requests."""
    state, prev = np.zeros(14, np.float32), np.zeros((H, A), np.float32)
    policy = RemotePolicy(url, method="rtc")
    policy.infer({"state": state}, prev, 6, 25)
    barrier.wait()
    t0 = time.monotonic()  # system-wide clock: comparable across processes
    for _ in range(calls):
        policy.infer({"state": state}, prev, 6, 25)
    out.put((t0, time.monotonic()))
    policy.close()


def throughput(url: str, clients: int, calls: int) -> float:
    """Requests per second served to ``clients`` robots (separate processes) sending at once."""
    ctx = multiprocessing.get_context("spawn")
    barrier, out = ctx.Barrier(clients), ctx.Queue()
    procs = [ctx.Process(target=_robot, args=(url, calls, barrier, out)) for _ in range(clients)]
    for p in procs:
        p.start()
    spans = [out.get(timeout=300) for _ in procs]
    for p in procs:
        p.join()
    return clients * calls / (max(e for _, e in spans) - min(s for s, _ in spans))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=300)
    add_json_argument(parser)
    args = parser.parse_args()
    local = Constant()
    obs = {"image": np.zeros((224, 224, 3), np.uint8), "state": np.zeros(14, np.float32)}
    prev = np.zeros((H, A), np.float32)
    with PolicyServer(lambda method: local, H, A, "constant", ServerConfig(port=0)) as server:
        remote = RemotePolicy(f"ws://127.0.0.1:{server.port}", method="rtc")
        rows = {
            "in-process": measure(lambda: local.infer(obs, prev, 6, 25), args.calls),
            "remote, plain": measure(lambda: remote.infer({"state": obs["state"]}, None, 0, H), args.calls),
            "remote, RTC (+prev_chunk)": measure(
                lambda: remote.infer({"state": obs["state"]}, prev, 6, 25), args.calls
            ),
            "remote, RTC + 224x224 image": measure(lambda: remote.infer(obs, prev, 6, 25), args.calls),
        }
        table2 = timing_table(remote.timings[-args.calls :], skip_first=0)
        remote.close()
        url = f"ws://127.0.0.1:{server.port}"
        rates = {n: throughput(url, n, max(args.calls // n, 50)) for n in (1, 4, 16)}
    base = np.median(rows["in-process"])
    print(f"H={H} x A={A} float32 chunks over loopback, {args.calls} calls each (ms)")
    print(f"{'path':<30} {'p50':>8} {'p99':>8} {'p50 - in-process':>17}")
    for name, t in rows.items():
        print(f"{name:<30} {np.median(t):>8.3f} {np.percentile(t, 99):>8.3f} {np.median(t) - base:>17.3f}")
    print(
        "\nRTC requests (state + prev_chunk) per second, all clients together (each client its own process; server in this one):"
    )
    print(f"{'clients':>8} {'req/s':>10} {'vs 1 client':>12}")
    for n, r in rates.items():
        print(f"{n:>8} {r:>10.0f} {r / rates[1]:>11.2f}x")
    print("\nTable 2 for the RTC + image calls (constant model, so Model ~ 0):")
    print(table2)
    table = [
        {"path": name, "p50_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99))} for name, t in rows.items()
    ]
    table += [{"path": f"throughput, {n} clients", "requests_per_s": r} for n, r in rates.items()]
    write_json(args.json, "remote_overhead", table, calls=args.calls, horizon=H, action_dim=A)


if __name__ == "__main__":
    main()
