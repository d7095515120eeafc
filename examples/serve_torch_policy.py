"""Serve your own torch policy with every RTC method: a factory for ``rtc serve --policy``.

    rtc serve --policy examples/serve_torch_policy.py:factory --policy-arg hidden=64,seed=0

The factory returns a ``ServedModel``: a velocity field in rtc's convention (``v(obs, x_t, t)``,
tau = 0 noise, tau = 1 data), its horizon, action dimension and observation spec. rtc wraps it
per method (naive, rtc, hard, bid, ...) and guides through the network with torch autograd. Here
the network is an untrained MLP so the file runs anywhere; replace it with your own (load its
``state_dict``), keeping the call signature. A diffusion network goes through
``rtc.torch.diffusion.velocity_field`` first (examples/torch_diffusion_policy.py).
"""

from __future__ import annotations

import torch

from rtc.serving.policies import ServedModel
from rtc.serving.spec import ArraySpec

H, A, OBS = 8, 2, 3


class ChunkFlowNet(torch.nn.Module):
    """``forward(obs [B, OBS], x_t [B, H, A], t [B]) -> v [B, H, A]``: an MLP over the whole chunk."""

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(
            torch.nn.Linear(OBS + H * A + 1, hidden),
            torch.nn.SiLU(),
            torch.nn.Linear(hidden, H * A),
        )

    def forward(self, obs: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        inp = torch.cat([obs.to(torch.float32), x_t.flatten(1), t[:, None]], dim=-1)
        return self.net(inp).reshape(x_t.shape)


def factory(hidden: int = 64, seed: int = 0) -> ServedModel:
    torch.manual_seed(seed)
    model = ChunkFlowNet(hidden).eval()
    return ServedModel(model, H, A, ArraySpec((OBS,)), name=f"example-torch-mlp-{hidden}", backend="torch")
