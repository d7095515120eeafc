"""The timeline both clocks read: inference cadence, ensemble weights and the executed action, by hand."""

import jax.numpy as jnp
import numpy as np
import pytest

from rtc.timeline import ensemble_weights, executed_action, first_start, inference_interval, min_interval


def test_the_cadence_of_switching_and_dense_ensembling():
    assert min_interval(False, 5) == 5 and min_interval(True, 5) == 1
    assert inference_interval(False, 3, 5) == 5  # s = max(d, s_min): every s
    assert inference_interval(True, 3, 5) == 3 and inference_interval(True, 0, 5) == 1  # dense: max(d, 1)
    assert first_start(False, 4) == 4 and first_start(True, 4) == 1
    assert int(inference_interval(True, jnp.int32(2), jnp.int32(6), xp=jnp)) == 2


def test_ensemble_weights_by_hand_in_both_array_libraries():
    # exp(-0.5 k) for k = 0, 1, 2, normalised: the oldest chunk weighs most
    np.testing.assert_allclose(ensemble_weights(np.arange(3), decay=0.5), [0.506480, 0.307196, 0.186324], atol=1e-6)
    live = jnp.array([True, False, True])
    w = ensemble_weights(jnp.array([0, 5, 1]), live, 0.5, xp=jnp)
    np.testing.assert_allclose(w, [1 / (1 + np.exp(-0.5)), 0.0, np.exp(-0.5) / (1 + np.exp(-0.5))], rtol=1e-6)
    assert float(ensemble_weights(jnp.zeros(2), jnp.zeros(2, bool), xp=jnp).sum()) == 0.0  # none live


@pytest.mark.parametrize("xp", [np, jnp], ids=["numpy", "jax"])
def test_the_executed_action_is_the_newest_live_plan_or_their_ensemble(xp):
    plans = xp.asarray([[[1.0], [2.0], [4.0]]])  # [N=1, K=3, A=1]: three chunks' plans for this step
    live = xp.asarray([True, True, False])  # the chunk started at 6 has not landed
    starts = xp.asarray([0, 3, 6])
    action, newest = executed_action(plans, live, starts, ensemble=False, xp=xp)
    assert int(newest) == 1 and float(action[0, 0]) == 2.0
    action, newest = executed_action(plans, live, starts, ensemble=True, decay=float(np.log(2)), xp=xp)
    assert int(newest) == 1 and float(action[0, 0]) == pytest.approx((1.0 * 1 + 2.0 * 0.5) / 1.5)  # weights 1, 1/2
    # buffer order is not age order (a ring buffer wraps): the age comes from the starts
    action, newest = executed_action(
        plans, xp.asarray([True, True, True]), xp.asarray([9, 3, 6]), ensemble=False, xp=xp
    )
    assert int(newest) == 0 and float(action[0, 0]) == 1.0
