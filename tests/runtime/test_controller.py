"""The threaded controller with fake slow policies: never blocks, tracks delay, fails loudly, closes."""

import contextlib
import threading
import time
import traceback

import numpy as np
import pytest

from rtc.runtime import InferenceFailed, LatencyInjected, RealTimeController

from .fakes import CountingPolicy


def _drive(ctrl, steps, dt):
    """A robot loop at period dt; returns per-call durations of get_action."""
    durations, next_tick = [], time.monotonic()
    for k in range(steps):
        t0 = time.monotonic()
        ctrl.get_action(np.array([k], dtype=np.float32))
        durations.append(time.monotonic() - t0)
        next_tick += dt
        time.sleep(max(0.0, next_tick - time.monotonic()))
    return np.array(durations)


def _until_fresh_chunks(ctrl, n, seconds=10.0):
    """Drive ``ctrl`` with good observations until ``n`` more chunks have swapped in (or the time
    is up); the inference count before, for the caller's assertion."""
    swapped, deadline = ctrl.inference_count, time.monotonic() + seconds
    while ctrl.inference_count < swapped + n and time.monotonic() < deadline:
        ctrl.get_action(np.ones(1))
        time.sleep(0.003)
    return swapped


def test_get_action_never_waits_for_a_slow_policy():
    policy = CountingPolicy(horizon=16, latency_s=0.05)
    with RealTimeController(policy, method="rtc", dt=0.005, min_execution_horizon=4) as ctrl:
        ctrl.get_action(np.zeros(1))  # warm-up: the only wait
        durations = _drive(ctrl, 80, 0.005)
    # inference takes 50 ms; a call that waited for it would take >= ~10x the bound below
    assert durations.max() < 0.02, durations.max()
    assert len(ctrl.inferences) >= 4
    assert ctrl.waits == 1


def test_delay_estimate_tracks_injected_latency():
    dt, latency = 0.01, 0.06
    policy = LatencyInjected(CountingPolicy(horizon=24), latency)
    ctrl = RealTimeController(policy, method="rtc", dt=dt, min_execution_horizon=2)
    ctrl.start(np.zeros(1))
    try:
        _drive(ctrl, 120, dt)
    finally:
        ctrl.close()
    recs = [r for r in ctrl.inferences if not r.warmup]
    observed = np.array([r.observed_delay for r in recs])
    expected = latency / dt
    assert len(recs) >= 5
    assert np.median(observed) == pytest.approx(expected, abs=2), observed
    # the window holds the last b = 10 observed delays, and each inference predicted the max of the
    # window as it stood when it began: before its own delay was added (comparing the last one with
    # the window after it failed on a loaded machine whenever the window's max had since dropped out)
    assert ctrl.delay_window == tuple(r.observed_delay for r in recs[-10:])
    assert recs[-1].predicted_delay == max(r.observed_delay for r in recs[:-1][-10:])
    # predicted and observed are both on record
    assert all(r.latency_s >= latency for r in recs)


def test_warmup_is_not_a_delay_sample():
    dt, warmup_s = 0.005, 0.3
    policy = CountingPolicy(horizon=16, latency_s=0.0, first_latency_s=warmup_s)
    with RealTimeController(policy, method="rtc", dt=dt, min_execution_horizon=4) as ctrl:
        # until a few inferences after the warm-up are on record: the first call waits out the
        # warm-up, so _drive's next 39 ticks are behind schedule and run back to back in a few ms,
        # which on a loaded machine can pass before the inference thread runs again
        deadline = time.monotonic() + 10.0
        while len(ctrl.inferences) < 4 and time.monotonic() < deadline:
            _drive(ctrl, 40, dt)
    recs = ctrl.inferences
    assert len(recs) >= 4, "the inference thread made no progress in 10 s"
    assert recs[0].warmup and not any(r.warmup for r in recs[1:])
    assert recs[0].latency_s >= warmup_s
    assert len(ctrl.delay_window) == min(10, len(recs) - 1)
    # the 300 ms warm-up is 60 steps; a loaded machine delays a zero-latency inference by a few
    # steps at most, so anything near 60 in the window could only be the warm-up
    assert max(ctrl.delay_window) < warmup_s / dt / 2, ctrl.delay_window


