"""The paper's two schedules against values worked out by hand from eq. (5) and eq. (2)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rtc

# (d, s, H) -> schedule -> W, each entry computed by hand from eq. (5):
# c_i = (H - s - i) / (H - s - d + 1); exp: c (e^c - 1) / (e - 1); e.g. (2, 3, 8), i = 3: c = 1/2 -> 0.188770.
TABLE = {
    (2, 3, 8): {
        "exp": [1.0, 1.0, 0.487551, 0.188770, 0.041324, 0.0, 0.0, 0.0],
        "linear": [1.0, 1.0, 0.75, 0.5, 0.25, 0.0, 0.0, 0.0],
        "hard": [1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        "ones": [1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0],
    },
    (0, 1, 8): {
        "exp": [0.712349, 0.487551, 0.315812, 0.188770, 0.099298, 0.041324, 0.009686, 0.0],
        "linear": [0.875, 0.75, 0.625, 0.5, 0.375, 0.25, 0.125, 0.0],
        "hard": [0.0] * 8,
        "ones": [1.0] * 7 + [0.0],
    },
    (4, 4, 8): {sched: [1.0] * 4 + [0.0] * 4 for sched in rtc.SCHEDULES},
    (1, 2, 6): {
        "exp": [1.0, 0.487551, 0.188770, 0.041324, 0.0, 0.0],
        "linear": [1.0, 0.75, 0.5, 0.25, 0.0, 0.0],
        "hard": [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        "ones": [1.0, 1.0, 1.0, 1.0, 0.0, 0.0],
    },
    (3, 5, 16): {
        "exp": [1.0, 1.0, 1.0, 0.741012, 0.532600, 0.367706, 0.240198, 0.144750, 0.076746, 0.032183, 0.007599]
        + [0.0] * 5,
        "linear": [1.0, 1.0, 1.0] + [k / 9 for k in range(8, 0, -1)] + [0.0] * 5,
        "hard": [1.0] * 3 + [0.0] * 13,
        "ones": [1.0] * 11 + [0.0] * 5,
    },
}
CASES = [(args, sched, w) for args, by_sched in TABLE.items() for sched, w in by_sched.items()]


@pytest.mark.parametrize(("args", "schedule", "expected"), CASES)
def test_prefix_weights_match_hand_table(args, schedule, expected):
    d, s, h = args
    w = rtc.prefix_weights(d, s, h, schedule)
    assert w.shape == (h,)
    np.testing.assert_allclose(np.asarray(w), expected, atol=1e-6)


@pytest.mark.parametrize(("args", "schedule", "expected"), CASES)
def test_prefix_weights_traced_equal_concrete(args, schedule, expected):
    d, s, h = args
    traced = jax.jit(lambda d_, s_: rtc.prefix_weights(d_, s_, h, schedule))(jnp.int32(d), jnp.int32(s))
    assert isinstance(traced, jax.Array)
    np.testing.assert_allclose(np.asarray(traced), expected, atol=1e-6)


def test_prefix_weights_numpy_inputs_stay_numpy():
    assert isinstance(rtc.prefix_weights(1, 2, 8), np.ndarray)


@pytest.mark.parametrize(
    ("d", "s", "h", "match"),
    [
        (3, 2, 8, "max\\(1, d\\) <= s <= H - d"),  # s < d
        (2, 7, 8, "max\\(1, d\\) <= s <= H - d"),  # s > H - d
        (0, 0, 8, "1 <= s <= horizon"),
        (-1, 2, 8, "inference_delay"),
        (5, 5, 8, "inference_delay"),
        (0, 9, 8, "execution_horizon"),
    ],
)
def test_prefix_weights_rejects_invalid_d_s(d, s, h, match):
    with pytest.raises(ValueError, match=match):
        rtc.prefix_weights(d, s, h)


def test_prefix_weights_rejects_unknown_schedule():
    with pytest.raises(ValueError, match="schedule must be one of"):
        rtc.prefix_weights(1, 2, 8, "cosine")


def _paper_form(tau):
    """(1 - tau) / (tau * r^2), r^2 = (1 - tau)^2 / (tau^2 + (1 - tau)^2): eq. (2) as printed."""
    r2 = (1 - tau) ** 2 / (tau**2 + (1 - tau) ** 2)
    return (1 - tau) / (tau * r2)


@pytest.mark.parametrize(
    ("tau", "beta", "expected"),
    [
        (0.5, 5.0, 2.0),  # (0.25 + 0.25) / 0.25
        (0.2, 5.0, 4.25),  # (0.04 + 0.64) / 0.16
        (0.8, 5.0, 4.25),
        (0.6, 5.0, 0.52 / 0.24),
        (0.1, 5.0, 5.0),  # unclipped 9.11 -> clipped
        (0.1, 100.0, 0.82 / 0.09),
        (0.0, 5.0, 5.0),  # diverges at tau = 0: exactly beta
        (0.0, 0.0, 0.0),
        (1.0, 3.0, 3.0),
        (0.5, 1.0, 1.0),
    ],
)
def test_guidance_weight_values(tau, beta, expected):
    got = float(rtc.guidance_weight(tau, beta))
    assert math.isfinite(got)
    assert got == pytest.approx(expected, rel=1e-6)
    if 0 < tau < 1:
        assert got == pytest.approx(min(beta, _paper_form(tau)), rel=1e-6)


def test_guidance_weight_vectorised_and_traced():
    taus = jnp.linspace(0.0, 0.8, 5)
    got = jax.jit(lambda t, b: rtc.guidance_weight(t, b))(taus, 5.0)
    expected = [5.0] + [min(5.0, _paper_form(t)) for t in (0.2, 0.4, 0.6, 0.8)]
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-6)


@pytest.mark.parametrize("beta", [-1.0, float("inf"), float("nan")])
def test_guidance_weight_rejects_bad_beta(beta):
    with pytest.raises(ValueError, match="max_guidance_weight"):
        rtc.guidance_weight(0.5, beta)
