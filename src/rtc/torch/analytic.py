"""Torch twins of ``rtc.models.analytic``'s fields (same parameters), for parity tests and examples."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from rtc.models.analytic import GaussianMixtureField, NonlinearField


class TorchNonlinearField:
    def __init__(self, field: NonlinearField, device: str = "cpu") -> None:
        self.w1, self.b1, self.w2 = (torch.as_tensor(p, device=device) for p in (field.w1, field.b1, field.w2))
        self.horizon = field.horizon

    def __call__(self, obs: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        b = x_t.shape[0]
        t = (t[:, None] if t.ndim == 1 else t).expand(b, self.horizon).to(torch.float32)
        inp = torch.cat([x_t.reshape(b, -1).to(torch.float32), obs, t], dim=-1)
        h = torch.tanh(inp @ self.w1 + self.b1)
        return (h @ self.w2).reshape(x_t.shape).to(x_t.dtype) - x_t


class TorchGaussianMixtureField:
    """The exact mixture field in torch; the mode means come from the JAX field (they do not
    depend on ``x_t``, so no gradient has to flow through them)."""

    def __init__(self, field: GaussianMixtureField) -> None:
        self.field = field
        self.std2 = torch.as_tensor(np.asarray(field.stds, np.float32)) ** 2
        self.log_w = torch.log(torch.as_tensor(np.asarray(field.mode_weights, np.float32)))

    def __call__(self, obs: Any, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        mu = torch.as_tensor(np.array(self.field.means_fn(np.asarray(obs))), device=x_t.device)  # [B, K, H, A]
        t = t.to(torch.float32)[:, None, None, None]
        std2 = self.std2.to(x_t.device)[None, :, None, None]
        var = (1 - t) ** 2 + t**2 * std2
        diff = x_t.to(torch.float32)[:, None] - t * mu
        dim = x_t.shape[1] * x_t.shape[2]
        log_p = (
            self.log_w.to(x_t.device)[None]
            - 0.5 * (diff**2).sum((2, 3)) / var[:, :, 0, 0]
            - 0.5 * dim * torch.log(var[:, :, 0, 0])
        )
        post = torch.softmax(log_p, dim=1)[:, :, None, None]
        return (post * (mu + (t * std2 - (1 - t)) / var * diff)).sum(1).to(x_t.dtype)
