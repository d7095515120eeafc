"""The MLP-Mixer flow policy: shapes, per-token time, checkpoints, determinism."""

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.models import FlowMixer, MixerConfig, as_velocity_fn
from rtc.testing import perturb
from rtc.training import Dataset, TrainConfig, load_checkpoint, save_checkpoint, train

CFG = MixerConfig(channel_dim=32, channel_hidden_dim=64, token_hidden_dim=16, num_layers=2, horizon=8)


def _perturbed(seed=0):
    model = FlowMixer(5, 3, CFG, rngs=nnx.Rngs(seed))
    nnx.update(model, perturb(nnx.state(model, nnx.Param), seed=seed + 1))
    return model


def test_shapes_and_paper_defaults():
    assert MixerConfig() == MixerConfig(256, 512, 64, 4, 8)
    model = _perturbed()
    out = model(jnp.ones((4, 5)), jnp.ones((4, 8, 3)), jnp.full((4,), 0.5))
    assert out.shape == (4, 8, 3)
    with pytest.raises(ValueError, match="x_t must be"):
        model(jnp.ones((4, 5)), jnp.ones((4, 7, 3)), jnp.full((4,), 0.5))
    with pytest.raises(ValueError, match="obs must be"):
        model(jnp.ones((4, 6)), jnp.ones((4, 8, 3)), jnp.full((4,), 0.5))


def test_per_token_time_equals_per_example_when_constant_and_matters_otherwise():
    model = _perturbed()
    obs, x = jax.random.normal(jax.random.key(0), (4, 5)), jax.random.normal(jax.random.key(1), (4, 8, 3))
    t = jnp.array([0.1, 0.4, 0.7, 0.9])
    a = model(obs, x, t)
    b = model(obs, x, jnp.broadcast_to(t[:, None], (4, 8)))
    np.testing.assert_allclose(a, b, atol=1e-5)
    per_token = jnp.broadcast_to(t[:, None], (4, 8)).at[:, :3].set(1.0)
    c = model(obs, x, per_token)
    assert float(jnp.max(jnp.abs(c - a))) > 1e-3


def test_fresh_model_blocks_start_as_identity():
    """adaLN-zero: a fresh model ignores time (all gates are zero)."""
    model = FlowMixer(5, 3, CFG, rngs=nnx.Rngs(0))
    obs, x = jnp.ones((2, 5)), jnp.ones((2, 8, 3))
    np.testing.assert_allclose(model(obs, x, jnp.zeros(2)), model(obs, x, jnp.ones(2)), atol=1e-6)


def test_checkpoint_round_trip(tmp_path):
    model = _perturbed(3)
    save_checkpoint(tmp_path / "p.msgpack", model, {"note": "test"})
    loaded = load_checkpoint(tmp_path / "p.msgpack", 5, 3, CFG)
    obs, x, t = jnp.ones((2, 5)), jnp.ones((2, 8, 3)), jnp.full((2,), 0.3)
    np.testing.assert_array_equal(model(obs, x, t), loaded(obs, x, t))
    assert (tmp_path / "p.json").exists()


def test_training_is_deterministic_and_learns():
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((512, 5)).astype(np.float32)
    chunks = np.repeat(obs[:, None, :3], 8, axis=1) * 0.5  # a deterministic function of obs
    data = Dataset(obs, chunks, 1.0)
    cfg = TrainConfig(epochs=3, batch_size=64, snapshot_epochs=(1,))
    r1 = train(data, 5, 3, CFG, cfg, progress=False)
    r2 = train(data, 5, 3, CFG, cfg, progress=False)
    assert r1.losses == r2.losses
    assert r1.losses[-1] < r1.losses[0]
    assert set(r1.snapshots) == {1}
    apply, params = as_velocity_fn(r1.model)
    v = apply(params, jnp.asarray(obs[:2]), jnp.zeros((2, 8, 3)), jnp.zeros(2))
    assert v.shape == (2, 8, 3)
    with pytest.raises(ValueError, match="fewer than batch_size"):
        train(Dataset(obs[:10], chunks[:10], 1.0), 5, 3, CFG, cfg, progress=False)
