"""A2C2's correction head in torch: a trained ``rtc.correction.CorrectionHead`` for a torch
control stack, equal to the JAX head to float precision (tested). Inference only: the head is
trained in JAX (``rtc.training.correction``), then read here."""

from __future__ import annotations

from typing import Any

import flax.nnx as nnx
import numpy as np
import torch

from rtc.correction import CorrectionHead, features


class TorchCorrection:
    """``head(obs [..., O], base [..., A], index [...], delay [...]) -> residual [..., A]`` in torch."""

    def __init__(self, head: CorrectionHead, device: str | torch.device = "cpu") -> None:
        state = nnx.to_pure_dict(nnx.state(head))

        def tensor(x: Any) -> torch.Tensor:
            return torch.tensor(np.array(x, np.float32), device=device)  # a copy: JAX arrays are read-only

        self.horizon = head.horizon
        self.hidden = [(tensor(v["kernel"]), tensor(v["bias"])) for _, v in sorted(state["hidden"].items())]
        self.out = (tensor(state["out"]["kernel"]), tensor(state["out"]["bias"]))
        self.obs_mean, self.obs_std = tensor(state["obs_mean"]), tensor(state["obs_std"])

    @torch.no_grad()
    def __call__(self, obs: torch.Tensor, base: torch.Tensor, index: torch.Tensor, delay: torch.Tensor) -> torch.Tensor:
        norm = (obs - self.obs_mean) / self.obs_std
        x = features(norm, base, index, delay, self.horizon, xp=torch)
        for kernel, bias in self.hidden:
            x = torch.nn.functional.gelu(x @ kernel + bias, approximate="tanh")  # jax.nn.gelu's default
        kernel, bias = self.out
        return x @ kernel + bias

    def corrector(self) -> Any:
        """The runtime's per-step correction (``rtc.runtime.execution.Corrector``), NumPy in and out."""

        def run(obs: Any, base: np.ndarray, index: int, delay: int) -> np.ndarray:
            o = torch.as_tensor(np.ravel(np.asarray(obs, np.float32)))
            b = torch.as_tensor(np.asarray(base, np.float32))
            out = b + self(o, b, torch.tensor(index), torch.tensor(delay))
            return out.numpy().astype(np.asarray(base).dtype)

        return run
