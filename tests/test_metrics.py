"""Smoothness metrics against hand-computed finite differences."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from rtc.metrics import episode_metrics, smoothness
from rtc.runtime.execution import StepRecord


def test_smoothness_hand_values():
    # 1-D positions 0, 1, 4, 9: velocity 1, 3, 5; acceleration 2, 2; jerk 0
    m = smoothness(np.array([[0.0], [1.0], [4.0], [9.0]]), dt=1.0)
    assert m["vel_max"] == 5.0
    assert m["vel_rms"] == pytest.approx(math.sqrt((1 + 9 + 25) / 3))
    assert m["acc_max"] == 2.0 and m["acc_rms"] == pytest.approx(2.0)
    assert m["jerk_max"] == 0.0
    m2 = smoothness(np.array([[0.0], [1.0], [4.0], [9.0]]), dt=0.5)
    assert m2["vel_max"] == 10.0 and m2["acc_max"] == 8.0


def test_smoothness_norm_over_action_dims_and_batch_and_jax():
    a = np.array([[[0.0, 0.0], [3.0, 4.0]], [[0.0, 0.0], [0.0, 1.0]]])  # [2, T=2, A=2]
    m = smoothness(a)
    np.testing.assert_allclose(m["vel_max"], [5.0, 1.0])
    np.testing.assert_allclose(m["acc_max"], [0.0, 0.0])  # too short: 0
    mj = smoothness(jnp.asarray(a))
    np.testing.assert_allclose(np.asarray(mj["vel_max"]), [5.0, 1.0])


def test_episode_metrics_counts_jumps_and_underruns():
    def rec(step, a, jump=math.nan, underrun=False):
        return StepRecord(step, 0.0, np.array([a]), 0, step, 0, 1, underrun, jump)

    steps = [rec(0, 0.0), rec(1, 1.0, jump=0.5), rec(2, 1.0, underrun=True), rec(3, 2.0, jump=1.5)]
    m = episode_metrics(steps, pauses=2)
    assert m["jump_max"] == 1.5 and m["jump_mean"] == 1.0 and m["switches"] == 2
    assert m["underruns"] == 1 and m["pauses"] == 2
    with pytest.raises(ValueError, match="empty"):
        episode_metrics([])
    with pytest.raises(ValueError, match="dt must be > 0"):
        smoothness(np.zeros((3, 1)), dt=0)


def test_the_online_accumulator_is_the_batch_definition():
    """The engine's one-step-at-a-time form gives ``smoothness`` of each rollout's executed prefix."""
    from rtc.metrics import Smoothness

    rng = np.random.default_rng(3)
    actions = rng.normal(size=(4, 12, 2))  # [batch, T, A]
    lengths = np.array([12, 7, 3, 1])  # rollouts that stopped early: their later steps are not counted
    acc = Smoothness.init(4, 2)
    for t in range(12):
        acc = acc.update(actions[:, t], t, t < lengths)
    online = acc.result()
    for b, n in enumerate(lengths):
        batch = smoothness(actions[b, :n])
        for k, v in batch.items():
            assert online[k][b] == pytest.approx(float(v), rel=1e-9, abs=1e-12), (b, k)
