"""The peer's long-chunk findings, checked on hand-made rows whose verdicts are known."""

import numpy as np

from rtc.bench import claims
from rtc.bench.findings import a2c2_floor, rtc_lead_shrinks, tied_delays, training_time_most_robust

N = 400


def _row(method, d, solved, task="catch", horizon=16):
    """A cell at s = max(1, d) whose first ``solved`` share of the N rollouts succeeded."""
    success = np.arange(N) < round(solved * N)
    return {
        "task": task,
        "method": method,
        "d": d,
        "s": max(1, d),
        "beta": 5.0,
        "rollouts": N,
        "outcomes": claims.outcomes_to_hex(success),
        "acc_max": 0.0,
        "acc_max_sd": 0.0,
    }


def test_a2c2_above_the_floor_at_every_delay_holds_and_one_delay_below_it_does_not():
    held = [_row("a2c2", d, 1.0) for d in (0, 4, 8)]
    assert a2c2_floor(held, 16).verdict == claims.HOLDS
    fell = [_row("a2c2", 0, 1.0), _row("a2c2", 8, 0.5)]
    result = a2c2_floor(fell, 16)
    assert result.verdict == claims.FAILS and "d=8: 0.500" in result.evidence
    assert a2c2_floor([_row("a2c2", 0, 0.9)], 16).verdict == claims.UNSURE  # the interval straddles 0.9
    assert a2c2_floor([_row("rtc", 0, 1.0)], 16).verdict == claims.NOT_RUN


def test_rtcs_lead_shrinking_with_the_chunk_length_is_read_from_both_lengths_rows():
    short = [_row(m, d, v, horizon=8) for d in (0, 1, 2) for m, v in (("rtc", 0.9), ("naive", 0.4))]
    long = [_row(m, d, v) for d in (0, 2, 4) for m, v in (("rtc", 0.6), ("naive", 0.5))]
    shrank = rtc_lead_shrinks(short, long, (8, 16))
    assert shrank.verdict == claims.HOLDS and "shrink +0.400" in shrank.evidence  # 0.5 -> 0.1
    assert (
        "at the delays both ran (d = 2): H = 8 +0.500 [" in shrank.evidence and ", H = 16 +0.100 [" in shrank.evidence
    )
    assert rtc_lead_shrinks(long, short, (16, 8)).verdict == claims.FAILS  # it grew
    assert rtc_lead_shrinks(short, [], (8, 16)).verdict == claims.NOT_RUN


def test_training_time_rtc_is_the_most_robust_only_if_every_other_method_drops_more():
    rows = [_row("training_time", 0, 0.9), _row("training_time", 8, 0.85)]
    rows += [_row("rtc", 0, 0.95), _row("rtc", 8, 0.4), _row("naive", 0, 0.95), _row("naive", 8, 0.2)]
    rows += [_row("synchronous", 0, 0.9), _row("synchronous", 8, 0.9)]  # left out: it pauses instead
    robust = training_time_most_robust(rows, 16)
    assert robust.verdict == claims.HOLDS and "rtc +0.500 [" in robust.evidence and "synchronous" not in robust.evidence
    rows += [_row("a2c2", 0, 0.95), _row("a2c2", 8, 0.95)]  # A2C2 does not drop at all
    assert training_time_most_robust(rows, 16).verdict == claims.FAILS


def test_delays_where_two_methods_ran_the_same_episodes_are_reported_per_task():
    rows = [_row(m, d, 0.6) for m in ("rtc", "naive") for d in (0, 8, 16)]  # the same outcomes everywhere
    rows = [r for r in rows if not (r["method"] == "rtc" and r["d"] == 0)] + [_row("rtc", 0, 0.7)]
    rows += [_row("rtc", 16, 0.6, task="obstacle"), _row("naive", 16, 0.5, task="obstacle")]
    assert tied_delays(rows) == {"catch": [8, 16]}
    # equal solve rates from different episodes are no tie
    flipped = _row("naive", 8, 0.6) | {"outcomes": claims.outcomes_to_hex(np.arange(N) >= N - round(0.6 * N))}
    rows = [r for r in rows if not (r["method"] == "naive" and r["d"] == 8 and r["task"] == "catch")] + [flipped]
    assert tied_delays(rows) == {"catch": [16]}
