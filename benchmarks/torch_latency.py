"""RTC vs vanilla sampling in torch for a transformer action expert (H = 50, 14-D actions).

Run: ``.venv/bin/python benchmarks/torch_latency.py [--width 512 --layers 6 --repeats 10]``

The action expert is a pre-norm transformer over the 50 action tokens plus one observation token,
time-conditioned by an added embedding: pi0's action-expert shape scaled to what a 2-core CPU runs
(pi0's expert is ~300M parameters: width 1024, 18 layers). Same run, same inputs: per-chunk latency
of ``sample_flow``, ``sample_rtc`` (a VJP through the network per step) and ``sample_training_time``;
the paper reports 2.5x per denoising step for RTC.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch
from torch import nn

from rtc.dev.timing import time_calls
from rtc.torch import sample_flow, sample_rtc, sample_training_time


class ActionExpert(nn.Module):
    def __init__(self, horizon: int, action_dim: int, obs_dim: int, width: int, layers: int) -> None:
        super().__init__()
        self.inp = nn.Linear(action_dim, width)
        self.obs = nn.Linear(obs_dim, width)
        self.time = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))
        self.pos = nn.Parameter(torch.randn(horizon + 1, width) * 0.02)
        layer = nn.TransformerEncoderLayer(
            width, max(1, width // 64), 4 * width, dropout=0.0, batch_first=True, norm_first=True
        )
        self.body = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.out = nn.Linear(width, action_dim)
        self.width = width

    def forward(self, obs: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        t = t[:, None] if t.ndim == 1 else t  # [B, 1] or [B, H]
        freqs = torch.exp(torch.linspace(0, math.log(1000.0), self.width // 2, device=x_t.device))
        emb = torch.cat([torch.sin(t[..., None] * freqs), torch.cos(t[..., None] * freqs)], -1)
        tokens = torch.cat([self.obs(obs)[:, None], self.inp(x_t) + self.time(emb)], 1) + self.pos
        return self.out(self.body(tokens)[:, 1:])


def timed(fn, repeats: int) -> float:
    """Median milliseconds per call (``rtc.dev.timing``)."""
    return float(np.median(time_calls(fn, repeats))) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--layers", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    torch.manual_seed(0)
    h, a, o = 50, 14, 32
    model = ActionExpert(h, a, o, args.width, args.layers).eval()
    params = sum(p.numel() for p in model.parameters())
    obs, noise, prev = torch.randn(1, o), torch.randn(1, h, a), torch.randn(1, h, a)
    d, s = 6, 25  # the paper's real-world setting: d ~ 6 at 50 Hz, s = 25
    with torch.no_grad():
        t_flow = timed(lambda: sample_flow(model, obs, noise, 5), args.repeats)
        t_rtc = timed(lambda: sample_rtc(model, obs, noise, prev, d, s, 5), args.repeats)
        t_tt = timed(lambda: sample_training_time(model, obs, noise, prev, d, 5), args.repeats)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads; action expert {params / 1e6:.1f}M params, H={h}, A={a}, n=5"
    )
    print(f"{'sampler':<16} {'ms/chunk':>9} {'vs flow':>8}")
    for name, t in (("sample_flow", t_flow), ("sample_rtc", t_rtc), ("training_time", t_tt)):
        print(f"{name:<16} {t:>9.1f} {t / t_flow:>7.2f}x")


if __name__ == "__main__":
    main()
