"""The paper's action-chunking flow policy: an MLP-Mixer over the H action tokens (Flax NNX).

Each token is one action of the chunk, concatenated with the observation; every block mixes across
tokens, then across channels, both conditioned on the flow time by adaLN-zero (scale, shift and a
zero-initialised gate from the time embedding, so each block starts as the identity). Beyond the
paper:

- the flow time may be per token (``t`` of shape ``[batch]`` or ``[batch, horizon]``), which is
  what training-time RTC needs (clean prefix tokens at t = 1, the rest noisy), or a factored
  ``TokenTimes`` (``rtc.jax.times``): the time MLP and every adaLN projection then run
  once per distinct time, not once per token, and the result is selected onto the tokens
  (training-time RTC's two times per example cost what one does);
- every dense layer runs on a 2-D ``[rows, features]`` view: XLA's CPU gradients of 3-D batched
  matmuls are slower (docs/notes/2026-12-18-numbers-from-the-code.md);
- the input projection of a token ``[action, obs]`` is split into its action and observation parts,
  the latter computed once per example (the same weights, so old checkpoints load unchanged): with
  the Kinetix levels' 679-D observations it was most of the first layer's cost, per token;
- the observation is standardised inside the model by statistics of the training data
  (``ObsNorm`` variables, not trained, saved with the checkpoint), so every consumer (the sweep,
  the runtime, the server) feeds raw observations and none can forget the normalisation.
  Actions are *not* normalised: the tasks command forces in [-1, 1], already on the noise's scale,
  and the guidance weight beta and the soft mask are defined in the action space the paper uses.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import flax.nnx as nnx
import jax
import jax.numpy as jnp

from rtc.diffusion import DiffusionSpec, NoiseSchedule
from rtc.jax.times import TokenTimes


@dataclasses.dataclass(frozen=True)
class MixerConfig:
    channel_dim: int = 256  # paper: 256
    channel_hidden_dim: int = 512  # paper: 512
    token_hidden_dim: int = 64  # paper: 64
    num_layers: int = 4  # paper: 4
    horizon: int = 8  # H, actions per chunk (paper: 8)


def dense(layer: nnx.Linear, x: jax.Array) -> jax.Array:
    """Apply ``layer`` over the last axis through a 2-D reshape."""
    lead = x.shape[:-1]
    return layer(x.reshape(-1, x.shape[-1])).reshape(*lead, -1)


def time_embedding(t: jax.Array, dim: int, min_period: float = 4e-3, max_period: float = 4.0) -> jax.Array:
    """Sine-cosine features of flow times ``[...]`` -> ``[..., dim]`` over log-spaced periods."""
    fraction = jnp.linspace(0.0, 1.0, dim // 2)
    period = min_period * (max_period / min_period) ** fraction
    angle = t[..., None] * (2 * jnp.pi / period)
    return jnp.concatenate([jnp.sin(angle), jnp.cos(angle)], axis=-1)


def _modulate(x: jax.Array, scale: jax.Array, shift: jax.Array) -> jax.Array:
    return x * (1 + scale) + shift


def _condition(layer: nnx.Linear, cond: jax.Array, index: jax.Array | None) -> jax.Array:
    """``layer`` on the time features ``cond [batch or 1, K, channel]``, then onto the tokens:
    selected by ``index [batch, horizon]`` when given, else broadcast (K = 1) or per token (K = H)."""
    out = dense(layer, cond)
    if index is None:
        return out
    # a chain of selects, not a gather: XLA fuses it into the modulation that reads it, where a
    # gather would write [batch, horizon, 6 channel] to memory per block (K is small: 2 for RTC)
    picked = out[:, :1]
    for k in range(1, out.shape[1]):
        picked = jnp.where(index[..., None] == k, out[:, k : k + 1], picked)
    return picked


class MixerBlock(nnx.Module):
    def __init__(self, cfg: MixerConfig, *, rngs: nnx.Rngs) -> None:
        c, h = cfg.channel_dim, cfg.horizon
        self.token_in = nnx.Linear(h, cfg.token_hidden_dim, rngs=rngs)
        self.token_out = nnx.Linear(cfg.token_hidden_dim, h, rngs=rngs)
        self.channel_in = nnx.Linear(c, cfg.channel_hidden_dim, rngs=rngs)
        self.channel_out = nnx.Linear(cfg.channel_hidden_dim, c, rngs=rngs)
        self.norm1 = nnx.LayerNorm(c, use_scale=False, use_bias=False, rngs=rngs)
        self.norm2 = nnx.LayerNorm(c, use_scale=False, use_bias=False, rngs=rngs)
        zeros = nnx.initializers.zeros_init()
        self.ada = nnx.Linear(c, 6 * c, kernel_init=zeros, bias_init=zeros, rngs=rngs)

    def __call__(self, x: jax.Array, cond: jax.Array, index: jax.Array | None = None) -> jax.Array:
        """``x``: ``[batch, horizon, channel]``; ``cond``: ``[batch, K, channel]``, see ``_condition``."""
        s1, b1, g1, s2, b2, g2 = jnp.split(_condition(self.ada, cond, index), 6, axis=-1)
        y = _modulate(self.norm1(x), s1, b1).transpose(0, 2, 1)  # [B, C, H]: mix over tokens
        y = dense(self.token_out, nnx.gelu(dense(self.token_in, y))).transpose(0, 2, 1)
        x = x + g1 * y
        y = _modulate(self.norm2(x), s2, b2)
        y = dense(self.channel_out, nnx.gelu(dense(self.channel_in, y)))
        return x + g2 * y


class ObsNorm(nnx.Variable):
    """Observation statistics: data, not parameters (the optimiser and ``with_params`` skip them)."""


class FlowMixer(nnx.Module):
    """Velocity field ``v(obs [B, O], x_t [B, H, A], t [B], [B, H] or TokenTimes) -> [B, H, A]``."""

    accepts_token_times = True  # the samplers hand it factored times (rtc.jax.times)

    def __init__(self, obs_dim: int, action_dim: int, cfg: MixerConfig = MixerConfig(), *, rngs: nnx.Rngs) -> None:
        c = cfg.channel_dim
        self.cfg, self.obs_dim, self.action_dim = cfg, obs_dim, action_dim
        self.in_proj = nnx.Linear(action_dim + obs_dim, c, rngs=rngs)
        self.time1 = nnx.Linear(c, c, rngs=rngs)
        self.time2 = nnx.Linear(c, c, rngs=rngs)
        self.blocks = nnx.List([MixerBlock(cfg, rngs=rngs) for _ in range(cfg.num_layers)])
        self.final_norm = nnx.LayerNorm(c, use_scale=False, use_bias=False, rngs=rngs)
        zeros = nnx.initializers.zeros_init()
        self.final_ada = nnx.Linear(c, 2 * c, kernel_init=zeros, bias_init=zeros, rngs=rngs)
        self.out_proj = nnx.Linear(c, action_dim, rngs=rngs)
        # identity until ``set_obs_norm``: a model built by hand behaves as before
        self.obs_mean = ObsNorm(jnp.zeros(obs_dim))
        self.obs_std = ObsNorm(jnp.ones(obs_dim))

    def set_obs_norm(self, mean: jax.Array, std: jax.Array) -> None:
        """Standardise observations by ``mean``/``std`` (``[obs_dim]`` each; std must be > 0)."""
        mean, std = jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32)
        if mean.shape != (self.obs_dim,) or std.shape != (self.obs_dim,):
            raise ValueError(f"mean and std must be [obs_dim={self.obs_dim}], got {mean.shape} and {std.shape}")
        if not bool(jnp.all(std > 0)):
            raise ValueError("std must be > 0 in every observation dimension")
        self.obs_mean.set_value(mean)
        self.obs_std.set_value(std)

    def embed(self, obs: jax.Array, x_t: jax.Array) -> jax.Array:
        """``in_proj`` of every token ``[action, obs]`` (``obs [B, O]`` standardised, ``x_t [B, H, A]``)
        -> ``[B, H, C]``, split: the observation's part once per example, not per token, and RTC's
        VJP (with respect to the actions) never touches the observation's columns."""
        b, h, a = x_t.shape
        kernel, bias = self.in_proj.kernel[...], self.in_proj.bias[...]
        from_obs = obs @ kernel[a:] + bias  # [B, C]
        return (x_t.reshape(b * h, a) @ kernel[:a]).reshape(b, h, -1) + from_obs[:, None]

    def __call__(self, obs: jax.Array, x_t: jax.Array, t: jax.Array) -> jax.Array:
        b, h, a = x_t.shape
        if (h, a) != (self.cfg.horizon, self.action_dim):
            raise ValueError(f"x_t must be [batch, {self.cfg.horizon}, {self.action_dim}], got {x_t.shape}")
        if obs.shape != (b, self.obs_dim):
            raise ValueError(f"obs must be [batch={b}, obs_dim={self.obs_dim}], got {obs.shape}")
        # Condition once per distinct time ([B, K, C]) and put it on the tokens afterwards: per
        # example (K = 1) is 8x cheaper than per token for the time MLP and every adaLN projection.
        if isinstance(t, TokenTimes):  # values [B or 1, K]: a time shared by the batch is conditioned once
            values = t.values
            index = None if values.shape[1] == 1 else jnp.broadcast_to(t.index, (b, h))
        else:
            values, index = (t[:, None] if t.ndim == 1 else jnp.broadcast_to(t, (b, h))), None
        if values.shape == (1, 1):
            # One time in all: XLA's CPU compiler turns one-row matmuls into vector dots fused into
            # their consumers, where they run as slow loops; two equal rows keep them matmuls
            # (benchmarks/sampler_latency.py measures plain sampling at batch 1).
            values, index = jnp.concatenate([values, values], axis=1), jnp.zeros((b, h), jnp.int32)
        cond = time_embedding(values.astype(jnp.float32), self.cfg.channel_dim)
        cond = nnx.swish(dense(self.time2, nnx.swish(dense(self.time1, cond))))
        obs = (obs.astype(jnp.float32) - self.obs_mean[...]) / self.obs_std[...]
        x = self.embed(obs, x_t.astype(jnp.float32))
        for block in self.blocks:
            x = block(x, cond, index)
        scale, shift = jnp.split(_condition(self.final_ada, cond, index), 2, axis=-1)
        return dense(self.out_proj, _modulate(self.final_norm(x), scale, shift)).astype(x_t.dtype)


