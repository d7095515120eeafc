"""The mode measurements: one cloud has no gap, two separated clouds do; seeds that act alike agree."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.kinetix.modes import chunk_modes, seed_disagreement
from rtc.kinetix.ppo import init_params


def test_two_separated_modes_have_a_gap_and_one_cloud_has_none():
    rng = np.random.default_rng(0)
    one = rng.normal(0.0, 0.1, (4, 32, 8, 6))
    two = one + np.where(rng.random((4, 32, 1, 1)) < 0.5, 1.0, -1.0)  # +-1 around the same noise
    unimodal, bimodal = chunk_modes(jnp.asarray(one)), chunk_modes(jnp.asarray(two))
    assert unimodal["gap"] < 0.02
    assert 0.35 < bimodal["gap"] < 0.65  # about half the pairs lie across
    assert bimodal["mean_distance"] > 5 * unimodal["mean_distance"]
    with pytest.raises(ValueError, match="at least 3 chunks"):
        chunk_modes(jnp.zeros((2, 2, 8, 6)))
    with pytest.raises(ValueError, match="far must be > 1"):
        chunk_modes(jnp.asarray(one), far=1.0)


def test_seeds_disagree_by_how_far_apart_their_actions_are():
    one = init_params(jax.random.key(0), 4, 2, 8)
    shifted = jax.tree.map(jnp.copy, one)
    shifted["actor"][-1]["b"] = shifted["actor"][-1]["b"] + jnp.array([0.3, 0.4])  # actions moved by 0.5
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, a, b]), one, shifted)
    features = jax.random.normal(jax.random.key(1), (50, 4))
    out = seed_disagreement(stacked, features)
    np.testing.assert_allclose(out["max_pair_distance"], 0.5, rtol=1e-5)
    np.testing.assert_allclose(out["mean_pair_distance"], 2 * 0.5 / 3, rtol=1e-5)  # pairs (0,1) agree
    np.testing.assert_allclose(out["sampling_std_norm"], np.linalg.norm(np.exp([-0.5, -0.5])), rtol=1e-5)
    with pytest.raises(ValueError, match="at least 2 seeds"):
        seed_disagreement(jax.tree.map(lambda p: p[:1], stacked), features)
