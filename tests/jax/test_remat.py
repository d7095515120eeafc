"""rtc.jax.remat: exact guidance's VJP checkpoints the Mixer's blocks, and nothing else does."""

import flax.nnx as nnx
import jax
import numpy as np
import pytest

import rtc.jax.remat as remat
from rtc.jax import sample_flow, sample_rtc
from rtc.jax.remat import guided_vjp, remat_active
from rtc.models import FlowMixer, MixerConfig, as_velocity_fn, bind
from rtc.testing import chunk_atol, perturb

OBS, A, B = 5, 2, 3
CFG = MixerConfig(channel_dim=16, channel_hidden_dim=32, token_hidden_dim=8, num_layers=2, horizon=8)


@pytest.fixture(scope="module")
def mixer():
    graphdef, state = nnx.split(FlowMixer(OBS, A, CFG, rngs=nnx.Rngs(0)))
    apply, params = as_velocity_fn(nnx.merge(graphdef, perturb(state, seed=1, scale=0.05)))
    keys = jax.random.split(jax.random.key(0), 3)
    obs = jax.random.normal(keys[0], (B, OBS))
    noise, prev = (jax.random.normal(k, (B, CFG.horizon, A)) for k in keys[1:])
    return apply, params, obs, noise, prev


def _rtc(apply, params, obs, noise, prev):
    return sample_rtc(bind(apply, params), obs, noise, prev, 2, 3, 5, "exp", 5.0)


def _checkpoints(fn, *args) -> int:
    """How many rematerialised calls ``fn``'s program holds (JAX names the primitive remat2 or checkpoint)."""
    text = str(jax.make_jaxpr(fn)(*args))
    return text.count("remat2[") + text.count("checkpoint[")


def test_the_context_is_on_only_inside_it():
    assert not remat_active()
    with guided_vjp():
        assert remat_active()
    assert not remat_active()


def test_exact_rtc_checkpoints_every_block_and_gives_the_same_chunk(mixer, monkeypatch):
    apply, params, obs, noise, prev = mixer

    def chunk():  # a new function each time: JAX caches traces by function
        return lambda p: _rtc(apply, p, obs, noise, prev)

    assert _checkpoints(chunk(), params) == CFG.num_layers  # the loop's body: one step's blocks
    rematerialised = jax.jit(chunk())(params)
    monkeypatch.setattr(remat, "remat_active", lambda: False)
    assert _checkpoints(chunk(), params) == 0
    stored = jax.jit(chunk())(params)
    np.testing.assert_allclose(rematerialised, stored, atol=chunk_atol(stored, 5))


def test_plain_sampling_and_training_gradients_are_not_rematerialised(mixer):
    apply, params, obs, noise, _ = mixer
    assert _checkpoints(lambda p: sample_flow(bind(apply, p), obs, noise, 5), params) == 0

    def loss(p):
        return (apply(p, obs, noise, jax.numpy.full((B,), 0.3)) ** 2).mean()

    assert _checkpoints(jax.grad(loss), params) == 0