def diffusion_time(k: jax.Array, schedule: NoiseSchedule) -> jax.Array:
    """The Mixer's time input for diffusion timestep ``k`` (trained with ``objective="diffusion"``):
    ``k / K``, on the same [0, 1] scale as a flow time (1 = noise here, not data)."""
    return k.astype(jnp.float32) / schedule.num_train_timesteps


# The tasks' actions lie in [-1, 1], so a diffusion policy's x1 estimate is clipped there, as DDPM's
# ``clip_sample`` does; unclipped, an eps-network's estimate at the noisiest timestep divides by
# sqrt(abar) ~ 5e-4 (squaredcos_cap_v2) and RTC's guidance through it diverges (README, "Diffusion").
# Nearest timesteps: the Mixer was trained on integer ones and its time features are not smooth
# between them (rtc.diffusion).
DIFFUSION_SPEC = DiffusionSpec(clip_sample=1.0, timestep="nearest")


def policy_velocity(model: Callable[..., jax.Array], schedule: NoiseSchedule | None) -> Callable[..., jax.Array]:
    """The velocity field of a trained Mixer: the model itself (flow matching), or its noise
    prediction converted exactly (``rtc.diffusion``) when it was trained on ``schedule``."""
    if schedule is None:
        return model
    from rtc.jax.diffusion import velocity_field

    return velocity_field(lambda obs, x, k: model(obs, x, diffusion_time(k, schedule)), schedule, DIFFUSION_SPEC)


