"""The samplers of ``rtc.jax`` for PyTorch velocity fields: same arguments, same time convention
(tau = 0 noise, tau = 1 data), same mask and guidance weight (``rtc.masks``: one definition).

``velocity_fn(obs, x_t, t) -> v`` with torch tensors, ``x_t``/``v`` ``[batch, horizon, action_dim]``,
``t`` ``[batch]`` (or ``[batch, horizon]`` for ``sample_training_time``). Integer arguments are
Python ints. The guidance VJP goes through the network with ``torch.autograd.grad`` (gradients
with respect to ``x_t`` only, not the weights): it works when the caller is under
``torch.no_grad()`` (we re-enable grad locally) and raises a clear error under
``torch.inference_mode()``, where autograd cannot run.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rtc.masks import check_schedule, guidance_weight, prefix_weights
from rtc.methods import (
    BID_MODE_SIZE,
    GUIDANCE_LIMIT,
    Jacobian,
    Method,
    check_jacobian,
    sample_chunk_with,
    sampler_table,
)
from rtc.validation import check_chunk_args, check_chunk_ndim, check_guidance_weight, check_num_steps, check_shape

VelocityFn = Callable[[Any, torch.Tensor, torch.Tensor], torch.Tensor]


def _velocity(velocity_fn: VelocityFn, obs: Any, x: torch.Tensor, tau: float) -> torch.Tensor:
    t = torch.full((x.shape[0],), tau, dtype=torch.float32, device=x.device)
    v = velocity_fn(obs, x, t)
    if tuple(v.shape) != tuple(x.shape):
        raise ValueError(
            f"velocity_fn must return an array shaped like x_t {tuple(x.shape)} [batch, horizon, action_dim], got {tuple(v.shape)}"
        )
    return v.to(x.dtype)


def _weights(d: int, s: int, h: int, schedule: str, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(prefix_weights(d, s, h, schedule, xp=np), dtype=like.dtype, device=like.device)


def _check(noise: torch.Tensor, prev_chunk: torch.Tensor | None, d: int, s: int, num_steps: int) -> None:
    check_chunk_ndim("noise", tuple(noise.shape))
    check_num_steps(num_steps)
    if prev_chunk is not None:
        check_shape("prev_chunk", tuple(prev_chunk.shape), tuple(noise.shape))
        check_chunk_args(d, s, noise.shape[1])


def _taus(num_steps: int) -> list[float]:
    return [i / num_steps for i in range(num_steps)]


def sample_flow(velocity_fn: VelocityFn, obs: Any, noise: torch.Tensor, num_steps: int) -> torch.Tensor:
    """Plain Euler flow sampling. ``[batch, horizon, action_dim]``."""
    _check(noise, None, 0, 1, num_steps)
    x, dt = noise, 1.0 / num_steps
    for tau in _taus(num_steps):
        x = x + dt * _velocity(velocity_fn, obs, x, tau)
    return x


def guided_velocity(
    velocity_fn: VelocityFn,
    obs: Any,
    x: torch.Tensor,
    tau: float,
    target: torch.Tensor,
    weights: torch.Tensor,
    max_guidance_weight: float,
    jacobian: Jacobian = "vjp",
) -> torch.Tensor:
    """Eq. (2) of the paper; the VJP ``((Y - A1_hat) * W)^T dA1_hat/dA_tau`` by reverse-mode autodiff
    (``jacobian="identity"``: no backward pass, dA1_hat/dA_tau taken as I, as ``rtc.jax``)."""
    check_jacobian(jacobian)
    scale = float(guidance_weight(tau, max_guidance_weight, xp=np))
    if jacobian == "identity":
        v = _velocity(velocity_fn, obs, x, tau)
        w = weights[None, :, None]
        error = torch.where(w > 0, (target - (x + (1.0 - tau) * v)) * w, torch.zeros_like(x))
        return v + scale * error
    if torch.is_inference_mode_enabled():
        raise RuntimeError(
            "RTC guidance needs autograd (a vector-Jacobian product through the velocity network), which "
            "torch.inference_mode() disables; call the sampler under torch.no_grad() instead"
        )
    with torch.enable_grad():
        x_in = x.detach().requires_grad_(True)
        v = _velocity(velocity_fn, obs, x_in, tau)
        x1_hat = x_in + (1.0 - tau) * v
        w = weights[None, :, None]
        error = torch.where(w > 0, (target - x1_hat.detach()) * w, torch.zeros_like(x1_hat))
        (correction,) = torch.autograd.grad(x1_hat, x_in, grad_outputs=error)
    return (v + scale * correction).detach()


def sample_rtc(
    velocity_fn: VelocityFn,
    obs: Any,
    noise: torch.Tensor,
    prev_chunk: torch.Tensor,
    inference_delay: int,
    execution_horizon: int,
    num_steps: int,
    schedule: str = "exp",
    max_guidance_weight: float = GUIDANCE_LIMIT,
    jacobian: Jacobian = "vjp",
    guided_steps: int | None = None,
) -> torch.Tensor:
    """Real-time chunking; see ``rtc.jax.sample_rtc`` for the arguments."""
    _check(noise, prev_chunk, inference_delay, execution_horizon, num_steps)
    if guided_steps is not None and guided_steps < 0:
        raise ValueError(f"guided_steps must be >= 0 (or None: every step), got {guided_steps}")
    check_schedule(schedule)
    check_guidance_weight(max_guidance_weight)
    w = _weights(inference_delay, execution_horizon, noise.shape[1], schedule, noise)
    target = prev_chunk.to(noise.dtype)
    x, dt = noise, 1.0 / num_steps
    for i, tau in enumerate(_taus(num_steps)):
        if guided_steps is None or i < guided_steps:
            x = x + dt * guided_velocity(velocity_fn, obs, x, tau, target, w, max_guidance_weight, jacobian)
        else:
            x = x + dt * _velocity(velocity_fn, obs, x, tau)
    return x


def sample_inpaint(
    velocity_fn: VelocityFn,
    obs: Any,
    noise: torch.Tensor,
    prev_chunk: torch.Tensor,
    inference_delay: int,
    execution_horizon: int,
    num_steps: int,
    schedule: str = "hard",
) -> torch.Tensor:
    """Diffuser-style overwrite inpainting; see ``rtc.jax.sample_inpaint``."""
    _check(noise, prev_chunk, inference_delay, execution_horizon, num_steps)
    check_schedule(schedule)
    w = _weights(inference_delay, execution_horizon, noise.shape[1], schedule, noise)[None, :, None]
    target = torch.where(w > 0, prev_chunk.to(noise.dtype), torch.zeros_like(noise))

    def overwrite(x: torch.Tensor, tau: float) -> torch.Tensor:
        return w * ((1.0 - tau) * noise + tau * target) + (1.0 - w) * x

    x, dt = noise, 1.0 / num_steps
    for tau in _taus(num_steps):
        x = overwrite(x, tau)
        x = x + dt * _velocity(velocity_fn, obs, x, tau)
    return overwrite(x, 1.0)


def sample_training_time(
    velocity_fn: VelocityFn,
    obs: Any,
    noise: torch.Tensor,
    prev_chunk: torch.Tensor,
    inference_delay: int,
    num_steps: int,
) -> torch.Tensor:
    """Training-time RTC: the first d actions held at ``prev_chunk`` with flow time 1 (per-token ``t``)."""
    check_chunk_ndim("noise", tuple(noise.shape))
    check_shape("prev_chunk", tuple(prev_chunk.shape), tuple(noise.shape))
    check_num_steps(num_steps)
    b, h, _ = noise.shape
    if not 0 <= inference_delay <= h:
        raise ValueError(f"inference_delay must satisfy 0 <= d <= horizon = {h}, got {inference_delay}")
    prefix = (torch.arange(h, device=noise.device) < inference_delay)[None, :]
    target = prev_chunk.to(noise.dtype)

    def clamp(x: torch.Tensor) -> torch.Tensor:
        return torch.where(prefix[..., None], target, x)

    x, dt = noise, 1.0 / num_steps
    for tau in _taus(num_steps):
        x = clamp(x)
        t = torch.where(prefix, 1.0, tau).to(torch.float32).expand(b, h)
        x = x + dt * velocity_fn(obs, x, t).to(x.dtype)
    return clamp(x)


def sample_bid(
    velocity_fn: VelocityFn,
    obs: Any,
    noise: torch.Tensor,
    prev_chunk: torch.Tensor,
    inference_delay: int,
    execution_horizon: int,
    num_steps: int,
    mode_size: int = BID_MODE_SIZE,
    weak_velocity_fn: VelocityFn | None = None,
) -> torch.Tensor:
    """Bidirectional decoding with the same selection rule as ``rtc.jax.sample_bid``."""
    check_chunk_ndim("noise", tuple(noise.shape), ndim=4)
    check_num_steps(num_steps)
    check_shape("prev_chunk", tuple(prev_chunk.shape), tuple(noise.shape[1:]))
    check_chunk_args(inference_delay, execution_horizon, noise.shape[2])
    n, b = noise.shape[:2]
    if weak_velocity_fn is not None and not 1 <= mode_size <= n:
        raise ValueError(f"mode_size must satisfy 1 <= mode_size <= num_samples = {n}, got {mode_size}")
    w = _weights(inference_delay, execution_horizon, noise.shape[2], "exp", noise)
    tiled = _tile(obs, n)

    def many(fn: VelocityFn) -> torch.Tensor:
        return sample_flow(fn, tiled, noise.reshape(n * b, *noise.shape[2:]), num_steps).reshape(noise.shape)

    def backward(c: torch.Tensor) -> torch.Tensor:
        safe = torch.where(w[None, None, :, None] > 0, prev_chunk[None].to(c.dtype), c)
        return (torch.linalg.vector_norm(c - safe, dim=-1) * w).sum(-1)  # [n, b]

    def lowest(loss: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        idx = torch.topk(-loss.T, mode_size, dim=1).indices.T  # [k, b]
        return torch.take_along_dim(c, idx[:, :, None, None], dim=0)

    def summed_dist(c: torch.Tensor, refs: torch.Tensor) -> torch.Tensor:  # [n, b]
        return torch.linalg.vector_norm(c[:, None] - refs[None], dim=-1).sum((1, 3))

    strong = many(velocity_fn)
    loss = backward(strong)
    if weak_velocity_fn is not None:
        weak = many(weak_velocity_fn)
        contrast = summed_dist(strong, lowest(loss, strong)) - summed_dist(strong, lowest(backward(weak), weak))
        loss = loss + contrast / n
    best = torch.argmin(loss, dim=0)
    return torch.take_along_dim(strong, best[None, :, None, None], dim=0)[0]


def sample_vlash(
    velocity_fn: VelocityFn,
    forecast_obs: Any,
    noise: torch.Tensor,
    prev_chunk: torch.Tensor,
    inference_delay: int,
    num_steps: int,
) -> torch.Tensor:
    """VLASH, as ``rtc.jax.vlash.sample_vlash``: plain sampling from the forecast observation,
    placed after the first d actions of ``prev_chunk``."""
    check_chunk_ndim("noise", tuple(noise.shape))
    check_shape("prev_chunk", tuple(prev_chunk.shape), tuple(noise.shape))
    h = noise.shape[1]
    if not 0 <= inference_delay <= h:
        raise ValueError(f"inference_delay must satisfy 0 <= d <= horizon = {h}, got {inference_delay}")
    new = sample_flow(velocity_fn, forecast_obs, noise, num_steps)
    return torch.cat([prev_chunk[:, :inference_delay].to(new.dtype), new[:, : h - inference_delay]], dim=1)


def _tile(obs: Any, n: int) -> Any:
    if isinstance(obs, torch.Tensor):
        return torch.cat([obs] * n, dim=0)
    if isinstance(obs, dict):
        return {k: _tile(v, n) for k, v in obs.items()}
    if isinstance(obs, (list, tuple)):
        return type(obs)(_tile(v, n) for v in obs)
    raise TypeError(f"obs must be a tensor or a dict/list/tuple of tensors, got {type(obs).__name__}")


def reversed_time(velocity_fn: VelocityFn) -> VelocityFn:
    """Adapt a field written in the other convention (t = 1 noise, t = 0 data, as openpi's and
    LeRobot's pi0 code): ``x_t = t noise + (1 - t) actions``, ``v' = noise - actions = dx/dt'``.

    With ``tau = 1 - t'`` and ``dx/dtau = -dx/dt'``, ours is ``v(obs, x, tau) = -v'(obs, x, 1 - tau)``.
    """

    def ours(obs: Any, x_t: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        return -velocity_fn(obs, x_t, 1.0 - tau)

    return ours


def sample_chunk(
    method: Method,
    velocity_fn: VelocityFn,
    obs: Any,
    noise: Callable[..., torch.Tensor],
    prev_chunk: torch.Tensor | None,
    inference_delay: int,
    execution_horizon: int,
    num_steps: int,
    **options: Any,
) -> torch.Tensor:
    """One chunk for a registered method (``rtc.methods``), as ``rtc.jax.sample_chunk``: the dispatch
    and the ``options`` (``max_guidance_weight``, ``bid_samples``, ``bid_mode_size``,
    ``weak_velocity_fn``) are ``rtc.methods.sample_chunk_with``'s. ``noise(*lead)``: a fresh
    ``[*lead, batch, horizon, action_dim]`` tensor (BID asks for ``bid_samples`` leading samples)."""
    args = (prev_chunk, inference_delay, execution_horizon, num_steps)
    return sample_chunk_with(SAMPLERS, method, velocity_fn, obs, noise, *args, **options)


# this backend's samplers, by kind (``rtc.methods.Sampler``)
SAMPLERS = sampler_table(sample_flow, sample_rtc, sample_bid, sample_inpaint, sample_training_time, sample_vlash)
