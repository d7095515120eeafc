"""The mode measurements: one cloud has no gap, two separated clouds do; seeds that act alike agree."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.kinetix.modes import ModesConfig, chunk_modes, measure, modes_at, seed_disagreement
from rtc.kinetix.ppo import actor_mean, init_params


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


class Drift:
    """A tiny task behind the ``Task`` interface: the observation is the state, seed 0 of the
    experts drives it, every episode lasts 5 steps; the experts see the state as their features."""

    action_dim, obs_dim, max_steps = 2, 4, 5

    def __init__(self, expert_params):
        self.expert_params = expert_params
        self.num_experts = int(jax.tree.leaves(expert_params)[0].shape[0])

    def reset(self, key):
        x = jax.random.normal(key, (self.obs_dim,))
        return (x, jnp.int32(0)), x

    def step(self, key, state, action):
        x, t = state[0] + 0.1 * jnp.pad(action, (0, 2)), state[1] + 1
        return (x, t), x, t >= self.max_steps, jnp.array(False)

    def expert(self, key, state):
        return actor_mean(jax.tree.map(lambda p: p[0], self.expert_params), self.features(state))

    def features(self, state):
        return state[0]


def test_measure_reads_the_policys_modes_at_the_states_the_mixture_visits():
    seeds = [init_params(jax.random.key(k), Drift.obs_dim, Drift.action_dim, 8) for k in (0, 1)]
    task = Drift(jax.tree.map(lambda *p: jnp.stack(p), *seeds))
    cfg = ModesConfig(episodes=3, observations=6, draws=8)
    seen = []

    def unimodal(obs, noise):  # one cloud of spread 0.1 around a point that depends on the observation
        seen.append(obs)
        return 0.1 * noise + obs[:, :1, None]

    def bimodal(obs, noise):  # the sign of the noise's first entry picks one of two modes 2 apart
        return 0.1 * noise + jnp.sign(noise[:, :1, :1])

    one = measure(task, unimodal, 8, cfg)
    (obs,) = seen
    assert one["seeds"] == 2 and one["states"] == 3 * 5  # every step of the 3 episodes
    assert obs.shape == (6 * 8, 4) and jnp.all(obs[:8] == obs[0]) and not jnp.all(obs[8] == obs[0])
    assert one["chunk_modes"]["gap"] < 0.05
    np.testing.assert_allclose(one["chunk_modes"]["median_distance"], 0.1 * np.sqrt(2), rtol=0.2)
    assert one["seed_disagreement"]["mean_pair_distance"] > 0  # two random actors do not agree
    # at the same states, a policy with two modes, and one seed (nothing to disagree with)
    states = np.asarray(obs[::8]), np.zeros((6, 4))
    two = modes_at(task.expert_params, *states, bimodal, (8, 2), cfg, jax.random.key(1))
    assert two["chunk_modes"]["gap"] > 0.3
    single = jax.tree.map(lambda p: p[None], seeds[0])
    assert modes_at(single, *states, unimodal, (8, 2), cfg, jax.random.key(1))["seed_disagreement"] is None
    # the demonstrators alone (no policy trained): the same disagreement, no chunks
    calls = len(seen)
    alone = measure(task, None, 8, dataclasses.replace(cfg, measure_policy=False))
    assert alone["chunk_modes"] is None and "executed" not in alone and len(seen) == calls
    assert alone["seed_disagreement"] == one["seed_disagreement"]
    with pytest.raises(ValueError, match="draws must be >= 3"):
        ModesConfig(draws=2)
