"""Diffusion policies through the exact conversion to flow (``rtc.diffusion``): known answers."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.diffusion import DiffusionSpec, NoiseSchedule, estimates, prediction_target, vp_coefficients
from rtc.jax import sample_flow, sample_rtc
from rtc.jax.diffusion import mixture_network, sample_ddim, timestep_of, velocity_field
from rtc.jax.methods import sample_chunk
from rtc.methods import REGISTRY
from rtc.models.analytic import GaussianMixtureField

H, A = 6, 2
PREDICTIONS = ("epsilon", "sample", "v_prediction")


def _mixture() -> GaussianMixtureField:
    means = jnp.stack([0.8 * jnp.ones((H, A)), -0.6 * jnp.ones((H, A)), jnp.linspace(-1, 1, H * A).reshape(H, A)])
    return GaussianMixtureField(
        lambda obs: jnp.broadcast_to(means, (obs.shape[0], 3, H, A)), (0.1, 0.2, 0.05), (0.3, 0.5, 0.2)
    )


def test_schedules_equal_hand_computed_tables():
    np.testing.assert_allclose(NoiseSchedule.from_betas("linear", 3, 0.1, 0.3).alphas_cumprod, [0.9, 0.72, 0.504])
    scaled = NoiseSchedule.from_betas("scaled_linear", 3, 0.01, 0.09).alphas_cumprod
    np.testing.assert_allclose(scaled, [0.99, 0.99 * 0.96, 0.99 * 0.96 * 0.91])
    f = [math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2 for t in (0.0, 0.5, 1.0)]
    cosine = NoiseSchedule.from_betas("squaredcos_cap_v2", 2).alphas_cumprod
    np.testing.assert_allclose(cosine, [f[1] / f[0], (f[1] / f[0]) * (1 - min(1 - f[2] / f[1], 0.999))])
    config = {"beta_schedule": "squaredcos_cap_v2", "num_train_timesteps": 100, "prediction_type": "epsilon"}
    np.testing.assert_array_equal(
        NoiseSchedule.from_diffusers_config(config).alphas_cumprod,
        NoiseSchedule.from_betas("squaredcos_cap_v2", 100).alphas_cumprod,
    )


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: NoiseSchedule.from_betas("sigmoid"), "beta_schedule must be one of"),
        (lambda: NoiseSchedule.from_betas("linear", 1), "num_train_timesteps must be >= 2"),
        (lambda: NoiseSchedule(np.array([0.5, 0.9])), "decrease strictly"),
        (lambda: DiffusionSpec(prediction="score"), "prediction must be one of"),
        (lambda: DiffusionSpec(timestep="floor"), "timestep must be one of"),
        (lambda: DiffusionSpec(clip_sample=0.0), "clip_sample must be > 0"),
    ],
)
def test_bad_schedules_and_specs_are_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_the_vp_point_has_the_flow_points_signal_to_noise():
    tau = np.linspace(0.0, 1.0, 11)
    a, sigma, n = vp_coefficients(tau)
    np.testing.assert_allclose(a**2 + sigma**2, 1.0)
    np.testing.assert_allclose(a * n, tau)  # x_tau / n = a x1 + sigma eps
    np.testing.assert_allclose(sigma * n, 1.0 - tau)
    x1, eps = np.random.default_rng(0).standard_normal((2, 5))
    a, sigma = 0.6, 0.8
    for prediction in PREDICTIONS:  # the training target and its inverse
        target = prediction_target(x1, eps, a, sigma, prediction)
        np.testing.assert_allclose(estimates(target, a * x1 + sigma * eps, a, sigma, prediction), (x1, eps), atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("prediction", PREDICTIONS)
@pytest.mark.parametrize(
    "schedule",
    [NoiseSchedule.from_betas("linear", 1000), NoiseSchedule.from_betas("squaredcos_cap_v2", 100)],
    ids=["linear-1000", "cosine-100"],
)
def test_the_exact_noise_predictor_converts_to_the_exact_flow_field(prediction, schedule):
    """Tweedie's exact predictor of a Gaussian mixture, converted, is the mixture's exact
    flow-matching field at every flow time inside the schedule's range."""
    field, batch = _mixture(), 512
    keys = jax.random.split(jax.random.key(0), 3)
    obs = jnp.zeros(batch)
    times = schedule.flow_times
    tau = jax.random.uniform(keys[0], (batch,), minval=max(times[-1], 0.02), maxval=min(times[0], 0.98))
    x1, _ = field.sample(keys[1], obs)
    x = tau[:, None, None] * x1 + (1 - tau[:, None, None]) * jax.random.normal(keys[2], x1.shape)
    converted = velocity_field(
        mixture_network(field, schedule, prediction), schedule, DiffusionSpec(prediction, "continuous")
    )
    exact = field(obs, x, tau)
    np.testing.assert_allclose(converted(obs, x, tau), exact, atol=2e-3 * float(jnp.abs(exact).max()))


