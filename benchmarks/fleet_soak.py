"""A fleet under faults: N robots against R `rtc serve` replicas for minutes, faults on a schedule.

Run: ``.venv/bin/python benchmarks/fleet_soak.py [--robots 20 --seconds 180] [--json docs/results/timing/fleet_soak.json]``

Each replica is a real ``rtc serve --policy obstacle`` process on loopback; each robot is a
``RealTimeController`` (method rtc, 50 Hz) over a ``RemotePolicy`` that knows every replica (the
robots are threads of ``--processes`` worker processes; the probe and the hostile client are
processes of their own, as they would be other machines). While they run, the schedule injects, in order: one
robot's sensor sending NaN for 20 steps; a hostile client sending ~7.6 MiB frames of tiny maps and
requests for a method no robot has used; replica 0 hanging (SIGSTOP) for ``--hang-s``; replica 1
killed and restarted ``--outage-s`` later (longer than the robots' reconnect window); 30 idle
connections and a byte-a-second sender. A probe client sends requests to replica 1 at a robot's
rate before and during the hostile phase: its worst latency against max(250 ms, 5x its median
before) is the isolation check. Printed: per robot p50/p99/max ``get_action``, underruns, the longest gap
between fresh chunks, faults and the controller's final status; underruns per phase of the
schedule (all robots together); the replicas' and the worker processes' RSS at start and end.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from rtc.dev.timing import add_json_argument, rss_mb, write_json
from rtc.runtime import RealTimeController
from rtc.serving import RemotePolicy, wire

H, A, DT = 16, 2, 0.02


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Replica:
    """One ``rtc serve`` process on a fixed port (restartable on the same one)."""

    def __init__(self, log_dir: Path) -> None:
        self.port, self.log = _free_port(), log_dir / f"replica-{len(list(log_dir.iterdir()))}.log"
        self.proc: subprocess.Popen | None = None
        self.url = f"ws://127.0.0.1:{self.port}"

    def start(self) -> None:
        cmd = [sys.executable, "-c", "from rtc.cli import main; main()", "serve", "--policy", "obstacle"]
        cmd += ["--port", str(self.port), "--methods", "naive,rtc,hard"]
        with open(self.log, "a") as out:
            env = os.environ | {"JAX_PLATFORMS": "cpu"}
            self.proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)

    def wait_ready(self, timeout: float = 300) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError, InvalidStatus):
                RemotePolicy(self.url, reconnect_timeout_s=0.5).close()
                return
            time.sleep(0.5)
        raise RuntimeError(f"replica on {self.port} not ready in {timeout} s; see {self.log}")

    def signal(self, sig: int) -> None:
        assert self.proc is not None
        self.proc.send_signal(sig)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.kill()
            self.proc.wait(30)


class Robot(threading.Thread):
    """One robot: a controller at 50 Hz until ``end``; its sensor sends NaN for 20 steps from ``nan_at``."""

    def __init__(self, index: int, urls: list[str], end: float, nan_at: float | None) -> None:
        super().__init__(name=f"robot-{index}", daemon=True)
        self.index, self.end, self.nan_at = index, end, nan_at
        self.policy = RemotePolicy(
            urls,
            method="rtc",
            request_timeout_s=1.0,
            reconnect_timeout_s=3.0,
            health_interval_s=0.5,
            replica_seed=index,
        )
        # a short history: the soak checks that memory stays flat, and the records are not read here
        self.ctrl = RealTimeController(self.policy, method="rtc", dt=DT, min_execution_horizon=8, history=500)
        self.latencies: list[float] = []
        self.swaps: list[float] = []
        self.underruns: list[tuple[float, int]] = []  # (time, underruns so far), once a second
        self.error: str | None = None
        self.health: Any = None  # the controller's health when the run ended, before it was closed

    def run(self) -> None:
        try:
            with self.ctrl.start(np.float32(0.0)):
                seen, next_tick, k, nan_left = self.ctrl.inference_count, time.monotonic(), 0, 20
                while time.monotonic() < self.end:
                    obs = np.float32((k * DT) % 20)
                    if self.nan_at is not None and time.monotonic() >= self.nan_at and nan_left > 0:
                        obs, nan_left = np.float32("nan"), nan_left - 1
                    t0 = time.perf_counter()
                    self.ctrl.get_action(obs)
                    self.latencies.append(time.perf_counter() - t0)
                    if self.ctrl.inference_count > seen:
                        seen = self.ctrl.inference_count
                        self.swaps.append(time.monotonic())
                    if k % int(1 / DT) == 0:
                        self.underruns.append((time.monotonic(), self.ctrl.underruns))
                    k += 1
                    next_tick += DT
                    time.sleep(max(0.0, next_tick - time.monotonic()))
                self.health = self.ctrl.health
        except BaseException as exc:  # a dead controller: what the soak exists to catch
            self.error = repr(exc)

    def summary(self) -> dict[str, Any]:
        lat = np.array(self.latencies) * 1e6
        gaps = np.diff(self.swaps) if len(self.swaps) > 1 else np.array([np.nan])
        health = self.health or self.ctrl.health
        return {
            "robot": self.index,
            "steps": len(lat),
            "p50_us": float(np.median(lat)),
            "p99_us": float(np.percentile(lat, 99)),
            "max_ms": float(lat.max() / 1e3),
            "underruns": health.underruns,
            "max_gap_s": float(np.nanmax(gaps)),
            "faults": health.faults,
            "failovers": self.policy.failovers,
            "status": "dead" if self.error is not None else health.status,
            "underrun_samples": self.underruns,
        }


def _robots(indices: list[int], urls: list[str], end: float, nan_at: float, out: Any) -> None:
    """A worker process: its robots as threads; their summaries and its RSS at start and end."""
    robots = [Robot(i, urls, end, nan_at if i == 0 else None) for i in indices]
    time.sleep(2.0)  # every controller started and warm
    rss_start = rss_mb()
    for robot in robots:
        robot.start()
    for robot in robots:
        robot.join(max(1.0, end - time.monotonic() + 30))
    out.put(([r.summary() for r in robots], rss_start, rss_mb()))


PROBE_HZ = 10.0  # a robot's request rate, not back to back: the probe must not be the load it measures


def _probe(url: str, windows: list[tuple[float, float]], out: Any) -> None:
    """A process: RTC requests at ``PROBE_HZ`` during each ``(start, end)`` window; the round
    trips in seconds, one list per window."""
    policy = RemotePolicy(url, method="rtc", request_timeout_s=30)
    prev, times = np.zeros((H, A), np.float32), []
    for start, end in windows:
        time.sleep(max(0.0, start - time.monotonic()))
        times.append([])
        while time.monotonic() < end:
            t0 = time.perf_counter()
            policy.infer(np.float32(3.0), prev, 2, 4)
            times[-1].append(time.perf_counter() - t0)
            time.sleep(max(0.0, 1 / PROBE_HZ - (time.perf_counter() - t0)))
    policy.close()
    out.put(times)


def _hostile(url: str, start: float, end: float) -> None:
    """A process: from ``start`` to ``end``, hostile frames in a loop."""
    time.sleep(max(0.0, start - time.monotonic()))
    big = wire.packb({"state": [{"a": 1}] * 1_000_000})  # ~7.6 MiB of tiny maps
    first_use = wire.packb({"state": np.float32(1.0), "rtc": {"method": "hard", "prev_chunk": np.zeros((H, A), np.float32), "inference_delay": 2, "execution_horizon": 4}})  # fmt: skip
    while time.monotonic() < end:
        for frame in (big, first_use):
            with contextlib.suppress(Exception), connect(url, max_size=None, open_timeout=5) as ws:
                ws.recv(timeout=5)  # refused and closed: that is the point
                ws.send(frame)
                ws.recv(timeout=5)


def _idle_and_slow(url: str, seconds: float) -> None:
    """30 idle connections and one sender at a byte a second, held for ``seconds``."""
    held = []
    with contextlib.suppress(Exception):
        held = [connect(url, legacy=True) for _ in range(30)]
    slow = socket.create_connection(("127.0.0.1", int(url.rsplit(":", 1)[1])))
    slow.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n")
    end = time.monotonic() + seconds
    with contextlib.suppress(OSError):
        while time.monotonic() < end:
            slow.sendall(b"X")
            time.sleep(1.0)
    for ws in held:
        with contextlib.suppress(Exception):
            ws.close()
    slow.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=20)
    parser.add_argument("--processes", type=int, default=4, help="worker processes the robots are spread over")
    parser.add_argument("--seconds", type=float, default=180.0)
    parser.add_argument("--hang-s", type=float, default=10.0)
    parser.add_argument("--outage-s", type=float, default=10.0)
    add_json_argument(parser)
    args = parser.parse_args()
    logs = Path(tempfile.mkdtemp(prefix="fleet-soak-"))
    replicas = [Replica(logs), Replica(logs)]
    for r in replicas:
        r.start()
    for r in replicas:
        r.wait_ready()
    print(f"replicas ready on {[r.port for r in replicas]}; logs in {logs}")
    urls = [r.url for r in replicas]
    ctx = multiprocessing.get_context("spawn")
    results = ctx.Queue()
    t0 = time.monotonic() + 15.0  # the workers import, connect and warm up first
    end = t0 + args.seconds

    def at_(fraction: float) -> float:
        return t0 + fraction * args.seconds

    workers = [
        ctx.Process(target=_robots, args=(list(range(args.robots))[k :: args.processes], urls, end, at_(0.1), results))
        for k in range(args.processes)
    ]
    hostile = (at_(0.2), at_(0.3))
    probe_out = ctx.Queue()
    probe = ctx.Process(target=_probe, args=(replicas[1].url, [(at_(0.12), at_(0.19)), hostile], probe_out))
    attacker = ctx.Process(target=_hostile, args=(replicas[1].url, *hostile))
    for p in (*workers, probe, attacker):
        p.start()
    rss_start = {f"replica {i}": rss_mb(r.proc.pid) for i, r in enumerate(replicas)}
    events: list[tuple[float, str]] = []

    def at(fraction: float) -> None:
        time.sleep(max(0.0, at_(fraction) - time.monotonic()))

    def log(what: str) -> None:
        events.append((time.monotonic() - t0, what))
        print(f"{time.monotonic() - t0:7.1f} s  {what}", flush=True)

    at(0.0)
    log("start")
    at(0.1)
    log("robot 0: 20 NaN observations")
    at(0.2)
    log("hostile client on replica 1: 7.6 MiB frames and first-use method requests")
    at(0.3)
    log("hostile client stopped")
    at(0.4)
    replicas[0].signal(signal.SIGSTOP)
    log(f"replica 0 hangs (SIGSTOP) for {args.hang_s:g} s")
    time.sleep(args.hang_s)
    replicas[0].signal(signal.SIGCONT)
    log("replica 0 continues")
    at(0.6)
    replicas[1].stop()
    log(f"replica 1 killed; restarted in {args.outage_s:g} s")
    time.sleep(args.outage_s)
    replicas[1].start()
    log("replica 1 restarting (imports, warm-up)")
    at(0.8)
    idle = threading.Thread(target=_idle_and_slow, args=(replicas[0].url, 0.1 * args.seconds), daemon=True)
    idle.start()
    log("30 idle connections and a byte-a-second sender on replica 0")
    at(1.0)
    log("end")
    rows, worker_rss = [], []
    for _ in workers:
        summaries, start_mb, end_mb = results.get(timeout=120)
        rows += summaries
        worker_rss.append((start_mb, end_mb))
    quiet, loud = (np.array(w) for w in probe_out.get(timeout=120))
    for p in (*workers, probe, attacker):
        p.join(30)
    idle.join(30)
    rss_end = {f"replica {i}": rss_mb(r.proc.pid) for i, r in enumerate(replicas)}
    for r in replicas:
        r.stop()
    rss_start |= {f"robot process {k}": s for k, (s, _) in enumerate(worker_rss)}
    rss_end |= {f"robot process {k}": e for k, (_, e) in enumerate(worker_rss)}
    rows.sort(key=lambda r: r["robot"])

    print(f"\n{args.robots} robots x {args.seconds:g} s at {1 / DT:g} Hz, H = {H}, s_min = 8, 2 replicas")
    print(
        f"{'robot':>5} {'p50 us':>8} {'p99 us':>8} {'max ms':>8} {'underruns':>9} {'max gap s':>9} "
        f"{'faults':>6} {'failovers':>9}  status"
    )
    for row in rows:
        print(
            f"{row['robot']:>5} {row['p50_us']:>8.0f} {row['p99_us']:>8.0f} {row['max_ms']:>8.1f} {row['underruns']:>9} "
            f"{row['max_gap_s']:>9.2f} {row['faults']:>6} {row['failovers']:>9}  {row['status']}"
        )
    phases = []

    def held_by(t: float, row: dict[str, Any]) -> int:
        return max([n for when, n in row["underrun_samples"] if when - t0 <= t] or [0])

    for (start_s, what), (end_s, _) in itertools.pairwise(events):
        held = sum(held_by(end_s, r) - held_by(start_s, r) for r in rows)
        phases.append({"from_s": round(start_s, 1), "to_s": round(end_s, 1), "phase": what, "underruns": held})
    print("\nunderruns per phase, all robots together (a robot holds 50 steps a second):")
    for ph in phases:
        print(f"{ph['from_s']:7.1f} - {ph['to_s']:7.1f} s  {ph['underruns']:>6}  {ph['phase']}")
    for row in rows:
        del row["underrun_samples"]
    dead = sum(r["status"] in ("dead", "failed") for r in rows)
    bound = max(0.25, 5 * float(np.median(quiet)))
    isolation = {
        "quiet_median_ms": float(np.median(quiet) * 1e3),
        "quiet_max_ms": float(quiet.max() * 1e3),
        "hostile_median_ms": float(np.median(loud) * 1e3),
        "hostile_max_ms": float(loud.max() * 1e3),
        "bound_ms": bound * 1e3,
        "within_bound": bool(loud.max() <= bound),
    }
    print(f"\ndead controllers: {dead} of {len(rows)}")
    print(
        f"probe on replica 1, robots running: median {isolation['quiet_median_ms']:.1f} ms (worst "
        f"{isolation['quiet_max_ms']:.1f}) before the hostile client; median {isolation['hostile_median_ms']:.1f} ms, "
        f"worst {isolation['hostile_max_ms']:.1f} ms during it (bound max(250 ms, 5x median) = "
        f"{isolation['bound_ms']:.0f} ms: {'within' if isolation['within_bound'] else 'OVER'})"
    )
    print("RSS MB, start -> end: " + ", ".join(f"{k} {rss_start[k]:.0f} -> {rss_end[k]:.0f}" for k in rss_start))
    write_json(
        args.json,
        "fleet_soak",
        rows,
        robots=args.robots,
        processes=args.processes,
        cpus=len(os.sched_getaffinity(0)),  # what the run was allowed (taskset), replicas and robots together
        seconds=args.seconds,
        hang_s=args.hang_s,
        outage_s=args.outage_s,
        dt=DT,
        horizon=H,
        dead=dead,
        isolation=isolation,
        phases=phases,
        rss_start_mb=rss_start,
        rss_end_mb=rss_end,
        events=[{"at_s": round(t, 1), "event": e} for t, e in events],
    )


if __name__ == "__main__":
    main()