def as_velocity_fn(
    model: FlowMixer, schedule: NoiseSchedule | None = None
) -> tuple[Callable[[Any, Any, Any, Any], jax.Array], Any]:
    """Split a model into ``(apply(params, obs, x_t, t), params)``: a pure velocity function and its
    weights, so one jitted sweep serves any checkpoint; ``schedule``: see ``policy_velocity``."""
    graphdef, params = nnx.split(model)

    def apply(p: Any, obs: Any, x_t: jax.Array, t: jax.Array) -> jax.Array:
        return policy_velocity(nnx.merge(graphdef, p), schedule)(obs, x_t, t)

    apply.accepts_token_times = schedule is None  # type: ignore[attr-defined]  # see ``bind``
    return apply, params


def bind(apply: Callable[..., jax.Array], params: Any) -> Callable[..., jax.Array]:
    """The field ``v(obs, x_t, t)`` of ``apply`` (from ``as_velocity_fn``) at ``params``. It keeps
    ``apply``'s ``accepts_token_times`` mark (a flow-matching Mixer's: training-time RTC then
    conditions once per distinct time; a diffusion policy's conversion takes dense times only)."""
    from rtc.jax.times import with_token_times

    def field(obs: Any, x_t: jax.Array, t: Any) -> jax.Array:
        return apply(params, obs, x_t, t)

    return with_token_times(field) if getattr(apply, "accepts_token_times", False) else field
