"""The training objectives: flow matching and DDPM noise prediction on the same Mixer."""

import dataclasses
import json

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
