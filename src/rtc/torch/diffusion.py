"""A torch diffusion network as a velocity field: ``rtc.jax.diffusion``'s conversion (derivation
in ``rtc.diffusion``) with torch ops, so ``rtc.torch``'s samplers and methods run on it.

``net(obs, x_k, k) -> prediction`` with torch tensors: ``x_k`` ``[batch, horizon, action_dim]``,
``k`` ``[batch]`` (float32 fractional timesteps, or int64 for ``timestep="nearest"``). A network
in LeRobot's or Diffusion Policy's style (``model(sample, timestep, global_cond=...)``) is one
lambda away: ``net = lambda obs, x, k: model(x, k, global_cond=obs)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from rtc.diffusion import DEFAULT_SPEC, DiffusionSpec, NoiseSchedule, estimates, vp_coefficients
from rtc.torch.sampling import VelocityFn

DiffusionNet = Callable[[Any, torch.Tensor, torch.Tensor], torch.Tensor]


def _interp(x: torch.Tensor, xp: torch.Tensor, fp: torch.Tensor) -> torch.Tensor:
    """``numpy.interp`` for increasing ``xp`` (clamped at the ends)."""
    x = x.clamp(xp[0], xp[-1])
    i = torch.searchsorted(xp, x).clamp(1, len(xp) - 1)
    lo, hi = xp[i - 1], xp[i]
    w = (x - lo) / (hi - lo)
    return fp[i - 1] + w * (fp[i] - fp[i - 1])


def timestep_of(schedule: NoiseSchedule, tau: torch.Tensor, spec: DiffusionSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """``(k, tau read)`` as ``rtc.jax.diffusion.timestep_of``."""
    times = torch.as_tensor(schedule.flow_times, dtype=torch.float32, device=tau.device)
    tau = tau.to(torch.float32).clamp(times[-1], times[0])
    a, _, _ = vp_coefficients(tau)
    abar = torch.as_tensor(schedule.alphas_cumprod[::-1].copy(), dtype=torch.float32, device=tau.device)
    ks = torch.arange(schedule.num_train_timesteps - 1, -1, -1, dtype=torch.float32, device=tau.device)
    k = _interp(a * a, abar, ks)
    if spec.timestep == "nearest":
        k = torch.round(k).to(torch.int64)
        tau = times[k]
    return k, tau


def velocity_field(net: DiffusionNet, schedule: NoiseSchedule, spec: DiffusionSpec = DEFAULT_SPEC) -> VelocityFn:
    """``v(obs, x_tau, tau)`` of this package's flow convention for a torch diffusion network."""
    clip = None if spec.clip_sample is None else (lambda x1: x1.clamp(-spec.clip_sample, spec.clip_sample))

    def velocity(obs: Any, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        k, tau = timestep_of(schedule, t, spec)
        a, sigma, n = (c[:, None, None] for c in vp_coefficients(tau))
        x_vp = x.to(torch.float32) / n
        pred = net(obs, x_vp.to(x.dtype), k).to(torch.float32)
        x1, eps = estimates(pred, x_vp, a, sigma, spec.prediction, clip)
        return (x1 - eps).to(x.dtype)

    return velocity
