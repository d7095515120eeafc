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
- everything that does not depend on ``x_t`` (that observation part, the time MLP and every adaLN
  projection) is a ``Conditioning``, so a sampler on a known grid of times computes it once per
  chunk for all its steps (``FlowMixer.on_grid``), not once per Euler step;
- the observation is standardised inside the model by statistics of the training data
  (``ObsNorm`` variables, not trained, saved with the checkpoint), so every consumer (the sweep,
  the runtime, the server) feeds raw observations and none can forget the normalisation.
  Actions are *not* normalised: the tasks command forces in [-1, 1], already on the noise's scale,
  and the guidance weight beta and the soft mask are defined in the action space the paper uses.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import flax.nnx as nnx
import jax
import jax.numpy as jnp

from rtc.diffusion import DiffusionSpec, NoiseSchedule
from rtc.jax import remat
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


def _on_tokens(mod: jax.Array, index: jax.Array | None) -> jax.Array:
    """A time's modulation ``[batch or 1, K, features]`` onto the tokens: selected by ``index
    [batch, horizon]`` when given, else broadcast (K = 1) or per token (K = H)."""
    if index is None:
        return mod
    # a chain of selects, not a gather: XLA fuses it into the modulation that reads it, where a
    # gather would write [batch, horizon, 6 channel] to memory per block (K is small: 2 for RTC)
    picked = mod[:, :1]
    for k in range(1, mod.shape[1]):
        picked = jnp.where(index[..., None] == k, mod[:, k : k + 1], picked)
    return picked