def test_underrun_holds_last_action_and_keeps_going():
    policy = CountingPolicy(horizon=4, action_dim=1, latency_s=0.08)
    with RealTimeController(policy, method="naive", dt=0.005, min_execution_horizon=2) as ctrl:
        _drive(ctrl, 60, 0.005)
        steps = ctrl.steps
    held = [s for s in steps if s.underrun]
    assert ctrl.underruns == len(held) > 0
    for s in held:
        assert s.action[0] == pytest.approx(policy.chunk(s.chunk_id)[-1, 0])  # last action, never zeros
    assert len({s.chunk_id for s in steps}) >= 2  # and later chunks still arrive


def test_a_fatal_inference_exception_surfaces_with_its_traceback():
    policy = CountingPolicy(horizon=8, fail_on=2)
    ctrl = RealTimeController(
        policy, method="rtc", dt=0.002, min_execution_horizon=2, fatal_errors=(ZeroDivisionError,)
    ).start(np.zeros(1))
    with pytest.raises(InferenceFailed, match="injected failure") as info:
        for _ in range(500):  # raises long before the loop ends
            ctrl.get_action(np.zeros(1))
            time.sleep(0.002)
    cause = info.value.__cause__
    assert isinstance(cause, ZeroDivisionError)
    frames = [f.name for f in traceback.extract_tb(cause.__traceback__)]
    assert "infer" in frames  # the original frame inside the policy
    lengths = set()
    for _ in range(1000):  # stays failed, and the traceback does not grow call after call
        with pytest.raises(InferenceFailed) as again:
            ctrl.get_action(np.zeros(1))
        lengths.add(len(traceback.extract_tb(again.value.__traceback__)))
        assert again.value.__cause__ is cause
    assert len(lengths) == 1 and len(traceback.extract_tb(cause.__traceback__)) < 20
    t0 = time.monotonic()
    ctrl.close()
    assert time.monotonic() - t0 < 1.0
    assert not any(t.name == "rtc-inference" and t.is_alive() for t in threading.enumerate())


def test_twenty_nan_observations_are_faults_the_same_controller_recovers_from(caplog):
    """A sensor glitch: 20 NaN observations in a row. Each inference started from one fails; the
    robot keeps getting actions (the rest of the chunk, then held), and fresh chunks resume from
    the first good observation on, without a new controller."""
    policy = CountingPolicy(horizon=8)
    ctrl = RealTimeController(policy, method="rtc", dt=0.002, min_execution_horizon=2).start(np.zeros(1))
    with ctrl, caplog.at_level("WARNING", logger="rtc.runtime"):
        for _ in range(20):
            assert ctrl.get_action(np.array([np.nan])).shape == (2,)
            time.sleep(0.003)
        assert ctrl.health.status == "degraded" and ctrl.health.faults >= 1
        assert "state contains NaN" in ctrl.health.last_fault
        swapped = _until_fresh_chunks(ctrl, 3)
        health = ctrl.health
    assert ctrl.inference_count >= swapped + 3, "no fresh chunks after the observations were good again"
    assert health.status == "ok" and health.consecutive_faults == 0 and health.faults >= 1
    assert any("inference failed (1 in a row)" in r.getMessage() for r in caplog.records)
    # a run of faults is logged at 1, 2, 4, 8, ... in a row, not once per attempt
    assert sum("inference failed" in r.getMessage() for r in caplog.records) <= 1 + health.faults.bit_length()


def test_a_nan_chunk_from_the_policy_is_a_fault_not_executed():
    class NanOnce(CountingPolicy):
        def chunk(self, n):
            return np.full((self.horizon, self.action_dim), np.nan) if n == 1 else super().chunk(n)

    policy = NanOnce(horizon=8)
    with RealTimeController(policy, method="rtc", dt=0.002, min_execution_horizon=2).start(np.zeros(1)) as ctrl:
        actions = [ctrl.get_action(np.zeros(1)) for _ in range(200) if time.sleep(0.002) is None]
        faults = ctrl.health.faults
    assert np.all(np.isfinite(actions)) and faults == 1
    assert 1 not in {s.chunk_id for s in ctrl.steps}  # chunk 1 (NaN) never ran


