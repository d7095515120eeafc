r"""Diffusion (DDPM/DDIM) action policies as velocity fields, so every sampler and method runs on them.

A diffusion policy is a network ``net(obs, x_k, k)`` trained on the variance-preserving (VP) path
of a discrete noise schedule: ``x_k = sqrt(abar_k) x1 + sqrt(1 - abar_k) eps`` for the training
timesteps ``k = 0 .. K-1`` (``k = 0`` least noisy, ``abar`` decreasing), predicting ``eps``
(``"epsilon"``), ``x1`` (``"sample"``) or ``v = sqrt(abar) eps - sqrt(1 - abar) x1``
(``"v_prediction"``), with ``diffusers``' names and schedules.

**The conversion is exact, not an approximation.** This package's flow path is
``x_tau = tau x1 + (1 - tau) eps`` (tau = 0 noise, tau = 1 data). Both paths are the same data
scaled and noised; they differ by a scale and a time change. With

    n(tau) = sqrt(tau^2 + (1 - tau)^2),   a = tau / n,   sigma = (1 - tau) / n,

``x_tau / n = a x1 + sigma eps`` and ``a^2 + sigma^2 = 1``: the flow point at tau, divided by
``n(tau)``, is the VP point whose noise level is ``abar = a^2 = tau^2 / (tau^2 + (1 - tau)^2)``
(the same signal-to-noise ratio ``tau / (1 - tau)``). So at flow time tau we call the network at the
timestep whose ``abar`` is ``a^2``, read off its estimates of ``x1`` and ``eps``
(``x1 = (x_vp - sigma eps) / a`` for an eps-network, and so on) and return the flow velocity
``d x_tau / d tau = x1 - eps``. For the exact predictor of a data distribution this *is* the exact
flow-matching field of that distribution (``tests/test_diffusion.py`` checks it on a Gaussian
mixture); for a learned network it is the field the network implies. Euler on it is one
discretisation of the same probability-flow ODE that DDIM discretises (DDIM with eta = 0 and the
converted Euler sampler meet as the step count grows: tested).

**Continuous tau to a discrete timestep.** ``abar(tau)`` rarely equals a table entry. Two choices:

- ``"nearest"`` (default): the nearest integer timestep, and tau itself is snapped to that
  timestep's flow time, so the point is read at a noise level the network was trained on (an
  error of at most half a training step in time). Every DDPM network was trained on integer
  timesteps only, so this is the safe reading.
- ``"continuous"``: the fractional timestep ``k*`` at which the table, linearly interpolated in
  ``abar``, equals ``abar(tau)``, given to the network as a float. Exact for the exact predictor
  (the tests) and for networks trained with continuous time; for a network trained on integers
  it is right only if its timestep embedding is smooth between them, and the benchmark's Mixer,
  whose sinusoidal time features reach periods under one training step, is not: read
  continuously it solves far less of the obstacle task (docs/notes/2026-12-18-numbers-from-the-code.md).

Outside the schedule's range (tau below the flow time of ``k = K-1``, e.g. tau = 0, pure noise:
``abar_{K-1}`` is small but not 0; or above that of ``k = 0``) tau is clamped to the range: the
network is read at its own last (first) timestep, as DDIM's first step reads ``x_T`` at ``T``.
At that first step an eps-network's ``x1 = (x - sigma eps) / a`` divides by a small ``a``, as
DDIM's does; ``clip_sample`` (``diffusers``' option, e.g. 1.0 for actions normalised to
[-1, 1]) clips that ``x1`` and recomputes ``eps`` from it.

The schedule tables are NumPy (one definition); ``rtc.jax.diffusion`` and ``rtc.torch.diffusion``
wrap networks with the arithmetic below, which works on either backend's arrays.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

Prediction = Literal["epsilon", "sample", "v_prediction"]
TimestepMode = Literal["continuous", "nearest"]
BetaSchedule = Literal["linear", "scaled_linear", "squaredcos_cap_v2"]


def _choice(name: str, value: Any, kind: Any) -> None:
    if value not in get_args(kind):
        raise ValueError(f"{name} must be one of {get_args(kind)}, got {value!r}")


def _cosine_betas(num_train_timesteps: int, max_beta: float = 0.999) -> np.ndarray:
    """``squaredcos_cap_v2`` (Nichol & Dhariwal): betas from ``abar(t) = cos((t + 0.008) / 1.008 * pi / 2)^2``."""

    def abar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    n = num_train_timesteps
    return np.array([min(1 - abar((i + 1) / n) / abar(i / n), max_beta) for i in range(n)], dtype=np.float64)


@dataclasses.dataclass(frozen=True, eq=False)
class NoiseSchedule:
    """``abar_k`` for the training timesteps ``k = 0 .. K-1`` (float64, strictly decreasing)."""

    alphas_cumprod: np.ndarray

    def __post_init__(self) -> None:
        abar = np.asarray(self.alphas_cumprod, dtype=np.float64)
        if abar.ndim != 1 or len(abar) < 2:
            raise ValueError(f"alphas_cumprod must be 1-D with >= 2 timesteps, got shape {abar.shape}")
        if not (np.all(np.diff(abar) < 0) and abar[0] < 1 and abar[-1] > 0):
            raise ValueError("alphas_cumprod must decrease strictly inside (0, 1) (k = 0 is the least noisy)")
        object.__setattr__(self, "alphas_cumprod", abar)

    @classmethod
    def from_betas(
        cls,
        beta_schedule: BetaSchedule = "linear",
        num_train_timesteps: int = 1000,
        beta_start: float = 1e-4,
        beta_end: float = 0.02,
    ) -> NoiseSchedule:
        """The schedules of ``diffusers``' DDPM/DDIM schedulers, with their defaults."""
        _choice("beta_schedule", beta_schedule, BetaSchedule)
        if num_train_timesteps < 2:
            raise ValueError(f"num_train_timesteps must be >= 2, got {num_train_timesteps}")
        if not 0 < beta_start <= beta_end < 1:
            raise ValueError(f"need 0 < beta_start <= beta_end < 1, got {beta_start} and {beta_end}")
        n = num_train_timesteps
        if beta_schedule == "linear":
            betas = np.linspace(beta_start, beta_end, n, dtype=np.float64)
        elif beta_schedule == "scaled_linear":
            betas = np.linspace(beta_start**0.5, beta_end**0.5, n, dtype=np.float64) ** 2
        else:
            betas = _cosine_betas(n)
        return cls(np.cumprod(1.0 - betas))

    @classmethod
    def from_diffusers_config(cls, config: Mapping[str, Any] | str | Path) -> NoiseSchedule:
        """From a ``diffusers`` scheduler config (a dict, or the path of its ``scheduler_config.json``)."""
        config = _config(config)
        if config.get("rescale_betas_zero_snr"):
            raise ValueError(
                "rescale_betas_zero_snr=True makes the last timestep pure noise (abar = 0), where an "
                "eps-network's x1 cannot be read off; use a schedule without it"
            )
        if config.get("trained_betas") is not None:
            return cls(np.cumprod(1.0 - np.asarray(config["trained_betas"], dtype=np.float64)))
        return cls.from_betas(
            config.get("beta_schedule", "linear"),
            int(config.get("num_train_timesteps", 1000)),
            float(config.get("beta_start", 1e-4)),
            float(config.get("beta_end", 0.02)),
        )

    @property
    def num_train_timesteps(self) -> int:
        return len(self.alphas_cumprod)

    @property
    def flow_times(self) -> np.ndarray:
        """The flow time of each training timestep, ``tau_k = a_k / (a_k + sigma_k)`` (decreasing in k)."""
        a, sigma = np.sqrt(self.alphas_cumprod), np.sqrt(1.0 - self.alphas_cumprod)
        return a / (a + sigma)


