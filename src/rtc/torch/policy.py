"""A torch velocity field as a runtime policy (NumPy in and out), like ``rtc.runtime.VelocityPolicy``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rtc.methods import BID_MODE_SIZE, BID_SAMPLES, FLOW_STEPS, GUIDANCE_LIMIT, POLICY_METHODS, get_method
from rtc.torch import sampling


class TorchVelocityPolicy:
    """``method``: as ``VelocityPolicy``. ``obs`` (one, unbatched) is turned into tensors on ``device``
    by ``obs_to_tensor`` (default: ``torch.as_tensor(obs)[None]``); noise comes from a seeded generator."""

    def __init__(
        self,
        velocity_fn: sampling.VelocityFn,
        horizon: int,
        action_dim: int,
        method: str = "rtc",
        num_steps: int = FLOW_STEPS,
        max_guidance_weight: float = GUIDANCE_LIMIT,
        bid_samples: int = BID_SAMPLES,
        mode_size: int = BID_MODE_SIZE,
        weak_velocity_fn: sampling.VelocityFn | None = None,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        obs_to_tensor: Callable[[Any], Any] | None = None,
        seed: int = 0,
    ) -> None:
        self.spec = get_method(method, among=POLICY_METHODS)
        self.spec.weak_field(weak_velocity_fn)  # fail at construction, not at the first guided call
        self.velocity_fn, self.horizon, self.action_dim, self.method = velocity_fn, horizon, action_dim, method
        self.num_steps, self.max_guidance_weight, self.bid_samples, self.mode_size = (
            num_steps,
            max_guidance_weight,
            bid_samples,
            mode_size,
        )
        self.weak_velocity_fn, self.device, self.dtype = weak_velocity_fn, torch.device(device), dtype
        self.obs_to_tensor = obs_to_tensor or (lambda o: torch.as_tensor(np.asarray(o), device=self.device)[None])
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def _noise(self, *lead: int) -> torch.Tensor:
        shape = (*lead, 1, self.horizon, self.action_dim)
        return torch.randn(shape, generator=self.generator, device=self.device, dtype=torch.float32).to(self.dtype)

    @torch.no_grad()
    def infer(
        self, obs: Any, prev_chunk: np.ndarray | None, inference_delay: int, execution_horizon: int
    ) -> np.ndarray:
        o = self.obs_to_tensor(obs)
        prev = None
        if prev_chunk is not None:
            prev = torch.as_tensor(prev_chunk, device=self.device, dtype=self.dtype)[None]
        out = sampling.sample_chunk(
            self.spec,
            self.velocity_fn,
            o,
            self._noise,
            prev,
            inference_delay,
            execution_horizon,
            self.num_steps,
            max_guidance_weight=self.max_guidance_weight,
            bid_samples=self.bid_samples,
            bid_mode_size=self.mode_size,
            weak_velocity_fn=self.weak_velocity_fn,
        )
        return out[0].float().cpu().numpy()