def test_the_fallback_runs_when_the_chunk_is_used_up_while_the_policy_fails():
    policy = CountingPolicy(horizon=8, fail_on=range(1, 10_000))
    safe = np.array([7.0, -7.0])
    ctrl = RealTimeController(policy, method="rtc", dt=0.002, min_execution_horizon=2, fallback=safe)
    with ctrl.start(np.zeros(1)):
        actions = [ctrl.get_action(np.zeros(1)) for _ in range(30) if time.sleep(0.005) is None]
        health = ctrl.health
    np.testing.assert_array_equal(actions[:8], policy.chunk(0))  # the only chunk runs to its end
    assert all(np.array_equal(a, safe) for a in actions[8:])  # then the safe action, every step
    assert health.underruns == 22 and health.status == "degraded" and health.steps_since_fresh_chunk == 30
    with pytest.raises(ValueError, match=r"fallback must be a finite action of shape \(2,\)"):
        RealTimeController(policy, fallback=np.zeros(3))


def test_a_forecast_that_fails_is_a_failed_inference_the_controller_recovers_from():
    """VLASH's forecast runs with the model, in the inference thread: one that raises (a bad
    frame) or returns NaN is a fault like a failed model call, never an exception in get_action."""
    threads = []

    def forecaster(obs, committed):
        threads.append(threading.current_thread().name)
        if obs[0] < 0:
            raise RuntimeError("joint state out of range")
        return obs * np.nan if obs[0] == 5 else obs + committed.sum()

    policy = CountingPolicy(horizon=8)
    ctrl = RealTimeController(policy, method="vlash", dt=0.002, min_execution_horizon=2, forecaster=forecaster)
    with ctrl.start(np.zeros(1)):
        for frame in [np.array([-1.0])] * 20 + [np.array([5.0])] * 20:
            assert np.all(np.isfinite(ctrl.get_action(frame)))
            time.sleep(0.003)
        health = ctrl.health
        swapped = _until_fresh_chunks(ctrl, 3)
        recovered = ctrl.health
    assert health.faults >= 2 and "NaN or inf" in health.last_fault
    assert all(name == "rtc-inference" for name in threads), set(threads)
    assert ctrl.inference_count >= swapped + 3 and recovered.status == "ok"
    assert all(np.isfinite(np.asarray(obs, float)).all() for obs, *_ in policy.calls)  # no NaN reached the model


def test_a_correction_that_fails_on_a_bad_frame_runs_the_uncorrected_action(caplog):
    """A2C2's head reads every step's observation on the robot's thread: a NaN frame (NaN
    correction) or one it raises on costs that step's correction, counted, never a NaN command."""

    def corrector(obs, base, index, delay):
        if obs[0] < 0:
            raise ValueError("observation out of range")
        return base + obs[0]

    policy = CountingPolicy(horizon=8)
    ctrl = RealTimeController(policy, method="a2c2", dt=0.002, min_execution_horizon=2, corrector=corrector)
    with ctrl.start(np.zeros(1)), caplog.at_level("WARNING", logger="rtc.runtime"):
        frames = [1.0] * 5 + [np.nan] * 10 + [-1.0] * 10 + [1.0] * 5
        actions = [ctrl.get_action(np.array([f])) for f in frames if time.sleep(0.002) is None]
        health = ctrl.health
    assert np.all(np.isfinite(actions))
    corrected = [(f, a, s) for f, a, s in zip(frames, actions, ctrl.steps, strict=True) if not s.underrun]
    assert health.step_faults == sum(not f > 0 for f, _, _ in corrected) > 0  # an underrun holds: no correction
    for frame, action, step in corrected:
        base = policy.chunk(step.chunk_id)[step.index]
        np.testing.assert_allclose(action, base + (frame if frame > 0 else 0.0))  # uncorrected on a bad frame
    assert sum("corrector failed" in r.getMessage() for r in caplog.records) <= 2 + (20).bit_length()