def _config(config: Mapping[str, Any] | str | Path) -> Mapping[str, Any]:
    return config if isinstance(config, Mapping) else json.loads(Path(config).read_text())


def vp_coefficients(tau: Any) -> tuple[Any, Any, Any]:
    """``(a, sigma, n)`` with ``x_tau / n = a x1 + sigma eps`` (arithmetic only: any backend's arrays)."""
    n = (tau * tau + (1.0 - tau) * (1.0 - tau)) ** 0.5
    return tau / n, (1.0 - tau) / n, n


def estimates(
    pred: Any, x_vp: Any, a: Any, sigma: Any, prediction: Prediction, clip: Callable[[Any], Any] | None = None
) -> tuple[Any, Any]:
    """``(x1, eps)`` implied by a network's output at the VP point ``x_vp = a x1 + sigma eps``;
    ``clip`` (if given) clips ``x1`` and ``eps`` follows from it."""
    if prediction == "epsilon":
        x1, eps = (x_vp - sigma * pred) / a, pred
    elif prediction == "sample":
        x1, eps = pred, (x_vp - a * pred) / sigma
    elif prediction == "v_prediction":
        x1, eps = a * x_vp - sigma * pred, sigma * x_vp + a * pred
    else:
        raise ValueError(f"prediction must be one of {get_args(Prediction)}, got {prediction!r}")
    if clip is not None:
        x1 = clip(x1)
        eps = (x_vp - a * x1) / sigma
    return x1, eps


def prediction_target(x1: Any, eps: Any, a: Any, sigma: Any, prediction: Prediction) -> Any:
    """What a network trained with ``prediction`` should output at ``a x1 + sigma eps`` (the
    training objective's target; the inverse of ``estimates``)."""
    if prediction == "epsilon":
        return eps
    if prediction == "sample":
        return x1
    if prediction == "v_prediction":
        return a * eps - sigma * x1
    raise ValueError(f"prediction must be one of {get_args(Prediction)}, got {prediction!r}")


@dataclasses.dataclass(frozen=True)
class DiffusionSpec:
    """How a diffusion network is read: its prediction type, timestep input, and x1 clipping."""

    prediction: Prediction = "epsilon"
    timestep: TimestepMode = "nearest"
    clip_sample: float | None = None

    def __post_init__(self) -> None:
        _choice("prediction", self.prediction, Prediction)
        _choice("timestep", self.timestep, TimestepMode)
        if self.clip_sample is not None and self.clip_sample <= 0:
            raise ValueError(f"clip_sample must be > 0 (or None: no clipping), got {self.clip_sample}")

    @classmethod
    def from_diffusers_config(
        cls, config: Mapping[str, Any] | str | Path, timestep: TimestepMode = "nearest"
    ) -> DiffusionSpec:
        """The prediction type and clipping a ``diffusers`` scheduler config samples with
        (``DDPMScheduler`` clips ``x1`` to +-1 by default)."""
        config = _config(config)
        clip = float(config.get("clip_sample_range", 1.0)) if config.get("clip_sample", False) else None
        return cls(config.get("prediction_type", "epsilon"), timestep, clip)


DEFAULT_SPEC = DiffusionSpec()  # eps-prediction, nearest timestep, no clipping
