"""Faults a fleet meets, injected into real `rtc serve` processes and in-process servers; each test
asserts the bound the server, the client or the controller promises."""

import os
import signal
import threading
import time

import numpy as np
import pytest
from websockets.sync.client import connect

from rtc.runtime import RealTimeController
from rtc.serving import RemotePolicy, wire
from rtc.serving.policies import as_served, build_factory
from rtc.serving.server import ServerConfig
from rtc.serving.spec import ArraySpec, RequestError

from .servers import connect_when_ready, free_port, spawn

H, A = 16, 2
ENV = os.environ | {"JAX_PLATFORMS": "cpu"}


def _drive(ctrl, seconds, dt, obs=lambda k: np.float32(k % 20), at=None):
    """A robot loop for ``seconds``; ``at(k)`` runs before step k. Returns the wall times at which
    a fresh chunk was swapped in."""
    swaps, seen, k = [], ctrl.inference_count, 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if at is not None:
            at(k)
        assert ctrl.get_action(obs(k)).shape == (A,)
        if ctrl.inference_count > seen:
            seen = ctrl.inference_count
            swaps.append(time.monotonic())
        k += 1
        time.sleep(dt)
    return swaps


def test_the_reconnect_backoff_honours_its_deadline():
    """Nothing listens: the client gives up at the deadline it was given, not before it (it once
    raised 1.7 s into a 3 s window, when the next backoff step would have passed the deadline)."""
    url = f"ws://127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    with pytest.raises(OSError):
        RemotePolicy(url, reconnect_timeout_s=1.5)
    assert 1.5 <= time.monotonic() - t0 < 2.5


def test_an_observation_off_the_spec_is_refused_by_the_client_and_costs_no_connection():
    with build_factory("obstacle").server(ServerConfig(port=0, methods=("naive", "rtc"))) as srv:
        policy = RemotePolicy(srv.url)
        for bad in (np.float32("nan"), np.float64(1e300), np.zeros(3, np.float32)):
            with pytest.raises(RequestError):
                policy.infer(bad, None, 0, H)
        assert policy.infer(np.float32(1.0), None, 0, H).shape == (H, A)
        assert policy.reconnects == 0 and srv.requests == 1  # none of the bad ones left the robot


def test_twenty_nan_observations_then_good_ones_the_same_controller_gets_fresh_chunks():
    with build_factory("obstacle").server(ServerConfig(port=0, methods=("naive", "rtc"))) as srv:
        policy = RemotePolicy(srv.url)
        ctrl = RealTimeController(policy, method="rtc", dt=0.01, min_execution_horizon=4)
        with ctrl.start(np.float32(0.0)):

            def obs(step):
                return np.float32("nan") if 5 <= step < 25 else np.float32(step % 20)

            swaps = _drive(ctrl, 2.0, 0.01, obs)
            health = ctrl.health
        assert health.faults >= 1 and "NaN" in health.last_fault
        assert health.status == "ok" and len(swaps) >= 5  # fresh chunks again, same controller
        assert policy.reconnects == 0


def test_a_model_that_hangs_past_its_deadline_is_answered_with_an_error_and_reported_unhealthy():
    class Hangs:
        horizon, action_dim, method, observation_spec = H, A, "rtc", ArraySpec(())
        hang = threading.Event()

        def infer(self, obs, prev, d, s):
            if self.hang.is_set():
                time.sleep(2.0)
            return np.zeros((H, A), np.float32)

    served = as_served(Hangs(), "hangs")
    with served.server(ServerConfig(port=0, model_timeout_s=0.5)) as srv:
        Hangs.hang.set()
        with connect(srv.url) as ws:
            ws.recv()
            t0 = time.monotonic()
            ws.send(wire.packb({"state": np.float32(1.0), "rtc": {"method": "rtc"}}))
            reply = ws.recv(timeout=10)
            assert "did not answer within 0.5 s" in reply and time.monotonic() - t0 < 1.5
        # /healthz says 503 now (clients go elsewhere): the model's deadline counts from when the
        # call began, a little after the request's (the batch window), so allow for that gap
        stuck = time.monotonic() + 1.0
        while srv.not_ready_because() is None and time.monotonic() < stuck:
            time.sleep(0.02)
        assert "has not answered" in (srv.not_ready_because() or "")
        Hangs.hang.clear()
        deadline = time.monotonic() + 10
        while srv.not_ready_because() is not None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert srv.not_ready_because() is None  # back once the model answers


def _latencies(url, seconds):
    """Back-to-back requests from one well-behaved client: each round trip in seconds."""
    policy = RemotePolicy(url, method="rtc")
    prev = np.zeros((H, A), np.float32)
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        t0 = time.perf_counter()
        policy.infer(np.float32(3.0), prev, 2, 4)
        out.append(time.perf_counter() - t0)
    policy.close()
    return np.array(out)


def _hostile(url, stop):
    """Multi-MiB frames of tiny maps, and requests for a method nobody used before, in a loop."""
    big = wire.packb({"state": [{"a": 1}] * 1_000_000})  # ~7.6 MiB
    while not stop.is_set():
        for frame in (big, wire.packb({"state": np.float32(1.0), "rtc": {"method": "inpaint"}})):
            try:
                with connect(url, max_size=None, open_timeout=5) as ws:
                    ws.recv(timeout=5)
                    ws.send(frame)
                    ws.recv(timeout=5)
            except Exception:  # refused, closed: that is the point
                pass


