"""A2C2's correction head in torch: a trained ``rtc.models.correction.CorrectionHead`` for a torch
control stack, equal to the JAX head to float precision (tested). Inference only: the head is
trained in JAX (``rtc.training.correction``), then read here; the forward pass is
``rtc.models.correction.apply_weights``, the same one the NumPy runtime corrector runs."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from rtc.models.correction import CorrectionHead, apply_weights, head_weights


class TorchCorrection:
    """``head(obs [..., O], base [..., A], index [...], delay [...]) -> residual [..., A]`` in torch."""

    def __init__(self, head: CorrectionHead, device: str | torch.device = "cpu") -> None:
        self.weights = head_weights(head, lambda a: torch.tensor(a, device=device))  # copies: JAX arrays are read-only

    @torch.no_grad()
    def __call__(self, obs: torch.Tensor, base: torch.Tensor, index: torch.Tensor, delay: torch.Tensor) -> torch.Tensor:
        return apply_weights(self.weights, obs, base, index, delay, xp=torch)

    def corrector(self) -> Any:
        """The runtime's per-step correction (``rtc.runtime.execution.Corrector``), NumPy in and out."""

        def run(obs: Any, base: np.ndarray, index: int, delay: int) -> np.ndarray:
            o = torch.as_tensor(np.ravel(np.asarray(obs, np.float32)))
            b = torch.as_tensor(np.asarray(base, np.float32))
            out = b + self(o, b, torch.tensor(index), torch.tensor(delay))
            return out.numpy().astype(np.asarray(base).dtype)

        return run
