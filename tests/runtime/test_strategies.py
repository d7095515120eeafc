"""Strategy registry, TE weights and the delay estimator against hand-computed values."""

import math

import numpy as np
import pytest

from rtc.methods import REGISTRY
from rtc.runtime import METHODS, Chunk, DelayEstimator, make_strategy, te_weights


def test_te_weights_hand_values():
    # exp(-0.5 k), k = 0 oldest: [1, 0.60653, 0.36788] / 1.97441
    np.testing.assert_allclose(te_weights(3, 0.5), [0.506480, 0.307196, 0.186324], atol=1e-6)
    np.testing.assert_allclose(te_weights(1, 0.5), [1.0])
    np.testing.assert_allclose(te_weights(4, 0.0), [0.25] * 4)


def test_te_action_is_weighted_mean_of_covering_chunks():
    te = make_strategy("te_sparse", ensemble_decay=math.log(2))  # weights 1, 1/2 -> 2/3, 1/3
    old = Chunk(0, 0, np.full((4, 1), 3.0))
    new = Chunk(1, 2, np.full((4, 1), 0.0))
    action, newest = te.action([old, new], 3)
    assert action[0] == pytest.approx(2.0)
    assert newest is new
    action, _ = te.action([old, new], 4)  # only the new chunk covers step 4
    assert action[0] == 0.0
    assert te.action([old, new], 6) is None


def test_every_method_gets_the_strategy_its_entry_describes():
    for m in METHODS:
        spec, strategy = REGISTRY[m], make_strategy(m)
        assert strategy.name == m
        assert strategy.blocking == (spec.execution == "synchronous")
        assert strategy.ensembles == (spec.execution == "ensemble")
        assert strategy.uses_prev_chunk == spec.uses_prev_chunk
    assert make_strategy("synchronous").blocking
    assert {m for m in METHODS if make_strategy(m).ensembles} == {"te_sparse", "te_dense"}
    with pytest.raises(ValueError, match="method must be one of"):
        make_strategy("rtc2")


def test_delay_estimator_window_max_and_quantile():
    est = DelayEstimator(buffer_size=3, initial_delay=2)
    assert est.estimate() == 2
    for d in (1, 5, 2):
        est.record(d)
    assert est.estimate() == 5
    est.record(1)  # 5 is still in the window (5, 2, 1)
    assert est.estimate() == 5
    est.record(1)  # window (2, 1, 1): the spike has left
    assert est.estimate() == 2
    q = DelayEstimator(buffer_size=10, statistic=0.5)
    for d in (1, 2, 3, 4, 10):
        q.record(d)
    assert q.estimate() == 3  # the median; ignores the outlier
    q.record(10)
    assert q.estimate() == 3  # 6 samples: ceil(0.5 * 6) = 3rd smallest


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"buffer_size": 0}, "delay_buffer_size"),
        ({"statistic": "mean"}, "delay_statistic"),
        ({"initial_delay": -1}, "initial_delay"),
    ],
)
def test_delay_estimator_rejects_bad_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DelayEstimator(**kwargs)