@pytest.mark.slow
def test_a_hostile_client_does_not_stall_another_and_no_request_compiles(tmp_path):
    port = free_port()
    proc = spawn(port, ENV, "--methods", "naive,rtc,inpaint", log=tmp_path / "serve.log")
    warm = connect_when_ready(proc, port)
    try:
        url = f"ws://127.0.0.1:{port}"
        first = warm.infer(np.float32(1.0), np.zeros((H, A), np.float32), 2, 4)  # rtc's first request
        assert first.shape == (H, A)
        inpaint = RemotePolicy(url, method="inpaint")
        inpaint.infer(np.float32(1.0), np.zeros((H, A), np.float32), 2, 4)  # inpaint's first request
        later = [inpaint.infer(np.float32(1.0), np.zeros((H, A), np.float32), 2, 4) for _ in range(5)]
        assert len(later) == 5
        first_ms = [inpaint.timings[0].server["infer_ms"], warm.timings[0].server["infer_ms"]]
        steady_ms = np.median([t.server["infer_ms"] for t in inpaint.timings[1:]])
        # a compile takes seconds; warmed up, a method's first request costs what the later ones do
        assert max(first_ms) < 10 * steady_ms + 100, (first_ms, steady_ms)
        quiet = _latencies(url, 2.0)
        stop = threading.Event()
        attacker = threading.Thread(target=_hostile, args=(url, stop), daemon=True)
        attacker.start()
        try:
            loud = _latencies(url, 4.0)
        finally:
            stop.set()
            attacker.join(30)
        # the bound is max(250 ms, 5x the median) (benchmarks/fleet_soak.py reports it); a
        # loaded CI machine gets twice that
        bound = max(0.5, 10 * np.median(quiet))
        assert loud.max() < bound, (loud.max(), np.median(quiet))
    finally:
        proc.kill()
        proc.communicate(timeout=30)


@pytest.mark.slow
def test_a_sigstopped_replica_is_abandoned_within_the_request_timeout(tmp_path):
    """The replica in use hangs (SIGSTOP) instead of dying: the client abandons it after one request
    timeout, without waiting on a closing handshake, and the next fresh chunk comes from the other."""
    ports = [free_port(), free_port()]
    procs = [spawn(port, ENV, log=tmp_path / f"serve-{port}.log") for port in ports]
    try:
        for proc, port in zip(procs, ports, strict=True):
            connect_when_ready(proc, port).close()
        timeout_s = 1.0
        policy = RemotePolicy(
            [f"ws://127.0.0.1:{p}" for p in ports], request_timeout_s=timeout_s, health_interval_s=0.25, replica_seed=0
        )
        first = policy.url
        stopped = procs[ports.index(int(first.rsplit(":", 1)[1]))]
        stop_at: list[float] = []

        def at(k):
            if k == 100:
                stopped.send_signal(signal.SIGSTOP)
                stop_at.append(time.monotonic())

        with RealTimeController(policy, method="rtc", dt=0.01, min_execution_horizon=4) as ctrl:
            swaps = _drive(ctrl, 5.0, 0.01, at=at)
            health = ctrl.health
        after = [t for t in swaps if t > stop_at[0]]
        assert policy.url != first and policy.failovers >= 1
        assert after and after[0] - stop_at[0] < timeout_s + 1.0, (after[:1], stop_at)
        gaps = np.diff([stop_at[0], *after])
        assert gaps.max() < timeout_s + 1.0, gaps.max()  # and nothing hangs on the stopped one later
        assert not policy.healthy[first]  # the health checks saw it
        assert health.status == "ok"
        assert health.underruns < (timeout_s + 1.0) / 0.01, health.underruns  # held steps: one failover's worth
    finally:
        for proc in procs:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
            proc.communicate(timeout=30)


@pytest.mark.slow
def test_after_an_outage_longer_than_the_reconnect_window_the_same_controller_resumes(tmp_path):
    port = free_port()
    proc = spawn(port, ENV, log=tmp_path / "serve.log")
    connect_when_ready(proc, port).close()
    policy = RemotePolicy(f"ws://127.0.0.1:{port}", reconnect_timeout_s=1.0, request_timeout_s=5.0)
    ctrl = RealTimeController(policy, method="rtc", dt=0.01, min_execution_horizon=4)
    restarted = []
    try:
        with ctrl.start(np.float32(0.0)):
            assert len(_drive(ctrl, 1.0, 0.01)) >= 3
            proc.kill()
            proc.communicate(timeout=30)
            killed = time.monotonic()
            _drive(ctrl, 3.0, 0.01)  # three times the reconnect window: every try in it fails
            assert ctrl.health.status == "degraded" and ctrl.health.faults >= 1
            restarted.append(spawn(port, ENV, log=tmp_path / "serve.log"))
            swaps: list[float] = []
            deadline = time.monotonic() + 90  # the new process imports and warms up first
            while len(swaps) < 5 and time.monotonic() < deadline:
                swaps += _drive(ctrl, 0.5, 0.01)
            health = ctrl.health
        assert len(swaps) >= 5, "no fresh chunks after the server came back"
        assert health.status == "ok" and health.underruns > 0
        assert time.monotonic() - killed > 3.0
    finally:
        for p in [proc, *restarted]:
            p.kill()
            p.communicate(timeout=30)
