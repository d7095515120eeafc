"""``TrainConfig``: the one training recipe's knobs (``rtc.training`` describes the recipe)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

import optax

from rtc.diffusion import NoiseSchedule
from rtc.methods import Model

# Fields added after caches keyed by the recipe existed, with the value that reproduces the older
# recipe: ``config_record`` leaves them out at that value, so those caches keep their keys.
LATER_SWITCHES = {"vlash_max_offset": 0}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    steps: int = 20_000  # gradient steps (the paper: 32 epochs of its data)
    batch_size: int = 256
    learning_rate: float = 1e-3  # peak, after warm-up
    warmup_fraction: float = 0.05  # of the steps, linear from 0
    final_lr_fraction: float = 0.05  # the cosine decays to this fraction of the peak
    weight_decay: float = 1e-4
    ema_decay: float = 0.999  # cap of the EMA decay
    validation_fraction: float = 0.05  # of the episodes, held out
    weak_fraction: float = 0.25  # the weak BID policy: the EMA after this fraction of the steps
    seed: int = 0
    training_time_max_delay: int = 0  # > 0: training-time RTC with d ~ {0 .. this}; 0: plain flow matching
    delay_weighting: str = "exp"  # training-time RTC's P(d): "exp" (decreasing) or "uniform"
    # > 0: VLASH's offset-aware training (rtc.training.offsets): per example an offset drawn
    # uniformly from {0 .. this}, the robot's part of the observation and the target chunk taken
    # that many steps later in the same episode; 0: plain training
    vlash_max_offset: int = 0
    # "flow": flow matching; "diffusion": a DDPM noise-prediction policy on this schedule (Diffusion
    # Policy's: squared cosine, 100 steps), sampled through the exact conversion of rtc.diffusion
    objective: str = "flow"
    diffusion_schedule: str = "squaredcos_cap_v2"
    diffusion_timesteps: int = 100

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError(f"steps and batch_size must be >= 1, got {self.steps} and {self.batch_size}")
        for name in ("warmup_fraction", "final_lr_fraction", "validation_fraction", "weak_fraction"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {self.ema_decay}")
        if self.objective not in ("flow", "diffusion"):
            raise ValueError(f"objective must be 'flow' or 'diffusion', got {self.objective!r}")
        if self.objective == "diffusion" and self.training_time_max_delay > 0:
            raise ValueError("training-time RTC (training_time_max_delay > 0) needs objective='flow'")
        if self.training_time_max_delay < 0 or self.vlash_max_offset < 0:
            raise ValueError(
                f"training_time_max_delay and vlash_max_offset must be >= 0, "
                f"got {self.training_time_max_delay} and {self.vlash_max_offset}"
            )
        if self.training_time_max_delay > 0 and self.vlash_max_offset > 0:
            raise ValueError("a policy is trained for training-time RTC or for VLASH, not both")
        self.noise_schedule()  # a bad schedule name or step count fails here, not after data collection

    @property
    def trained_for(self) -> Model:
        """What a policy trained with this recipe runs (``rtc.methods.Model``)."""
        if self.training_time_max_delay > 0:
            return "training_time"
        return "vlash" if self.vlash_max_offset > 0 else "base"

    def noise_schedule(self) -> NoiseSchedule | None:
        """The diffusion objective's schedule (None for flow matching)."""
        if self.objective == "flow":
            return None
        return NoiseSchedule.from_betas(self.diffusion_schedule, self.diffusion_timesteps)  # type: ignore[arg-type]

    def schedule(self) -> optax.Schedule:
        warmup = max(1, int(self.warmup_fraction * self.steps))
        return optax.warmup_cosine_decay_schedule(
            0.0, self.learning_rate, warmup, max(self.steps, warmup + 1), self.learning_rate * self.final_lr_fraction
        )


def config_record(cfg: TrainConfig) -> dict[str, Any]:
    """``dataclasses.asdict(cfg)`` without the ``LATER_SWITCHES`` at their old value: what a
    policy's cache is keyed by."""
    record = dataclasses.asdict(cfg)
    for name, old in LATER_SWITCHES.items():
        if record[name] == old:
            del record[name]
    return record


def cache_key(record: Any, length: int = 10) -> str:
    """The short fingerprint of a JSON-able record that names a cache entry (a policy's checkpoint
    folder, a demonstration file, a head, a PPO run): sha256 of its sorted JSON, ``length`` hex
    characters (Kinetix data protocols keep their 8, so their caches keep their names)."""
    return hashlib.sha256(json.dumps(record, sort_keys=True, default=str).encode()).hexdigest()[:length]