class Conditioning(NamedTuple):
    """What a Mixer's output depends on besides ``x_t``: computed once per call, or, on a sampler's
    grid (``FlowMixer.on_grid``), once per chunk for every step."""

    obs: jax.Array  # [B, C]: the observation's part of every token's input projection
    blocks: tuple[jax.Array, ...]  # per block, the adaLN modulation [B or 1, K, 6C]
    final: jax.Array  # the final adaLN modulation [B or 1, K, 2C]
    index: jax.Array | None  # [B, H]: which of the K times each token is at (None: K = 1 or H)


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

    def __call__(self, x: jax.Array, mod: jax.Array, index: jax.Array | None = None) -> jax.Array:
        """``x``: ``[batch, horizon, channel]``; ``mod``: ``self.ada`` of the time features,
        ``[batch or 1, K, 6 channel]``, put on the tokens by ``_on_tokens``. Checkpointed under
        exact guidance's VJP (``rtc.jax.remat``)."""
        if not remat.remat_active():
            return self.forward(x, mod, index)
        graphdef, state = nnx.split(self)  # a pure function of the state for jax.checkpoint

        def pure(state: Any, x: jax.Array, mod: jax.Array, index: jax.Array | None) -> jax.Array:
            return nnx.merge(graphdef, state).forward(x, mod, index)

        return jax.checkpoint(pure, policy=remat.GUIDANCE_REMAT)(state, x, mod, index)

    def forward(self, x: jax.Array, mod: jax.Array, index: jax.Array | None = None) -> jax.Array:
        """The block itself (``__call__`` without the checkpoint)."""
        s1, b1, g1, s2, b2, g2 = jnp.split(_on_tokens(mod, index), 6, axis=-1)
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

    def from_obs(self, obs: jax.Array) -> jax.Array:
        """The observation's part of ``in_proj`` for every token of an example, ``obs [B, O]`` raw
        -> ``[B, C]``: standardised and projected once per example, not per token (with the
        Kinetix levels' 679-D observations it was most of the first layer's cost), and RTC's VJP
        (with respect to the actions) never touches the observation's columns."""
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"obs must be [batch, obs_dim={self.obs_dim}], got {obs.shape}")
        obs = (obs.astype(jnp.float32) - self.obs_mean[...]) / self.obs_std[...]
        return obs @ self.in_proj.kernel[...][self.action_dim :] + self.in_proj.bias[...]

    def embed(self, from_obs: jax.Array, x_t: jax.Array) -> jax.Array:
        """``in_proj`` of every token ``[action, obs]`` -> ``[B, H, C]``, given the observation's
        part ``from_obs [B, C]`` (``self.from_obs``): only the actions' columns run per token."""
        b, h, a = x_t.shape
        return (x_t.reshape(b * h, a) @ self.in_proj.kernel[...][:a]).reshape(b, h, -1) + from_obs[:, None]

    def time_modulations(self, values: jax.Array) -> tuple[tuple[jax.Array, ...], jax.Array]:
        """Every adaLN modulation of the flow times ``values [R, K]``: per block ``[R, K, 6C]`` and
        the final one ``[R, K, 2C]`` (time MLP, then each projection, once per distinct time)."""
        cond = time_embedding(values.astype(jnp.float32), self.cfg.channel_dim)
        cond = nnx.swish(dense(self.time2, nnx.swish(dense(self.time1, cond))))
        return tuple(dense(block.ada, cond) for block in self.blocks), dense(self.final_ada, cond)

    def conditioning(self, obs: jax.Array, t: Any) -> Conditioning:
        """Everything but ``x_t``'s path, for ``t`` ``[B]``, ``[B, H]`` or ``TokenTimes``."""
        b, h = obs.shape[0], self.cfg.horizon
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
        blocks, final = self.time_modulations(values)
        return Conditioning(self.from_obs(obs), blocks, final, index)

    def conditioned(self, cond: Conditioning, x_t: jax.Array) -> jax.Array:
        """The velocity ``[B, H, A]`` at ``x_t [B, H, A]`` under ``cond``."""
        b, h, a = x_t.shape
        if (h, a) != (self.cfg.horizon, self.action_dim):
            raise ValueError(f"x_t must be [batch, {self.cfg.horizon}, {self.action_dim}], got {x_t.shape}")
        if cond.obs.shape[0] != b:
            raise ValueError(f"obs must be [batch={b}, obs_dim={self.obs_dim}], got batch {cond.obs.shape[0]}")
        x = self.embed(cond.obs, x_t.astype(jnp.float32))
        for block, mod in zip(self.blocks, cond.blocks, strict=True):
            x = block(x, mod, cond.index)
        scale, shift = jnp.split(_on_tokens(cond.final, cond.index), 2, axis=-1)
        return dense(self.out_proj, _modulate(self.final_norm(x), scale, shift)).astype(x_t.dtype)

    def __call__(self, obs: jax.Array, x_t: jax.Array, t: jax.Array) -> jax.Array:
        return self.conditioned(self.conditioning(obs, t), x_t)

    def on_grid(self, obs: jax.Array, taus: jax.Array) -> Callable[[jax.Array, jax.Array], jax.Array]:
        """``step(x_t, i)``: the velocity at the sampler's grid time ``taus[i]`` (``taus [n]``, shared
        by the batch), with the observation and all n times conditioned here, once per chunk
        (``rtc.jax.times``): at batch 1 the per-step time MLP and adaLN projections, which read
        more weights than the rest of a step, were a quarter of a chunk's time."""
        from_obs = self.from_obs(obs)
        blocks, final = self.time_modulations(taus[:, None])  # [n, 1, .]

        def step(x_t: jax.Array, i: jax.Array) -> jax.Array:
            def row(table: jax.Array) -> jax.Array:
                return jax.lax.dynamic_slice_in_dim(table, i, 1, axis=0)  # [1, 1, .]: the batch's time

            cond = Conditioning(from_obs, tuple(row(m) for m in blocks), row(final), None)
            return self.conditioned(cond, x_t)

        return step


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
    weights, so one jitted sweep serves any checkpoint; ``schedule``: see ``policy_velocity``.
    A flow-matching Mixer's ``apply`` is marked as accepting ``TokenTimes`` and carries
    ``apply.on_grid(params, obs, taus)`` (``rtc.jax.times``; ``bind`` hands both on)."""
    graphdef, params = nnx.split(model)

    def apply(p: Any, obs: Any, x_t: jax.Array, t: jax.Array) -> jax.Array:
        return policy_velocity(nnx.merge(graphdef, p), schedule)(obs, x_t, t)

    apply.accepts_token_times = schedule is None  # type: ignore[attr-defined]  # see ``bind``
    if schedule is None:  # a diffusion policy's conversion reads the time per step: no grid tables
        apply.on_grid = lambda p, obs, taus: nnx.merge(graphdef, p).on_grid(obs, taus)  # type: ignore[attr-defined]
    return apply, params


def bind(apply: Callable[..., jax.Array], params: Any) -> Callable[..., jax.Array]:
    """The field ``v(obs, x_t, t)`` of ``apply`` (from ``as_velocity_fn``) at ``params``. It keeps
    ``apply``'s ``accepts_token_times`` mark (a flow-matching Mixer's: training-time RTC then
    conditions once per distinct time; a diffusion policy's conversion takes dense times only)
    and its ``on_grid`` (the samplers then condition once per chunk)."""
    from rtc.jax.times import with_token_times

    def field(obs: Any, x_t: jax.Array, t: Any) -> jax.Array:
        return apply(params, obs, x_t, t)

    if not getattr(apply, "accepts_token_times", False):
        return field
    grid = getattr(apply, "on_grid", None)
    return with_token_times(field, None if grid is None else lambda obs, taus: grid(params, obs, taus))
