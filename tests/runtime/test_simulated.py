"""Deterministic timelines on the simulated clock: exactly which action runs at each step."""

import numpy as np
import pytest

from rtc.runtime import simulate

from .fakes import CountingPolicy


def _timeline(run):
    return [(s.chunk_id, s.index) for s in run.steps]


def _run(method="rtc", horizon=8, d=2, s_min=3, steps=14, **kw):
    policy = CountingPolicy(horizon=horizon)
    return policy, simulate(policy, method, 0, lambda a: 0, steps, d, s_min, **kw)


def test_paper_protocol_first_d_from_previous_then_new():
    # H = 8, d = 2, s = 3: inference starts every 3 steps and arrives 2 steps later.
    _, run = _run(d=2, s_min=3, steps=12)
    assert _timeline(run)[:11] == [
        (0, 0),
        (0, 1),
        (0, 2),
        (0, 3),
        (0, 4),  # warm-up chunk; inference 1 starts at step 3
        (1, 2),
        (1, 3),
        (1, 4),  # chunk 1 from its index d = 2
        (2, 2),
        (2, 3),
        (2, 4),
    ]
    starts = [r.start_step for r in run.inferences[1:]]
    assert starts == [3, 6, 9]
    assert all(r.observed_delay == 2 and r.predicted_delay == 2 for r in run.inferences[1:])
    assert all(r.execution_horizon == 3 and r.inference_delay == 2 for r in run.inferences[1:])
    assert run.underruns == 0 and run.pause_ticks == 0 and run.ticks == 12


def test_zero_delay_executes_first_s_of_each_chunk():
    _, run = _run(d=0, s_min=3, steps=9)
    assert _timeline(run) == [(c, i) for c in range(3) for i in range(3)]


def test_execution_horizon_grows_to_the_delay():
    """s = max(d, s_min): with d = 4 > s_min = 2 the next inference starts as soon as one lands."""
    _, run = _run(d=4, s_min=2, steps=15)
    assert [r.start_step for r in run.inferences[1:]] == [2, 6, 10]
    assert [r.execution_horizon for r in run.inferences[1:]] == [4, 4, 4]  # s >= d is enforced
    assert _timeline(run)[:10] == [(0, i) for i in range(6)] + [(1, 4), (1, 5), (1, 6), (1, 7)]
    assert _timeline(run)[10] == (2, 4)


@pytest.mark.parametrize(("d", "s_min"), [(0, 1), (1, 1), (1, 4), (2, 2), (3, 5), (4, 4)])
def test_each_chunk_runs_exactly_s_actions_after_its_delay(d, s_min):
    _, run = _run(d=d, s_min=s_min, steps=40)
    s = max(d, s_min)
    by_chunk = {}
    for cid, idx in _timeline(run):
        by_chunk.setdefault(cid, []).append(idx)
    for cid in list(by_chunk)[1:-1]:  # whole chunks only
        assert by_chunk[cid] == list(range(d, d + s)), (cid, by_chunk[cid])


def test_policy_sees_the_rest_of_the_current_chunk():
    policy, _ = _run(d=2, s_min=3, steps=11)
    _obs, prev, d, s = policy.calls[1]
    chunk0 = policy.chunk(0)
    np.testing.assert_allclose(prev[:5], chunk0[3:])  # index 0 of the new chunk = step 3
    np.testing.assert_allclose(prev[5:], np.repeat(chunk0[-1:], 3, axis=0))  # padding
    assert (d, s) == (2, 3)
    assert policy.calls[0][1] is None  # warm-up: nothing to continue


def test_naive_and_te_do_not_see_previous_chunk():
    for method in ("naive", "te_sparse", "te_dense", "synchronous"):
        policy, _ = _run(method=method, steps=10)
        assert all(call[1] is None for call in policy.calls), method


def test_underrun_holds_the_last_action_and_counts():
    # d = 6 with H = 8, s_min = 4: the chunk runs out two steps before the next one lands.
    policy, run = _run(d=6, s_min=4, steps=14, horizon=8)
    held = [s for s in run.steps if s.underrun]
    assert run.underruns == len(held) > 0
    chunk0_last = policy.chunk(0)[-1]
    np.testing.assert_allclose(run.steps[8].action, chunk0_last)
    assert run.steps[8].underrun and run.steps[9].underrun
    assert not np.any(np.all(run.actions == 0, axis=-1))  # never zeros
    # The predicted delay is clamped so that the frozen prefix fits into what is left.
    assert all(r.inference_delay <= 4 for r in run.inferences)


def test_synchronous_pauses_the_world():
    _policy, run = _run(method="synchronous", d=3, s_min=4, steps=12)
    assert _timeline(run) == [(c, i) for c in range(3) for i in range(4)]
    assert run.pause_ticks == 3 * 2  # two inferences after warm-up, 3 ticks each
    assert run.ticks == 12 + 6
    assert all(r.observed_delay == 0 for r in run.inferences)


def test_varying_delays_feed_the_estimator():
    delays = {3: 1, 6: 3, 9: 1, 12: 1}
    policy = CountingPolicy(horizon=8)
    run = simulate(policy, "rtc", 0, lambda a: 0, 20, lambda step: delays.get(step, 1), 3, delay_buffer_size=2)
    predicted = [(r.start_step, r.predicted_delay, r.observed_delay) for r in run.inferences[1:]]
    # max over the last 2 observed delays
    assert predicted[:4] == [(3, 1, 1), (6, 1, 3), (9, 3, 1), (12, 3, 1)]
    assert predicted[4][1] == 1


def test_te_dense_ensembles_overlapping_chunks():
    policy, run = _run(method="te_dense", d=1, s_min=3, steps=8, ensemble_decay=0.5)
    w = np.exp(-0.5 * np.arange(3))
    # step 3: chunks 0 (index 3), 1 (start 1, index 2), 2 (start 2, index 1) have arrived
    step = run.steps[3]
    live = [policy.chunk(0)[3], policy.chunk(1)[2], policy.chunk(2)[1]]
    np.testing.assert_allclose(step.action, np.average(live, axis=0, weights=w))


def test_invalid_min_execution_horizon():
    with pytest.raises(ValueError, match="min_execution_horizon"):
        _run(s_min=0)
    with pytest.raises(ValueError, match="min_execution_horizon"):
        _run(s_min=9)
    with pytest.raises(ValueError, match="method must be one of"):
        _run(method="fast")


def test_vlash_starts_each_inference_from_the_forecast_over_the_committed_prefix():
    """The policy sees what the forecaster made of (the observation, the d actions committed
    during the delay); the warm-up, with nothing committed, sees the observation itself."""
    seen = []

    def forecaster(obs, committed):
        seen.append(committed.copy())
        return obs + 1000.0 + committed.sum()

    policy, run = _run(method="vlash", d=2, s_min=3, steps=11, forecaster=forecaster)
    assert policy.calls[0][0] == 0  # warm-up: the observation as seen
    _obs, prev, d, _s = policy.calls[1]
    np.testing.assert_allclose(seen[0], prev[:d])
    np.testing.assert_allclose(seen[0], policy.chunk(0)[3:5])  # the 2 actions executed while it infers
    assert _obs == 1000.0 + seen[0].sum()
    assert [r.inference_delay for r in run.inferences[1:]] == [2, 2]


def test_vlash_needs_a_forecaster_and_no_other_method_takes_one():
    with pytest.raises(ValueError, match="method 'vlash' needs a forecaster"):
        _run(method="vlash")
    with pytest.raises(ValueError, match="method 'rtc' conditions on the observation as seen"):
        _run(method="rtc", forecaster=lambda obs, committed: obs)