def test_nearest_timesteps_are_integers_at_the_flow_time_the_network_knows():
    schedule = NoiseSchedule.from_betas("squaredcos_cap_v2", 100)
    tau = jnp.asarray([0.0, 0.3, 0.5, 0.9, 1.0])  # the range is [0.011, 0.975]
    k, read = timestep_of(schedule, tau, DiffusionSpec(timestep="nearest"))
    assert k.dtype == jnp.int32 and int(k[0]) == 99 and int(k[-1]) == 0  # clamped at both ends
    np.testing.assert_allclose(read, schedule.flow_times[np.asarray(k)], rtol=1e-6)
    k_cont, read_cont = timestep_of(schedule, tau, DiffusionSpec(timestep="continuous"))
    assert np.all(np.abs(np.asarray(k_cont) - np.asarray(k)) <= 0.5 + 1e-4)
    np.testing.assert_allclose(read_cont[1:4], tau[1:4], rtol=1e-6)  # inside the range: read where it is
    on_table = jnp.asarray(schedule.flow_times[[10, 40, 70]], jnp.float32)
    np.testing.assert_allclose(
        timestep_of(schedule, on_table, DiffusionSpec(timestep="continuous"))[0], [10, 40, 70], atol=1e-2
    )


@pytest.mark.slow
@pytest.mark.parametrize("prediction", PREDICTIONS)
def test_ddim_and_the_converted_euler_sampler_meet(prediction):
    """Both discretise the same probability-flow ODE: with many steps they reach the same samples
    from the same noise, and they differ more with few."""
    field, schedule, batch = _mixture(), NoiseSchedule.from_betas("linear", 1000), 256
    spec = DiffusionSpec(prediction, "continuous")
    net = mixture_network(field, schedule, prediction)
    obs, noise = jnp.zeros(batch), jax.random.normal(jax.random.key(4), (batch, H, A))
    flow = velocity_field(net, schedule, spec)
    gap = {
        n: float(jnp.abs(sample_ddim(net, schedule, obs, noise, n, spec) - sample_flow(flow, obs, noise, n)).max())
        for n in (5, 500)
    }
    assert gap[500] < 0.03 and gap[500] < 0.25 * gap[5], gap
    modes = field.mode_of(obs, sample_ddim(net, schedule, obs, noise, 500, spec))
    assert abs(float(jnp.mean(modes == 1)) - 0.5) < 0.1  # and they sample the mixture


@pytest.mark.slow
def test_rtc_on_a_diffusion_policy_keeps_the_frozen_prefix(scenario):
    sc, schedule = scenario, NoiseSchedule.from_betas("squaredcos_cap_v2", 100)
    field = velocity_field(mixture_network(sc.field, schedule), schedule, DiffusionSpec(clip_sample=3.0))
    noise = jax.random.normal(jax.random.key(7), sc.prev_chunk.shape)
    plain = sample_flow(field, sc.obs, noise, 5)
    guided = sample_rtc(field, sc.obs, noise, sc.prev_chunk, sc.d, sc.s, 5)

    def frozen_error(x):
        return float(jnp.mean(jnp.linalg.norm(x[:, : sc.d] - sc.prev_chunk[:, : sc.d], axis=-1)))

    assert frozen_error(guided) < 0.25 * frozen_error(plain)
    assert float(jnp.mean(sc.field.mode_of(sc.obs, guided) == sc.prev_mode)) > 0.95
    assert float(jnp.mean(sc.field.mode_of(sc.obs, plain) == sc.prev_mode)) < 0.3


@pytest.mark.slow
def test_every_method_samples_a_diffusion_policy(scenario):
    sc, schedule = scenario, NoiseSchedule.from_betas("linear", 100)
    field = velocity_field(mixture_network(sc.field, schedule), schedule)
    for method in REGISTRY.values():
        if method.needs_training_time:  # needs a model trained with per-token times
            continue
        out = sample_chunk(
            method,
            field,
            sc.obs[:8],
            jax.random.key(1),
            sc.prev_chunk[:8],
            sc.d,
            sc.s,
            5,
            (8, sc.horizon, 2),
            bid_samples=4,
            weak_velocity_fn=field,
        )
        assert out.shape == (8, sc.horizon, 2) and bool(jnp.isfinite(out).all()), method.name


def test_diffusers_schedulers_give_the_same_alphas_and_spec():
    diffusers = pytest.importorskip("diffusers", reason="the diffusion extra: pip install -e '.[diffusion]'")
    configs = [
        {"beta_schedule": "linear"},
        {"beta_schedule": "scaled_linear", "beta_start": 0.00085, "beta_end": 0.012},
        {"beta_schedule": "squaredcos_cap_v2", "num_train_timesteps": 100},
    ]
    for config in configs:
        scheduler = diffusers.DDPMScheduler(**config)
        ours = NoiseSchedule.from_diffusers_config(scheduler.config)
        np.testing.assert_allclose(ours.alphas_cumprod, scheduler.alphas_cumprod.numpy(), rtol=1e-4)
    ddpm = diffusers.DDPMScheduler(prediction_type="v_prediction").config
    assert DiffusionSpec.from_diffusers_config(ddpm) == DiffusionSpec("v_prediction", clip_sample=1.0)
    ddim = diffusers.DDIMScheduler(clip_sample=False).config
    assert DiffusionSpec.from_diffusers_config(ddim, timestep="nearest") == DiffusionSpec(timestep="nearest")
    with pytest.raises(ValueError, match="rescale_betas_zero_snr"):
        NoiseSchedule.from_diffusers_config(diffusers.DDIMScheduler(rescale_betas_zero_snr=True).config)
