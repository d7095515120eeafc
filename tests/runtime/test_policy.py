"""The velocity-field adapter and latency injection, closed loop on the analytic obstacle course."""

import numpy as np
import pytest

from rtc.metrics import episode_metrics
from rtc.models.analytic import obstacle_field
from rtc.runtime import LatencyInjected, VelocityPolicy, simulate

H = 16


def _closed_loop(method, d=3, s_min=4, steps=24, policy=None):
    """One episode through the obstacle (phase 0 .. steps): the policy sees the phase."""
    policy = policy or VelocityPolicy(obstacle_field(H), H, 2, method=method if method != "naive" else "naive", seed=1)
    run = simulate(policy, method, np.float32(0.0), _advance_phase(), steps, d, s_min)
    return policy, run


def _advance_phase():
    phase = {"t": 0.0}

    def step(action):
        phase["t"] += 1.0
        return np.float32(phase["t"])

    return step


def test_velocity_policy_shapes_and_determinism():
    a = VelocityPolicy(obstacle_field(H), H, 2, seed=3).infer(np.float32(0.0), None, 0, H)
    b = VelocityPolicy(obstacle_field(H), H, 2, seed=3).infer(np.float32(0.0), None, 0, H)
    assert a.shape == (H, 2) and isinstance(a, np.ndarray)
    np.testing.assert_array_equal(a, b)


def test_rtc_closed_loop_is_smoother_than_naive():
    """8 episodes through the obstacle each: RTC continues the executing chunk, naive jumps between
    modes, hard masking sits in between (measured: mean jump 0.42 naive, 0.17 hard, 0.06 rtc)."""
    jumps = {}
    for method in ("naive", "rtc", "hard", "bid"):
        policy = VelocityPolicy(obstacle_field(H), H, 2, method=method, seed=0)
        per_episode = [episode_metrics(_closed_loop(method, policy=policy)[1].steps)["jump_mean"] for _ in range(8)]
        jumps[method] = float(np.mean(per_episode))
    assert jumps["rtc"] < 0.3 * jumps["naive"], jumps
    assert jumps["rtc"] < 0.7 * jumps["hard"], jumps
    assert jumps["bid"] < 0.3 * jumps["naive"], jumps


@pytest.mark.slow
def test_every_method_runs_with_delays_beyond_h_over_2():
    for method in ("rtc", "hard", "linear", "inpaint", "bid"):
        _, run = _closed_loop(method, d=9, s_min=2, steps=30)  # d > H / 2: clamped, never invalid
        assert np.all(np.isfinite(run.actions))
        assert all(r.inference_delay <= H // 2 for r in run.inferences)


def test_unknown_policy_method():
    with pytest.raises(ValueError, match="method must be one of"):
        VelocityPolicy(obstacle_field(H), H, 2, method="te_dense")


def test_latency_injection_fixed_and_random():
    slept = []

    class Instant:
        horizon, action_dim = 4, 1

        def infer(self, obs, prev, d, s):
            return np.zeros((4, 1))

    fixed = LatencyInjected(Instant(), 0.1, sleep=slept.append)
    fixed.infer(None, None, 0, 4)
    drawn = LatencyInjected(Instant(), lambda rng: rng.uniform(0.2, 0.3), seed=0, sleep=slept.append)
    for _ in range(20):
        drawn.infer(None, None, 0, 4)
    assert slept[0] == 0.1
    assert all(0.2 <= x <= 0.3 for x in slept[1:]) and len(set(slept[1:])) == 20
    with pytest.raises(ValueError, match="extra_latency_s"):
        LatencyInjected(Instant(), -1.0)


def test_runtime_imports_without_jax_or_the_developer_tooling():
    """A robot computer runs the controller against a remote policy with NumPy alone, and loads
    none of the developer tooling shipped in the package (the page generator, the timers, the
    test helpers)."""
    import subprocess
    import sys

    robot_side = "rtc.runtime, rtc.metrics, rtc.action_space, rtc.runtime.forecast, rtc.serving.client"
    tooling = ["jax", "rtc.dev", "rtc.testing"]
    code = f"import sys, {robot_side}; loaded = [m for m in {tooling!r} if m in sys.modules]; assert not loaded, loaded"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("method", ["naive", "rtc", "bid"])
def test_a_batch_equals_one_call_per_request_for_the_same_noise(method):
    """``infer_batch`` draws each request's noise as that many ``infer`` calls would, and each
    request keeps its own delay and execution horizon (5 requests: padded to 8)."""
    field = obstacle_field(H)
    one, many = (VelocityPolicy(field, H, 2, method=method, seed=3, bid_samples=4) for _ in range(2))
    prev = VelocityPolicy(field, H, 2, method="naive").infer(np.float32(0.0), None, 0, H)
    obs = [np.float32(i) for i in range(5)]
    ds, ss = [1, 2, 3, 0, 4], [1, 3, 5, 2, 6]
    sequential = np.stack([one.infer(o, prev, d, s) for o, d, s in zip(obs, ds, ss, strict=True)])
    np.testing.assert_allclose(many.infer_batch(obs, [prev] * 5, ds, ss), sequential, atol=1e-5)
    first = np.stack([one.infer(o, None, 0, H) for o in obs[:3]])
    np.testing.assert_allclose(many.infer_batch(obs[:3], None, [0] * 3, [H] * 3), first, atol=1e-5)
