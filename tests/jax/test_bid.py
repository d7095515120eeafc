"""Bidirectional decoding: selection rule checked against a brute-force NumPy computation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rtc
from rtc.jax import sample_bid, sample_flow
from rtc.jax.bid import forward_loss
from rtc.models.analytic import NonlinearField

H, A, OBS, B, N = 8, 2, 3, 4, 6


@pytest.fixture(scope="module")
def setup():
    strong = NonlinearField.random(0, H, A, OBS)
    weak = NonlinearField.random(1, H, A, OBS)
    k = jax.random.split(jax.random.key(0), 3)
    obs = jax.random.normal(k[0], (B, OBS))
    noise = jax.random.normal(k[1], (N, B, H, A))
    prev = jax.random.normal(k[2], (B, H, A))
    return strong, weak, obs, noise, prev


def _candidates(field, obs, noise):
    return np.stack([np.asarray(sample_flow(field, obs, noise[j], 5)) for j in range(noise.shape[0])])


def _backward(c, prev, w):
    return (np.linalg.norm(c - prev[None], axis=-1) * w).sum(-1)  # [N, B]


def test_backward_only_picks_most_coherent(setup):
    strong, _, obs, noise, prev = setup
    cands = _candidates(strong, obs, noise)
    w = rtc.prefix_weights(2, 3, H)
    best = _backward(cands, np.asarray(prev), w).argmin(0)
    got = sample_bid(strong, obs, noise, prev, 2, 3, 5)
    np.testing.assert_allclose(got, cands[best, np.arange(B)], atol=1e-5)


def test_forward_contrast_with_weak_policy(setup):
    strong, weak, obs, noise, prev = setup
    k = 2
    s_c, w_c = _candidates(strong, obs, noise), _candidates(weak, obs, noise)
    w = rtc.prefix_weights(2, 3, H)
    p = np.asarray(prev)
    bwd_s, bwd_w = _backward(s_c, p, w), _backward(w_c, p, w)
    total = bwd_s.copy()
    for b in range(B):
        pos = s_c[np.argsort(bwd_s[:, b])[:k], b]
        neg = w_c[np.argsort(bwd_w[:, b])[:k], b]
        for j in range(N):
            # the official bid_action: summed over the K positives and negatives, divided by N
            dpos = np.sum([np.linalg.norm(s_c[j, b] - q, axis=-1).sum() for q in pos])
            dneg = np.sum([np.linalg.norm(s_c[j, b] - q, axis=-1).sum() for q in neg])
            total[j, b] += (dpos - dneg) / N
    best = total.argmin(0)
    got = sample_bid(strong, obs, noise, prev, 2, 3, 5, mode_size=k, weak_velocity_fn=weak)
    np.testing.assert_allclose(got, s_c[best, np.arange(B)], atol=1e-5)
    # The contrast term changes the choice somewhere, or this test would not test it.
    assert not np.array_equal(best, bwd_s.argmin(0))


def test_the_forward_contrast_is_summed_over_k_and_divided_by_n():
    """Hand-computed: N = 3 candidates, K = 2, one step of one action dimension."""
    strong = jnp.array([0.0, 2.0, 4.0]).reshape(3, 1, 1, 1)
    weak = jnp.array([1.0, 3.0, 10.0]).reshape(3, 1, 1, 1)
    strong_bwd = jnp.array([[0.1], [0.2], [0.9]])  # positives: strong 0 and 2
    weak_bwd = jnp.array([[0.5], [0.1], [0.7]])  # negatives: weak 3 and 1
    # candidate 0: (|0-0| + |0-2|) - (|0-3| + |0-1|) = -2; candidate 1: 2 - 2; candidate 2: 6 - 4
    got = forward_loss(strong, weak, strong_bwd, weak_bwd, 2)
    np.testing.assert_allclose(np.asarray(got)[:, 0], [-2 / 3, 0.0, 2 / 3], rtol=1e-6)


def test_bid_keeps_the_previous_mode_more_than_chance(scenario):
    sc = scenario
    noise = jax.random.normal(jax.random.key(5), (16, *sc.prev_chunk.shape))
    chunks = jax.jit(lambda n: sample_bid(sc.field, sc.obs, n, sc.prev_chunk, sc.d, sc.s, 5))(noise)
    assert float(jnp.mean(sc.field.mode_of(sc.obs, chunks) == sc.prev_mode)) > 0.6


def test_bid_traced_delay(setup):
    strong, _, obs, noise, prev = setup
    traced = jax.jit(lambda d: sample_bid(strong, obs, noise, prev, d, 3, 5))(jnp.int32(1))
    np.testing.assert_allclose(traced, sample_bid(strong, obs, noise, prev, 1, 3, 5), atol=1e-5)


def test_bid_rejects_bad_arguments(setup):
    strong, weak, obs, noise, prev = setup
    with pytest.raises(ValueError, match="mode_size must satisfy"):
        sample_bid(strong, obs, noise, prev, 2, 3, 5, mode_size=N + 1, weak_velocity_fn=weak)
    with pytest.raises(ValueError, match="noise must be 4-D"):
        sample_bid(strong, obs, noise[0], prev, 2, 3, 5)
    with pytest.raises(ValueError, match="prev_chunk must have shape"):
        sample_bid(strong, obs, noise, prev[:, :4], 2, 3, 5)
    with pytest.raises(ValueError, match="max\\(1, d\\) <= s <= H - d"):
        sample_bid(strong, obs, noise, prev, 3, 2, 5)
