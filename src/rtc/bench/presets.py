"""Named benchmark configurations: ``headline`` (the default: the headline answer in minutes on 2
cores), ``cpu`` (every figure of the paper at CPU sizes: the committed results pages), ``paper``,
``smoke`` and the long-chunk presets."""

from __future__ import annotations

import dataclasses
from typing import Literal

from rtc.action_space import Anchor
from rtc.bench.budget import TrainBudget
from rtc.bench.sweep import Cell, valid_horizons
from rtc.methods import BETA_SWEEP, BID_SAMPLES, FLOW_STEPS, GUIDANCE_LIMIT, Model
from rtc.models import MixerConfig
from rtc.timeline import headline_horizon
from rtc.training import TrainConfig
from rtc.training.correction import CorrectionTrainConfig

ActionSpaceKind = Literal["robot", "normalised", "relative"]


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    name: str
    tasks: tuple[str, ...] = ("obstacle", "catch")  # the headline: tasks where chunk consistency matters
    # Reported beside the headline, never pooled into it: tasks where RTC should *equal* naive
    # (swingup's only multimodal decision is its first push), run with ``control_methods`` only.
    control_tasks: tuple[str, ...] = ("swingup",)
    control_methods: tuple[str, ...] = ("naive", "rtc")
    horizon: int = 8  # H (paper: 8)
    model: MixerConfig = dataclasses.field(default_factory=MixerConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    budget: TrainBudget = dataclasses.field(default_factory=TrainBudget)  # train.steps doubled until near the expert
    correction: CorrectionTrainConfig = dataclasses.field(default_factory=CorrectionTrainConfig)  # A2C2's head
    transitions: int = 250_000  # expert (observation, chunk) pairs collected per task
    rollouts: int = 2048  # evaluation rollouts per cell (paper: 2048)
    methods: tuple[str, ...] = ("naive", "rtc", "hard", "bid", "te_sparse", "te_dense", "synchronous")
    delays: tuple[int, ...] = (0, 1, 2, 3, 4)  # d (paper: 0..4)
    full_horizon_grid: bool = False  # every s in [max(1, d), H - d] for every method and d
    horizon_sweep_methods: tuple[str, ...] = ("naive", "rtc", "hard")  # solve rate vs s at horizon_sweep_delay
    horizon_sweep_delay: int = 1
    long_horizon_methods: tuple[str, ...] = ()  # also at the longest execution horizon, s = H - d, for every d
    # beta (the paper's name; the samplers' max_guidance_weight): rtc's guidance clip, per cell;
    # more than one value adds the Fig. 7 sweep
    betas: tuple[float, ...] = (GUIDANCE_LIMIT,)
    schedule_methods: tuple[str, ...] = ()  # extra mask ablations swept over d (Fig. 8)
    num_flow_steps: int = FLOW_STEPS  # n (paper: 5)
    bid_samples: int = BID_SAMPLES  # BID candidates per decision
    measure_experts: bool = True  # the experts closed and open loop for the quality table (Kinetix: minutes)
    # the policy's action space (rtc.action_space): "robot" (the task's own units), "normalised"
    # (mean/std of the demonstrations) or "relative" (each action relative to the task's
    # action_state entries, then normalised); the sweep converts the previous chunk's rest at the
    # state ``anchor`` says: "new" (the contract), "old" or "none" (the mistakes it prevents)
    action_space: ActionSpaceKind = "robot"
    anchor: Anchor = "new"
    seed: int = 0
    command: str = ""  # how to reproduce it, for the summary (default: rtc bench --preset NAME)

    def __post_init__(self) -> None:
        from rtc.methods import get_method

        if self.model.horizon != self.horizon:
            raise ValueError(
                f"horizon must equal model.horizon (the policy's chunk is the sweep's H), got {self.horizon} "
                f"and {self.model.horizon}: set both (--horizon and --model-horizon)"
            )

        trained = [
            m
            for m in (*self.methods, *self.control_methods, *self.long_horizon_methods)
            if get_method(m).needs_training_time
        ]
        if self.action_space not in ("robot", "normalised", "relative"):
            raise ValueError(f"action_space must be 'robot', 'normalised' or 'relative', got {self.action_space!r}")
        if self.anchor not in ("new", "old", "none"):
            raise ValueError(f"anchor must be 'new', 'old' or 'none', got {self.anchor!r}")
        if self.action_space != "robot":
            unsupported = [
                m
                for m in (*self.methods, *self.control_methods, *self.long_horizon_methods)
                if get_method(m).corrected or get_method(m).forecasts
            ]
            if unsupported:
                raise ValueError(
                    f"methods {unsupported} run only in the robot's action space (A2C2's head corrects robot "
                    f"units, VLASH's forecast has no reference state in another): action_space {self.action_space!r}"
                )
        if trained and self.train.objective != "flow":
            raise ValueError(
                f"methods {trained} need a training-time flow policy; objective {self.train.objective!r} has none"
            )

    def train_for(self, model: Model) -> TrainConfig:
        """The recipe of the model a method samples from (``rtc.methods.Model``): the twins are
        trained for the sweep's largest delay (training-time RTC's d_max, VLASH's offsets)."""
        if model == "training_time":
            return dataclasses.replace(self.train, training_time_max_delay=max(self.delays))
        if model == "vlash":
            return dataclasses.replace(self.train, vlash_max_offset=max(self.delays))
        return self.train

    def cells(self, task: str) -> list[Cell]:
        """Every cell of this configuration for one task, without duplicates, in a stable order."""
        if task in self.control_tasks:
            return [
                Cell(task, m, d, headline_horizon(d), seed=self.seed, num_steps=self.num_flow_steps)
                for m in self.control_methods
                for d in self.delays
            ]
        h, out = self.horizon, []
        for method in (*self.methods, *self.schedule_methods, *self.long_horizon_methods):
            for d in self.delays:
                horizons = valid_horizons(d, h) if self.full_horizon_grid else [headline_horizon(d)]
                out += [Cell(task, method, d, s, seed=self.seed, num_steps=self.num_flow_steps) for s in horizons]
        for method in self.long_horizon_methods:
            out += [Cell(task, method, d, h - d, seed=self.seed, num_steps=self.num_flow_steps) for d in self.delays]
        for method in self.horizon_sweep_methods:
            d = self.horizon_sweep_delay
            out += [
                Cell(task, method, d, s, seed=self.seed, num_steps=self.num_flow_steps) for s in valid_horizons(d, h)
            ]
        if len(self.betas) > 1:
            for beta in self.betas:
                out += [Cell(task, "rtc", d, max(1, d), beta, self.num_flow_steps, self.seed) for d in self.delays]
        return list(dict.fromkeys(out))


# The default job: every figure and claim of the paper at CPU sizes, sized for 2 cores.
CPU = BenchConfig(
    name="cpu",
    model=MixerConfig(channel_dim=64, channel_hidden_dim=128, token_hidden_dim=32),
    train=TrainConfig(steps=2000, batch_size=256, learning_rate=2e-3),
    budget=TrainBudget(max_steps=16_000),  # up to 8x for a task whose policy stays under 0.9x its expert
    transitions=50_000,
    rollouts=512,
    methods=("naive", "rtc", "hard", "bid", "te_sparse", "synchronous"),
    horizon_sweep_methods=("naive", "rtc"),
    betas=BETA_SWEEP,
    schedule_methods=("linear", "ones", "inpaint"),
    bid_samples=4,
)

# The main job (`rtc bench`, `make run`): the headline answer in minutes. The two headline tasks,
# the paper's methods and baselines at d = 0..4 and s = max(1, d), its claims with paired
# intervals and the solve-vs-delay figure, on the cpu preset's policies (the same data and
# recipe: the same checkpoints, and its cells are the cpu preset's cells, row for row); the cpu
# preset adds the beta sweep, the mask schedules, the execution-horizon curve and the control task.
HEADLINE = dataclasses.replace(
    CPU,
    name="headline",
    control_tasks=(),
    horizon_sweep_methods=(),
    betas=(GUIDANCE_LIMIT,),
    schedule_methods=(),
    command="rtc bench",
)
DEFAULT_PRESET = HEADLINE.name

PAPER = BenchConfig(
    name="paper",
    train=TrainConfig(steps=64_000, batch_size=512, learning_rate=1e-3),
    transitions=1_000_000,
    rollouts=2048,
    methods=(
        "naive",
        "rtc",
        "hard",
        "bid",
        "bid_weak",
        "te_sparse",
        "te_dense",
        "synchronous",
        "training_time",
        "a2c2",
        "rtc_a2c2",
        "vlash",
    ),
    control_methods=("naive", "rtc", "hard", "bid", "te_sparse"),
    full_horizon_grid=True,
    horizon_sweep_methods=(),
    betas=BETA_SWEEP,
    schedule_methods=("linear", "ones", "inpaint"),
)

# A minutes-long check of the whole pipeline (tests use it; also `rtc bench --preset smoke`).
SMOKE = BenchConfig(
    name="smoke",
    tasks=("obstacle",),
    model=MixerConfig(channel_dim=32, channel_hidden_dim=64, token_hidden_dim=16, num_layers=2),
    train=TrainConfig(steps=40, batch_size=128),
    correction=CorrectionTrainConfig(steps=20, batch_size=128),
    transitions=2000,
    rollouts=16,
    methods=("naive", "rtc", "bid_weak", "te_dense", "synchronous", "training_time", "rtc_a2c2", "vlash"),
    delays=(0, 2),
    horizon_sweep_methods=("rtc",),
    betas=(1.0, 5.0),
    schedule_methods=("inpaint",),
    bid_samples=4,
)

# Long chunks, the protocol of the one public head-to-head of the asynchronous methods (arXiv
# 2605.08168, on Kinetix): H = 16 and 30, d up to H / 2, every method at s = max(d, 1) and at
# s = H - d; the cpu preset's data, recipe and budget otherwise.
LONG_CHUNK_METHODS = ("naive", "rtc", "rtc_identity", "training_time", "a2c2", "vlash", "bid", "synchronous")


def long_chunks(horizon: int, delays: tuple[int, ...]) -> BenchConfig:
    return dataclasses.replace(
        CPU,
        name=f"long{horizon}",
        horizon=horizon,
        model=dataclasses.replace(CPU.model, horizon=horizon),
        delays=delays,
        methods=LONG_CHUNK_METHODS,
        long_horizon_methods=LONG_CHUNK_METHODS,
        horizon_sweep_methods=(),
        betas=(GUIDANCE_LIMIT,),
        schedule_methods=(),
        control_tasks=(),
        command=f"rtc bench --preset long{horizon}",
    )


LONG16 = long_chunks(16, (0, 2, 4, 6, 8))
LONG30 = long_chunks(30, (0, 3, 6, 9, 12, 15))

PRESETS = {p.name: p for p in (HEADLINE, CPU, PAPER, SMOKE, LONG16, LONG30)}
