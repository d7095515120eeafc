"""A torch noise-prediction policy in LeRobot's / Diffusion Policy's style, run with real-time chunking.

    python examples/torch_diffusion_policy.py

The network has the signature of LeRobot's ``DiffusionConditionalUnet1d`` (``model(sample,
timestep, global_cond) -> eps``) and is trained with ``diffusers``' ``DDPMScheduler`` exactly as a
diffusion policy is; nothing in training knows about rtc. Serving it with RTC is three lines:
the schedule and the prediction type from the scheduler's config, and a lambda that adapts the
network's signature to ``net(obs, x_k, k)`` (``rtc.torch.diffusion``).

The demonstrations are bimodal (every chunk is all +0.8 or all -0.8), so a policy that ignores the
chunk it is executing flips modes half the time; RTC keeps the committed prefix. Measured here
(1500 training steps, 64 chunks each): naive flips 45%, exact RTC 12%, rtc_identity 0%. Exact
RTC's guidance goes through the network's Jacobian, which an eps-network makes ill-conditioned at
high noise (its x1 estimate divides by sqrt(abar), 5e-4 at this schedule's last timestep, where
the clipping then zeroes the gradient); rtc_identity skips that Jacobian. A flow-matching network
of the same size and data flips 0% with exact RTC (README, "Diffusion policies").
"""

from __future__ import annotations

import math

import numpy as np
import torch
from diffusers import DDPMScheduler

from rtc.diffusion import DiffusionSpec, NoiseSchedule
from rtc.torch.diffusion import velocity_field
from rtc.torch.policy import TorchVelocityPolicy

H, A, OBS = 8, 2, 1


class NoisePredictor(torch.nn.Module):
    """``model(sample [B, H, A], timestep [B], global_cond [B, OBS]) -> eps [B, H, A]``."""

    def __init__(self, width: int = 128, embed: int = 16) -> None:
        super().__init__()
        self.embed = embed
        self.net = torch.nn.Sequential(
            torch.nn.Linear(H * A + OBS + embed, width),
            torch.nn.SiLU(),
            torch.nn.Linear(width, width),
            torch.nn.SiLU(),
            torch.nn.Linear(width, H * A),
        )

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        half = self.embed // 2
        freqs = torch.exp(-math.log(1000.0) * torch.arange(half, dtype=torch.float32) / half)
        angles = timestep.to(torch.float32)[:, None] * freqs[None]  # sinusoidal: fractional timesteps are fine
        inp = torch.cat([sample.flatten(1), global_cond, torch.sin(angles), torch.cos(angles)], dim=-1)
        return self.net(inp).reshape(sample.shape)


def demonstrations(n: int, generator: torch.Generator) -> torch.Tensor:
    sign = torch.randint(0, 2, (n, 1, 1), generator=generator) * 2.0 - 1.0
    return 0.8 * sign.expand(n, H, A) + 0.02 * torch.randn(n, H, A, generator=generator)


def train(steps: int = 1500, seed: int = 0) -> tuple[NoisePredictor, DDPMScheduler]:
    """The standard diffusion-policy training loop (Diffusion Policy's scheduler settings)."""
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    scheduler = DDPMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True)
    model = NoisePredictor()
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    for _ in range(steps):
        actions = demonstrations(256, generator)
        noise = torch.randn(actions.shape, generator=generator)
        k = torch.randint(0, scheduler.config.num_train_timesteps, (256,), generator=generator)
        noisy = scheduler.add_noise(actions, noise, k)
        loss = torch.nn.functional.mse_loss(model(noisy, k, torch.zeros(256, OBS)), noise)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model, scheduler


def as_policy(model: NoisePredictor, scheduler: DDPMScheduler, method: str) -> TorchVelocityPolicy:
    """What a user writes to serve their diffusion policy with rtc."""
    schedule = NoiseSchedule.from_diffusers_config(scheduler.config)
    spec = DiffusionSpec.from_diffusers_config(scheduler.config)
    field = velocity_field(lambda obs, x, k: model(x, k, global_cond=obs), schedule, spec)
    return TorchVelocityPolicy(field, H, A, method=method, num_steps=10)


def prefix_flips(model: NoisePredictor, scheduler: DDPMScheduler, method: str, trials: int = 64) -> float:
    """Fraction of chunks whose first d = 3 actions leave the mode of the chunk being executed."""
    policy = as_policy(model, scheduler, method)
    prev = np.full((H, A), 0.8, np.float32)  # the robot is executing a "+" chunk
    flips = [policy.infer(np.zeros(OBS, np.float32), prev, 3, 4)[:3].mean() < 0 for _ in range(trials)]
    return float(np.mean(flips))


def main(steps: int = 1500) -> dict[str, float]:
    model, scheduler = train(steps)
    rates = {method: prefix_flips(model, scheduler, method) for method in ("naive", "rtc", "rtc_identity")}
    for method, rate in rates.items():
        print(f"{method:>12}: the new chunk's committed prefix flips mode in {rate:.0%} of 64 chunks")
    return rates


if __name__ == "__main__":
    main()
