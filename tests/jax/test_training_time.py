"""Training-time RTC: the loss ignores prefix tokens, the sampler returns the prefix exactly."""

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.jax import sample_flow, sample_training_time, training_time_loss
from rtc.jax.training_time import delay_probabilities
from rtc.models import FlowMixer, MixerConfig
from rtc.models.analytic import NonlinearField
from rtc.testing import perturb

H, A, OBS, B = 8, 2, 3, 16


@pytest.fixture(scope="module")
def model():
    m = FlowMixer(OBS, A, MixerConfig(32, 64, 16, 2, H), rngs=nnx.Rngs(0))
    nnx.update(m, perturb(nnx.state(m, nnx.Param), seed=1))
    return m


def test_delay_probabilities():
    np.testing.assert_allclose(delay_probabilities(3, "uniform"), [0.25] * 4)
    w = np.exp(-np.arange(4.0))
    np.testing.assert_allclose(delay_probabilities(3, "exp"), w / w.sum(), rtol=1e-6)
    with pytest.raises(ValueError, match="weighting"):
        delay_probabilities(3, "linear")


@pytest.mark.slow
def test_loss_is_blind_to_prefix_targets_end_to_end():
    """With a field that ignores its input, changing prefix targets leaves the loss unchanged."""
    const = lambda obs, x, t: jnp.ones_like(x)  # noqa: E731
    obs = jnp.zeros((B, OBS))
    actions = jax.random.normal(jax.random.key(1), (B, H, A))
    key = jax.random.key(5)
    delays = jax.random.choice(jax.random.split(key, 3)[2], 5, (B,), p=delay_probabilities(4))
    prefix = (jnp.arange(H)[None] < delays[:, None])[..., None]
    a = training_time_loss(const, obs, actions, key, 4)
    b = training_time_loss(const, obs, jnp.where(prefix, actions * 50 + 3, actions), key, 4)
    c = training_time_loss(const, obs, jnp.where(prefix, actions, actions * 50 + 3), key, 4)
    assert int(prefix.sum()) > 0
    assert float(a) == pytest.approx(float(b), rel=1e-6)
    assert float(c) > 2 * float(a)  # but the free tokens are what it learns


def test_sampler_returns_prefix_and_d0_is_flow(model):
    obs = jax.random.normal(jax.random.key(0), (B, OBS))
    noise = jax.random.normal(jax.random.key(1), (B, H, A))
    prev = jax.random.normal(jax.random.key(2), (B, H, A))
    out = sample_training_time(model, obs, noise, prev, 3, 5)
    np.testing.assert_array_equal(out[:, :3], prev[:, :3])
    np.testing.assert_allclose(
        sample_training_time(model, obs, noise, prev, 0, 5), sample_flow(model, obs, noise, 5), atol=1e-5
    )
    traced = jax.jit(lambda d: sample_training_time(model, obs, noise, prev, d, 5))(jnp.int32(3))
    np.testing.assert_allclose(traced, out, atol=1e-5)


def test_sampler_with_per_token_field_and_errors():
    field = NonlinearField.random(0, H, A, OBS)
    obs, noise = jnp.ones((B, OBS)), jnp.zeros((B, H, A))
    prev = jnp.ones((B, H, A))
    out = sample_training_time(field, obs, noise, prev, 2, 4)
    assert bool(jnp.all(out[:, :2] == 1.0)) and not bool(jnp.all(out[:, 2:] == 1.0))
    with pytest.raises(ValueError, match="inference_delay"):
        sample_training_time(field, obs, noise, prev, 9, 4)
    with pytest.raises(ValueError, match="prev_chunk must have shape"):
        sample_training_time(field, obs, noise, prev[:, :3], 2, 4)
