"""The MLP-Mixer flow policy: shapes, per-token time, checkpoints, determinism."""

import dataclasses

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.jax.times import TokenTimes
from rtc.models import FlowMixer, MixerConfig, as_velocity_fn, bind, dense
from rtc.testing import perturb
from rtc.training import (
    Dataset,
    TrainConfig,
    load_checkpoint,
    obs_statistics,
    save_checkpoint,
    split_episodes,
    train,
)

pytestmark = pytest.mark.heavy  # minutes of CPU: collected first, see tests/conftest.py

CFG = MixerConfig(channel_dim=32, channel_hidden_dim=64, token_hidden_dim=16, num_layers=2, horizon=8)


def _perturbed(seed=0):
    model = FlowMixer(5, 3, CFG, rngs=nnx.Rngs(seed))
    nnx.update(model, perturb(nnx.state(model, nnx.Param), seed=seed + 1))
    return model


@pytest.mark.slow
def test_shapes_and_paper_defaults():
    assert MixerConfig() == MixerConfig(256, 512, 64, 4, 8)
    model = _perturbed()
    out = model(jnp.ones((4, 5)), jnp.ones((4, 8, 3)), jnp.full((4,), 0.5))
    assert out.shape == (4, 8, 3)
    with pytest.raises(ValueError, match="x_t must be"):
        model(jnp.ones((4, 5)), jnp.ones((4, 7, 3)), jnp.full((4,), 0.5))
    with pytest.raises(ValueError, match="obs must be"):
        model(jnp.ones((4, 6)), jnp.ones((4, 8, 3)), jnp.full((4,), 0.5))


@pytest.mark.slow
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


@pytest.mark.slow
def test_factored_times_equal_dense_times_in_outputs_and_gradients():
    """TokenTimes condition once per distinct time; the outputs and the training gradients must
    be the per-token path's, for per-example values, values shared by the batch, and K = 1."""
    model = _perturbed()
    obs, x = jax.random.normal(jax.random.key(0), (4, 5)), jax.random.normal(jax.random.key(1), (4, 8, 3))
    index = (jnp.arange(8)[None, :] < jnp.array([[0], [2], [5], [8]])).astype(jnp.int32)
    cases = [
        TokenTimes(jnp.array([[0.1, 1.0], [0.4, 1.0], [0.7, 1.0], [0.9, 1.0]]), index),  # per example
        TokenTimes(jnp.array([[0.3, 1.0]]), index),  # shared by the batch
        TokenTimes(jnp.array([[0.3]]), jnp.zeros((1, 8), jnp.int32)),  # one time for everything
        TokenTimes(jnp.array([[0.2, 0.5, 0.8]]), jnp.tile(jnp.array([0, 1, 2, 2, 1, 0, 0, 2]), (4, 1))),  # K = 3
    ]
    graphdef, params = nnx.split(model)
    for times in cases:
        np.testing.assert_allclose(model(obs, x, times), model(obs, x, times.dense(4)), atol=1e-5)

        def loss(p, t):
            return jnp.sum(nnx.merge(graphdef, p)(obs, x, t) ** 2)

        grads = jax.grad(loss)(params, times), jax.grad(loss)(params, times.dense(4))
        for g_factored, g_dense in zip(jax.tree.leaves(grads[0]), jax.tree.leaves(grads[1]), strict=True):
            np.testing.assert_allclose(g_factored, g_dense, atol=1e-4, rtol=1e-4)


def test_split_input_projection_equals_projecting_the_concatenated_token():
    model = _perturbed()
    obs, x = jax.random.normal(jax.random.key(0), (4, 5)), jax.random.normal(jax.random.key(1), (4, 8, 3))
    tokens = jnp.concatenate([x, jnp.broadcast_to(obs[:, None], (4, 8, 5))], -1)
    np.testing.assert_allclose(model.embed(model.from_obs(obs), x), dense(model.in_proj, tokens), atol=1e-5)


def test_on_grid_steps_equal_the_field_at_the_grid_times():
    # the sampler's once-per-chunk conditioning (rtc.jax.times): every step i is the model at tau_i
    from rtc.jax.times import grid_time, shared_time

    model = _perturbed()
    obs, x = jax.random.normal(jax.random.key(0), (4, 5)), jax.random.normal(jax.random.key(1), (4, 8, 3))
    taus = grid_time(jnp.arange(5), 5)
    step = model.on_grid(obs, taus)
    for i in range(5):
        expected = model(obs, x, shared_time(taus[i], 8))
        np.testing.assert_allclose(step(x, jnp.int32(i)), expected, atol=1e-5)
        np.testing.assert_allclose(step(x, jnp.int32(i)), model(obs, x, jnp.full((4,), taus[i])), atol=1e-5)
    assert not np.allclose(step(x, jnp.int32(0)), step(x, jnp.int32(4)), atol=1e-3)  # the row is read


def test_bound_fields_accept_factored_times_only_for_flow_models():
    from rtc.diffusion import NoiseSchedule

    model = _perturbed()
    apply, params = as_velocity_fn(model)
    assert model.accepts_token_times and bind(apply, params).accepts_token_times
    apply_diffusion, _ = as_velocity_fn(model, NoiseSchedule.from_betas("squaredcos_cap_v2", 100))
    assert not getattr(bind(apply_diffusion, params), "accepts_token_times", False)


@pytest.mark.slow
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


