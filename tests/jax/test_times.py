"""Factored flow times: who gets them, and that samplers and the loss do not change by them."""

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.jax import sample_flow, sample_rtc, sample_training_time, training_time_loss
from rtc.jax.sampling import velocity
from rtc.jax.times import TokenTimes, shared_time, times_for, with_token_times
from rtc.jax.training_time import prefix_mask, prefix_times
from rtc.models import FlowMixer, MixerConfig, as_velocity_fn, bind
from rtc.testing import perturb

pytestmark = pytest.mark.heavy  # minutes of CPU: collected first, see tests/conftest.py

H, A, OBS, B = 8, 2, 3, 6


def test_dense_times_by_hand():
    times = TokenTimes(jnp.array([[0.25, 1.0]]), jnp.array([[1, 1, 0, 0]]))
    np.testing.assert_array_equal(times.dense(3), np.tile([1.0, 1.0, 0.25, 0.25], (3, 1)))
    per_example = prefix_times(prefix_mask(jnp.array([0, 1, 3]), 3), jnp.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(per_example.dense(), [[0.1, 0.1, 0.1], [1.0, 0.2, 0.2], [1.0, 1.0, 1.0]])
    np.testing.assert_array_equal(shared_time(0.5, 4).dense(2), np.full((2, 4), 0.5))


def test_only_a_field_that_says_so_gets_factored_times():
    seen = []

    def plain(obs, x, t):
        seen.append(t)
        return jnp.zeros_like(x)

    marked = with_token_times(plain)
    x = jnp.zeros((B, H, A))
    velocity(plain, None, x, jnp.float32(0.2))
    velocity(marked, None, x, jnp.float32(0.2))
    assert seen[0].shape == (B,) and isinstance(seen[1], TokenTimes)
    times = prefix_times(prefix_mask(jnp.array([2]), H), 0.4)
    assert times_for(plain, times, B).shape == (B, H) and times_for(marked, times, B) is times


@pytest.mark.slow
def test_samplers_and_loss_equal_with_factored_and_dense_times():
    apply, params = as_velocity_fn(FlowMixer(OBS, A, MixerConfig(32, 64, 16, 2, H), rngs=nnx.Rngs(0)))
    params = perturb(params)
    factored = bind(apply, params)

    def dense(o, x, t):
        return apply(params, o, x, t)

    keys = jax.random.split(jax.random.key(0), 4)
    obs, noise = jax.random.normal(keys[0], (B, OBS)), jax.random.normal(keys[1], (B, H, A))
    prev, actions = jax.random.normal(keys[2], (B, H, A)), jax.random.normal(keys[3], (B, H, A))
    for sample in (
        lambda f: sample_flow(f, obs, noise, 5),
        lambda f: sample_rtc(f, obs, noise, prev, 2, 3, 5),
        lambda f: sample_training_time(f, obs, noise, prev, 3, 5),
        lambda f: jax.jit(lambda d: sample_training_time(f, obs, noise, prev, d, 5))(jnp.int32(2)),
    ):
        np.testing.assert_allclose(sample(factored), sample(dense), atol=1e-4)

    def loss(p, field):
        return training_time_loss(field(p), obs, actions, jax.random.key(5), 4)

    def marked(p):
        return bind(apply, p)

    def unmarked(p):
        return lambda o, x, t: apply(p, o, x, t)

    np.testing.assert_allclose(loss(params, marked), loss(params, unmarked), rtol=1e-5)
    g_factored, g_dense = jax.grad(loss)(params, marked), jax.grad(loss)(params, unmarked)
    for a, b in zip(jax.tree.leaves(g_factored), jax.tree.leaves(g_dense), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-4, rtol=1e-4)
