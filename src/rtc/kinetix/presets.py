"""The ``rtc kinetix`` presets: which levels, PPO's config, the benchmark's and the data
protocol, from a minutes-long smoke check to the paper's sizes (``PRESETS``)."""

from __future__ import annotations

import dataclasses

from rtc.bench.presets import BenchConfig
from rtc.kinetix.levels import LEVELS
from rtc.kinetix.ppo import PPOConfig
from rtc.kinetix.protocol import PAPER_ELIGIBLE_SOLVE_RATE, DataProtocol
from rtc.methods import BETA_SWEEP
from rtc.models import MixerConfig
from rtc.training import TrainConfig


@dataclasses.dataclass(frozen=True)
class KinetixPreset:
    name: str
    levels: tuple[str, ...]
    ppo: PPOConfig
    bench: BenchConfig
    # how the experts make demonstrations (rtc.kinetix.protocol)
    data: DataProtocol = dataclasses.field(default_factory=DataProtocol)


_MAIN = ("naive", "rtc", "hard", "bid", "te_sparse", "synchronous")

# One seed, up to 5M PPO steps (it stops once the training solve rate held 0.9 for 20 updates),
# 128k expert transitions; sized for two levels at once on 2 cores (costs measured: docs/notes/).
_CPU = KinetixPreset(
    "cpu",
    # the levels with a shipped expert of this preset (README's survey): no PPO stage
    (
        "hard_lunar_lander",
        "chain_lander",
        "h17_unicycle",
        "mjc_half_cheetah",
        "catapult",
        "mjc_swimmer",
        "grasp_easy",
    ),
    PPOConfig(seeds=1, num_envs=32, rollout_steps=128, total_steps=5_000_000, success_threshold=0.3),
    BenchConfig(
        name="kinetix-cpu",
        model=MixerConfig(channel_dim=128, channel_hidden_dim=256, token_hidden_dim=32),
        train=TrainConfig(steps=4000, batch_size=256),
        transitions=128_000,
        rollouts=256,
        methods=_MAIN,
        horizon_sweep_methods=("naive", "rtc"),
        bid_samples=8,
        command="rtc kinetix run --preset cpu",
    ),
)

# The cpu preset with the paper's data protocol (rtc.kinetix.protocol): 3 PPO seeds, each
# demonstrating with a snapshot drawn among its eligible ones, actions sampled from its Gaussian.
# PPO stops once two of the seeds have a snapshot whose training solve rate reached the
# eligibility rate: the demonstrators the protocol draws need nothing more, and a seed still under
# it is masked out, as the official code masks a seed with no eligible checkpoint. Holding 0.9 with
# every seed (the cpu preset's rule) lets one straggling seed hold the others for hours of a CPU
# (docs/notes/2026-12-17-kinetix-cpu-findings.md).
_CPU_PAPER_DATA = dataclasses.replace(
    _CPU,
    name="cpu-paper-data",
    ppo=dataclasses.replace(_CPU.ppo, seeds=3, stop_solve_rate=PAPER_ELIGIBLE_SOLVE_RATE, stop_eligible=2),
    # the four methods the protocol's question is about: te_sparse and synchronous cost a large
    # share of a level's sweep and say nothing about consistency between chunks
    bench=dataclasses.replace(
        _CPU.bench,
        name="kinetix-cpu-paper-data",
        methods=("naive", "rtc", "hard", "bid"),
        command="rtc kinetix run --preset cpu-paper-data",
    ),
    data=DataProtocol.paper(),
)

PRESETS = {
    p.name: p
    for p in (
        # A minutes-long check that every stage runs (tests use it); its numbers mean nothing.
        KinetixPreset(
            "smoke",
            ("cartpole_thrust",),
            PPOConfig(seeds=2, num_envs=8, rollout_steps=16, total_steps=256, minibatches=2, success_threshold=0.0),
            BenchConfig(
                name="kinetix-smoke",
                model=MixerConfig(channel_dim=32, channel_hidden_dim=64, token_hidden_dim=16, num_layers=2),
                train=TrainConfig(steps=4, batch_size=128),
                transitions=512,
                rollouts=4,
                methods=("naive", "rtc"),
                delays=(1,),
                horizon_sweep_methods=(),
                bid_samples=2,
                measure_experts=False,  # two more Kinetix compilations: minutes the test does not need
                command="rtc kinetix run --preset smoke",
            ),
        ),
        _CPU,
        _CPU_PAPER_DATA,
        # The paper's sizes and data protocol: 8 seeds x 65M steps per level, demonstrators drawn among
        # each seed's snapshots >= 0.65 with sampled actions, 1M transitions, 32 epochs, 2048 rollouts.
        # What a GPU box runs: `rtc kinetix run --preset paper` (resumable; rows in the cpu preset's format).
        KinetixPreset(
            "paper",
            LEVELS,
            PPOConfig(seeds=8, num_envs=2048, rollout_steps=128, total_steps=65_000_000, success_threshold=0.5),
            BenchConfig(
                name="kinetix-paper",
                train=TrainConfig(steps=64_000, batch_size=512),
                transitions=1_000_000,
                rollouts=2048,
                methods=("naive", "rtc", "hard", "bid", "bid_weak", "te_sparse", "te_dense", "synchronous"),
                full_horizon_grid=True,
                horizon_sweep_methods=(),
                betas=BETA_SWEEP,
                schedule_methods=("linear", "ones", "inpaint"),
                command="rtc kinetix run --preset paper",
            ),
            DataProtocol.paper(),
        ),
    )
}
