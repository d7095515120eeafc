"""What one ``rtc wallclock`` run does: task, methods, injected latencies, control period."""

from __future__ import annotations

import dataclasses

from rtc.methods import METHODS

# acceleration (2nd difference of commanded actions) beyond which a real arm would protective-stop
ACC_LIMITS = {"obstacle": 1.5, "catch": 1.5, "swingup": 1.5}


@dataclasses.dataclass(frozen=True)
class WallClockConfig:
    task: str = "obstacle"  # a suite task, or kinetix-<level> (experts from rtc kinetix run)
    methods: tuple[str, ...] = ("synchronous", "naive", "te_sparse", "te_dense", "rtc", "training_time")
    latencies_ms: tuple[float, ...] = (0.0, 100.0, 200.0)  # injected on top of the model
    dt: float = 0.02  # control period in seconds (50 Hz, as the paper's robots)
    episodes: int = 8  # per method and latency
    min_execution_horizon: int = 4  # s_min (synchronous and te_sparse execute this many per chunk)
    remote: bool = False  # run the policy behind `rtc serve` on loopback
    preset: str = "cpu"  # the `rtc bench` (or `rtc kinetix`) preset whose (cached) policy is used
    levels_dir: str | None = None  # for task="kinetix-<level>": the level files (else $RTC_KINETIX_LEVELS)
    seed: int = 0

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise ValueError(f"methods must be among {METHODS}, got {unknown}")
        if self.dt <= 0 or self.episodes < 1 or any(x < 0 for x in self.latencies_ms):
            raise ValueError(
                f"need dt > 0, episodes >= 1 and latencies >= 0 ms; got dt={self.dt}, "
                f"episodes={self.episodes}, latencies_ms={self.latencies_ms}"
            )

    @property
    def acc_limit(self) -> float:
        return ACC_LIMITS.get(self.task, 1.5)
