"""What the policy is trained to predict: flow matching, DDPM noise prediction, training-time RTC."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rtc.diffusion import NoiseSchedule
from rtc.jax.training_time import training_time_loss
from rtc.models import FlowMixer, diffusion_time
from rtc.training.config import TrainConfig


def flow_matching_loss(model: FlowMixer, obs: jax.Array, actions: jax.Array, key: jax.Array) -> jax.Array:
    """Conditional flow matching on the linear path, one flow time per example."""
    k_t, k_n = jax.random.split(key)
    t = jax.random.uniform(k_t, (obs.shape[0],))
    noise = jax.random.normal(k_n, actions.shape)
    x_t = (1 - t[:, None, None]) * noise + t[:, None, None] * actions
    return jnp.mean((model(obs, x_t, t) - (actions - noise)) ** 2)


def diffusion_loss(
    model: FlowMixer, obs: jax.Array, actions: jax.Array, key: jax.Array, schedule: NoiseSchedule
) -> jax.Array:
    """DDPM's noise-prediction objective: ``k`` uniform over the training timesteps,
    ``x_k = sqrt(abar_k) x1 + sqrt(1 - abar_k) eps``, regress ``eps``."""
    k_t, k_n = jax.random.split(key)
    k = jax.random.randint(k_t, (obs.shape[0],), 0, schedule.num_train_timesteps)
    abar = jnp.asarray(schedule.alphas_cumprod, jnp.float32)[k][:, None, None]
    noise = jax.random.normal(k_n, actions.shape)
    x_k = jnp.sqrt(abar) * actions + jnp.sqrt(1.0 - abar) * noise
    return jnp.mean((model(obs, x_k, diffusion_time(k, schedule)) - noise) ** 2)


def objective_loss(model: FlowMixer, obs: jax.Array, actions: jax.Array, key: jax.Array, cfg: TrainConfig) -> jax.Array:
    """The loss ``cfg`` selects: training-time RTC, DDPM noise prediction, or flow matching."""
    if cfg.training_time_max_delay > 0:
        return training_time_loss(model, obs, actions, key, cfg.training_time_max_delay, cfg.delay_weighting)  # type: ignore[arg-type]
    schedule = cfg.noise_schedule()
    if schedule is not None:
        return diffusion_loss(model, obs, actions, key, schedule)
    return flow_matching_loss(model, obs, actions, key)
