"""The training objectives: flow matching and DDPM noise prediction on the same Mixer."""

import dataclasses
import json

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc import cli
from rtc.bench.presets import PRESETS
from rtc.models import diffusion_time
from rtc.training import TrainConfig, diffusion_loss

pytestmark = pytest.mark.heavy  # minutes of CPU: collected first, see tests/conftest.py


@pytest.mark.slow
def test_the_diffusion_loss_is_zero_for_the_true_noise():
    """A 'model' that reads the timestep back from its time input and inverts the VP path has
    loss 0: the loss's path and the time input agree with ``diffusion_time``."""
    schedule = TrainConfig(objective="diffusion").noise_schedule()
    actions = jax.random.normal(jax.random.key(0), (64, 8, 2))
    abar = jnp.asarray(schedule.alphas_cumprod, jnp.float32)

    def oracle(obs, x_k, t):
        k = jnp.round(t * schedule.num_train_timesteps).astype(jnp.int32)
        a = abar[k][:, None, None]
        return (x_k - jnp.sqrt(a) * actions) / jnp.sqrt(1.0 - a)

    assert float(diffusion_loss(oracle, jnp.zeros((64, 1)), actions, jax.random.key(1), schedule)) < 1e-8
    zero = float(
        diffusion_loss(lambda o, x, t: jnp.zeros_like(x), jnp.zeros((64, 1)), actions, jax.random.key(1), schedule)
    )
    assert 0.9 < zero < 1.1  # E[eps^2]
    np.testing.assert_allclose(diffusion_time(jnp.asarray([0, 50, 99]), schedule), [0.0, 0.5, 0.99])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"objective": "score"}, "objective must be 'flow' or 'diffusion'"),
        ({"objective": "diffusion", "training_time_max_delay": 2}, "needs objective='flow'"),
        ({"objective": "diffusion", "diffusion_schedule": "sigmoid"}, "beta_schedule must be one of"),
    ],
)
def test_bad_objectives_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig(**kwargs)


def test_a_diffusion_preset_refuses_training_time_methods():
    with pytest.raises(ValueError, match="training-time flow policy"):
        dataclasses.replace(PRESETS["smoke"], train=TrainConfig(objective="diffusion"))


@pytest.mark.slow
def test_a_diffusion_policy_runs_through_the_benchmark(tmp_path):
    argv = ["bench", "--preset", "smoke", "--out", str(tmp_path), "--no-progress", "--train-objective", "diffusion"]
    cells = ["--methods", "naive,rtc", "--schedule-methods", "", "--horizon-sweep-methods", "", "--delays", "1"]
    cli.main([*argv, *cells, "--no-measure-experts"])
    (meta,) = tmp_path.glob("checkpoints/obstacle-*/policy.json")
    assert json.loads(meta.read_text())["train"]["objective"] == "diffusion"
    rows = (tmp_path / "results-smoke.csv").read_text().splitlines()
    assert len(rows) > 1 and any(",rtc," in r for r in rows)


@pytest.mark.parametrize("weak_fraction, weak_step", [(0.3, 6), (0.6, 12)])  # weak taken before / after the kill
def test_a_killed_training_run_resumes_to_the_uninterrupted_result(tmp_path, weak_fraction, weak_step):
    """Killed after its first epoch (the log line that follows the save raises), started again on
    the same file: the same weights, EMA, weak snapshot and losses as a run never interrupted."""
    from rtc.models import MixerConfig
    from rtc.training import Dataset, train

    rng = np.random.default_rng(0)
    n, horizon = 600, 4
    data = Dataset(
        obs=rng.normal(size=(n, 3)).astype(np.float32),
        chunks=rng.normal(size=(n, horizon, 2)).astype(np.float32),
        expert_success=1.0,
        episode=np.arange(n) // 20,
        episodes=n // 20,
    )
    model_cfg = MixerConfig(channel_dim=8, channel_hidden_dim=16, token_hidden_dim=8, num_layers=1, horizon=horizon)
    cfg = TrainConfig(steps=20, batch_size=64, validation_fraction=0.1, weak_fraction=weak_fraction)  # 3 epochs of 8

    def leaves(result):
        return [np.asarray(x) for x in jax.tree.leaves((nnx.state(result.model), result.weak))]

    whole = train(data, 3, 2, model_cfg, cfg, progress=False)
    state = tmp_path / "training-state.msgpack"

    def killed_after_epoch_1(line: str) -> None:
        if "epoch 1/" in line:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(data, 3, 2, model_cfg, cfg, progress=False, log=killed_after_epoch_1, resume=state)
    assert state.exists()
    said = []
    resumed = train(data, 3, 2, model_cfg, cfg, progress=False, log=said.append, resume=state)
    assert "after epoch 1/3 (step 8)" in said[0] and not any("epoch 1/3" in line for line in said[1:])
    assert resumed.losses == whole.losses and resumed.val_losses == whole.val_losses and len(whole.losses) == 3
    assert resumed.weak_step == whole.weak_step == weak_step
    for a, b in zip(leaves(resumed), leaves(whole), strict=True):
        np.testing.assert_array_equal(a, b)