@pytest.mark.slow
def test_training_is_deterministic_and_learns():
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((512, 5)).astype(np.float32)
    chunks = np.repeat(obs[:, None, :3], 8, axis=1) * 0.5  # a deterministic function of obs
    data = Dataset(obs, chunks, 1.0, episode=np.arange(512) // 8)
    cfg = TrainConfig(steps=21, batch_size=64, validation_fraction=0.1, weak_fraction=0.25)
    r1 = train(data, 5, 3, CFG, cfg, progress=False)
    r2 = train(data, 5, 3, CFG, cfg, progress=False)
    assert r1.losses == r2.losses and r1.val_losses == r2.val_losses
    assert len(r1.losses) == len(r1.val_losses) == 3  # 460 training examples: 7 steps an epoch
    assert r1.losses[-1] < r1.losses[0] and r1.val_losses[-1] < r1.val_losses[0]
    apply, params = as_velocity_fn(r1.model)
    v = apply(params, jnp.asarray(obs[:2]), jnp.zeros((2, 8, 3)), jnp.zeros(2))
    assert v.shape == (2, 8, 3)
    with pytest.raises(ValueError, match="fewer than batch_size"):
        train(Dataset(obs[:10], chunks[:10], 1.0), 5, 3, CFG, cfg, progress=False)


@pytest.mark.slow
def test_observation_statistics_live_in_the_model_and_its_checkpoint(tmp_path):
    rng = np.random.default_rng(1)
    obs = (rng.standard_normal((256, 5)) * [1, 10, 100, 0.1, 0] + [0, 5, -50, 1, 3]).astype(np.float32)
    data = Dataset(obs, np.zeros((256, 8, 3), np.float32), 1.0)
    model = train(data, 5, 3, CFG, TrainConfig(steps=2, batch_size=64, validation_fraction=0.0), progress=False).model
    train_idx, _ = split_episodes(data, 0.0, 0)
    mean, std = obs_statistics(obs[train_idx])
    np.testing.assert_allclose(model.obs_mean[...], mean, rtol=1e-6)
    np.testing.assert_allclose(model.obs_std[...], std, rtol=1e-6)
    assert float(model.obs_std[...][4]) == np.float32(1e-2)  # a constant feature: the floor, not a division by 0
    # the model standardises: shifting obs and the stored mean together changes nothing
    x, t = jnp.ones((2, 8, 3)), jnp.full((2,), 0.3)
    before = model(jnp.asarray(obs[:2]), x, t)
    save_checkpoint(tmp_path / "p.msgpack", model, {})
    loaded = load_checkpoint(tmp_path / "p.msgpack", 5, 3, CFG)
    np.testing.assert_array_equal(loaded(jnp.asarray(obs[:2]), x, t), before)
    loaded.set_obs_norm(mean + 1.0, std)
    np.testing.assert_allclose(loaded(jnp.asarray(obs[:2] + 1.0), x, t), before, atol=1e-5)
    with pytest.raises(ValueError, match="std must be > 0"):
        loaded.set_obs_norm(mean, std * 0)


def test_validation_holds_out_whole_episodes():
    episode = np.repeat(np.arange(40), 5)
    data = Dataset(np.zeros((200, 2)), np.zeros((200, 8, 1)), 1.0, episode=episode)
    train_idx, val_idx = split_episodes(data, 0.1, seed=0)
    assert len(val_idx) == 4 * 5 and len(train_idx) == 36 * 5
    assert not set(episode[train_idx]) & set(episode[val_idx])


def test_learning_rate_warms_up_then_decays_by_cosine():
    cfg = TrainConfig(steps=1000, learning_rate=2e-3, warmup_fraction=0.1, final_lr_fraction=0.05)
    lr = cfg.schedule()
    assert float(lr(0)) == 0.0
    np.testing.assert_allclose(float(lr(50)), 1e-3, rtol=1e-6)  # half-way through the linear warm-up
    np.testing.assert_allclose(float(lr(100)), 2e-3, rtol=1e-6)
    # cosine from 2e-3 to 1e-4 over steps 100..1000: the midpoint is their mean
    np.testing.assert_allclose(float(lr(550)), (2e-3 + 1e-4) / 2, rtol=1e-4)
    np.testing.assert_allclose(float(lr(1000)), 1e-4, rtol=1e-6)
    with pytest.raises(ValueError, match="ema_decay"):
        TrainConfig(ema_decay=1.0)


@pytest.mark.slow
def test_the_saved_policy_is_the_ema_of_the_weights():
    """With the EMA capped at 0 the result is the raw last weights; at 0.999 it lags behind them."""
    rng = np.random.default_rng(2)
    obs = rng.standard_normal((256, 5)).astype(np.float32)
    data = Dataset(obs, np.repeat(obs[:, None, :3], 8, axis=1), 1.0)
    raw = TrainConfig(steps=30, batch_size=64, validation_fraction=0.0, ema_decay=0.0)
    slow = dataclasses.replace(raw, ema_decay=0.999)
    a, b = (train(data, 5, 3, CFG, c, progress=False) for c in (raw, slow))
    assert a.losses == b.losses  # the EMA never feeds back into training
    pa, pb = nnx.state(a.model, nnx.Param), nnx.state(b.model, nnx.Param)
    gap = max(float(jnp.max(jnp.abs(x - y))) for x, y in zip(jax.tree.leaves(pa), jax.tree.leaves(pb), strict=True))
    assert gap > 1e-4