def test_a_fallback_function_that_fails_holds_the_last_action():
    policy = CountingPolicy(horizon=8, fail_on=range(1, 10_000))
    ctrl = RealTimeController(policy, method="rtc", dt=0.002, min_execution_horizon=2, fallback=lambda obs: 1 / 0)
    with ctrl.start(np.zeros(1)):
        actions = [ctrl.get_action(np.zeros(1)) for _ in range(20) if time.sleep(0.003) is None]
        health = ctrl.health
    assert all(np.array_equal(a, policy.chunk(0)[-1]) for a in actions[8:])
    assert health.step_faults == 12 and "ZeroDivisionError" in repr(ctrl._state.last_step_fault)


def test_close_never_hangs_on_a_stuck_policy():
    policy = CountingPolicy(horizon=8, latency_s=5.0)
    ctrl = RealTimeController(policy, method="rtc", dt=0.01, min_execution_horizon=2, close_timeout_s=0.2)
    ctrl.start()
    threading.Thread(target=lambda: _safe_get(ctrl), daemon=True).start()  # warm-up blocks in there
    time.sleep(0.05)
    t0 = time.monotonic()
    ctrl.close()
    assert time.monotonic() - t0 < 1.0


def _safe_get(ctrl):
    with contextlib.suppress(RuntimeError):
        ctrl.get_action(np.zeros(1))


def test_synchronous_waits_for_each_chunk():
    policy = CountingPolicy(horizon=8, latency_s=0.02)
    with RealTimeController(policy, method="synchronous", dt=0.001, min_execution_horizon=4) as ctrl:
        _drive(ctrl, 16, 0.001)
    idx = [(s.chunk_id, s.index) for s in ctrl.steps]
    assert idx == [(c, i) for c in range(4) for i in range(4)]
    assert ctrl.waits == 4
    assert all(r.observed_delay == 0 for r in ctrl.inferences)


def test_synchronous_non_blocking_returns_none_while_paused():
    policy = CountingPolicy(horizon=8, latency_s=0.05)
    with RealTimeController(policy, method="synchronous", dt=0.001, min_execution_horizon=4) as ctrl:
        assert ctrl.get_action(np.zeros(1)) is not None  # warm-up (blocking) + step 0
        got = [ctrl.get_action(np.zeros(1), block=False) for _ in range(3)]  # steps 1..3
        assert all(a is not None for a in got)
        assert ctrl.get_action(np.zeros(1), block=False) is None  # s = 4 ran: paused, the caller holds
        time.sleep(0.15)
        assert ctrl.get_action(np.zeros(1), block=False) is not None  # the next chunk has landed
    assert [s.chunk_id for s in ctrl.steps] == [0, 0, 0, 0, 1]


def test_thread_safe_get_action_from_two_threads():
    policy = CountingPolicy(horizon=16, latency_s=0.01)
    with RealTimeController(policy, method="rtc", dt=0.001, min_execution_horizon=4) as ctrl:
        ctrl.get_action(np.zeros(1))
        threads = [threading.Thread(target=_drive, args=(ctrl, 100, 0.001), daemon=True) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        steps = ctrl.steps
    assert [s.step for s in steps] == list(range(201))


def test_usage_errors_are_clear():
    policy = CountingPolicy(method="hard")
    with pytest.raises(ValueError, match="needs a policy built for 'rtc'"):
        RealTimeController(policy, method="rtc")
    ctrl = RealTimeController(CountingPolicy(), method="naive")
    with pytest.raises(RuntimeError, match="call start"):
        ctrl.get_action(np.zeros(1))
    with pytest.raises(ValueError, match="dt must be > 0"):
        RealTimeController(CountingPolicy(), dt=0)
    ctrl.start(np.zeros(1))
    ctrl.close()
    with pytest.raises(RuntimeError, match="closed"):
        ctrl.get_action(np.zeros(1))


def test_records_are_bounded_and_cheap_to_read():
    policy = CountingPolicy(horizon=8)
    with RealTimeController(policy, method="naive", dt=0.001, min_execution_horizon=2, history=50) as ctrl:
        for _ in range(400):
            ctrl.get_action(np.zeros(1))
    assert len(ctrl.steps) == 50 and ctrl.step_count == 400
    assert ctrl.steps[-1].step == 399  # the newest kept, the oldest dropped
    assert len(ctrl.inferences) <= 50 and ctrl.inference_count >= len(ctrl.inferences)
    with pytest.raises(ValueError, match="history must be >= 1"):
        RealTimeController(policy, method="naive", history=0)
