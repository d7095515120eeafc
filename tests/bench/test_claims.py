"""The claim checks: verdicts against hand-computed intervals, pairing, and a known-better method
told from a known-worse one."""

import math

import numpy as np
import pytest

from rtc.bench import claims
from rtc.bench.claims import FAILS, HOLDS, NOT_RUN, UNSURE, Estimate, Outcomes, outcomes_from_hex, outcomes_to_hex


def test_outcomes_round_trip_through_hex():
    rng = np.random.default_rng(0)
    for n in (1, 7, 8, 9, 512):
        x = rng.random(n) < 0.4
        text = outcomes_to_hex(x)
        assert len(text) == 2 * math.ceil(n / 8)
        np.testing.assert_array_equal(outcomes_from_hex(text, n), x.astype(float))
    with pytest.raises(ValueError, match="expected 20"):
        outcomes_from_hex(outcomes_to_hex(np.ones(8, bool)), 20)


def test_paired_interval_by_hand():
    # differences 1, 0, 0, 1: mean 0.5, sd (ddof 1) = sqrt(1/3), se = sqrt(1/3) / 2
    e = claims.paired([np.array([1.0, 0.0, 0.0, 1.0])])
    half = 1.959963984540054 * math.sqrt(1 / 3) / 2
    assert e.mean == 0.5
    np.testing.assert_allclose([e.low, e.high], [0.5 - half, 0.5 + half])
    # two tasks weigh the same: means 0.5 and 0.0, se combined as sqrt(se1^2 + se2^2) / 2
    e2 = claims.paired([np.array([1.0, 0.0, 0.0, 1.0]), np.zeros(4)])
    assert e2.mean == 0.25
    np.testing.assert_allclose(e2.high - e2.mean, half / 2)


@pytest.mark.parametrize(
    ("kind", "low", "high", "expected"),
    [
        ("ahead", 0.01, 0.2, HOLDS),
        ("ahead", -0.1, 0.04, FAILS),  # no advantage of 0.05 or more is possible
        ("ahead", -0.1, 0.2, UNSURE),
        ("not_worse", -0.04, 0.1, HOLDS),
        ("not_worse", -0.2, -0.01, FAILS),
        ("not_worse", -0.2, 0.1, UNSURE),
        ("no_gain", -0.3, 0.04, HOLDS),
        ("no_gain", 0.01, 0.3, FAILS),
        ("no_gain", -0.1, 0.2, UNSURE),
        ("equal", -0.04, 0.04, HOLDS),
        ("equal", 0.01, 0.04, HOLDS),  # a difference too small to matter
        ("equal", 0.03, 0.2, FAILS),
        ("equal", -0.1, 0.04, UNSURE),
    ],
)
def test_verdicts(kind, low, high, expected):
    assert claims.verdict(kind, Estimate((low + high) / 2, low, high)) == expected


def test_combine():
    assert claims.combine([HOLDS, HOLDS]) == HOLDS
    assert claims.combine([HOLDS, UNSURE]) == UNSURE
    assert claims.combine([UNSURE, FAILS, HOLDS]) == FAILS
    assert claims.combine([]) == NOT_RUN


def _rows(rates: dict[tuple[str, int], float], n: int = 512, task: str = "t", seed: int = 0, beta: float = 5.0):
    """Rows whose rollouts share one uniform draw per rollout index (paired, as the engine's are)."""
    u = np.random.default_rng(seed).random(n)
    out = []
    for (method, d), rate in rates.items():
        success = u < rate
        out.append(
            {
                "task": task,
                "method": method,
                "d": d,
                "s": max(1, d),
                "beta": beta,
                "rollouts": n,
                "acc_max": 1.0,
                "acc_max_sd": 0.1,
                "outcomes": outcomes_to_hex(success),
            }
        )
    return out


def test_claim_a_tells_a_better_method_from_a_worse_one():
    better = {("naive", d): 0.9 - 0.15 * d for d in range(5)} | {("rtc", d): 0.9 - 0.05 * d for d in range(5)}
    res = claims.claim_a(Outcomes(_rows(better)), ["t"])
    assert res.verdict == HOLDS, res
    # the same numbers with the roles swapped: RTC behind naive at d >= 1
    worse = {(("naive" if m == "rtc" else "rtc"), d): r for (m, d), r in better.items()}
    res = claims.claim_a(Outcomes(_rows(worse)), ["t"])
    assert res.verdict == FAILS
    # pairing: a 3-point gap at d = 1 is resolved as "ahead" only because the rollouts are paired
    # (independent 512-rollout rates would have an interval of about +-0.06)
    close = {("naive", 1): 0.50, ("rtc", 1): 0.53}
    part = claims.claim_a(Outcomes(_rows(close)), ["t"]).parts[0]
    assert part.estimate.low > 0 and part.verdict == HOLDS


def test_claim_b_slope_and_missing_methods():
    grows = {("naive", d): 0.9 - 0.2 * d for d in range(5)} | {("rtc", d): 0.9 - 0.05 * d for d in range(5)}
    res = claims.claim_b(Outcomes(_rows(grows)), ["t"])
    assert res.verdict == HOLDS
    np.testing.assert_allclose(res.parts[0].estimate.mean, 0.15, atol=0.01)
    assert claims.claim_d(Outcomes(_rows(grows)), ["t"]).verdict == NOT_RUN  # no BID run


def test_claim_g_reads_the_beta_sweep_and_acceleration():
    rows = _rows({("rtc", d): 0.7 for d in range(3)})
    high = _rows({("rtc", d): 0.7 for d in range(3)}, beta=20.0)
    for r in high:
        r["acc_max"] = 1.5  # 0.5 above beta = 5, se per cell 0.1 * sqrt(2 / 512)
    res = claims.claim_g(Outcomes(rows + high), ["t"])
    assert res.verdict == HOLDS and len(res.parts) == 2
    np.testing.assert_allclose(res.parts[1].estimate.mean, 0.5)


def test_control_claim_equality():
    same = {("naive", d): 0.8 for d in range(3)} | {("rtc", d): 0.8 for d in range(3)}
    assert claims.claim_control(Outcomes(_rows(same)), ["t"]).verdict == HOLDS
    apart = {("naive", d): 0.5 for d in range(3)} | {("rtc", d): 0.8 for d in range(3)}
    assert claims.claim_control(Outcomes(_rows(apart)), ["t"]).verdict == FAILS
