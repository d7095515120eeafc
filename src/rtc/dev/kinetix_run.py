"""A finished ``rtc kinetix run``'s level, as the benchmarks that study it load it: the same
preset and the run's own data and training flags, so the policy cache is found by the same
fingerprint (and nothing is trained by accident with other settings)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any, NamedTuple


class TrainedLevel(NamedTuple):
    task: Any  # the level's KinetixTask, with its demonstrators
    bench: Any  # the BenchConfig the run used (rollouts from --rollouts)
    models: Any  # rtc.bench.pipeline.TaskPolicies: the flow policy, its weak snapshot, twins, head


def add_run_arguments(parser: argparse.ArgumentParser, level: str = "hard_lunar_lander") -> None:
    """The flags naming the run: its --out, its level, preset and the data / training sizes it ran with."""
    parser.add_argument("--out", type=Path, required=True, help="the rtc kinetix run's --out (its cached policy)")
    parser.add_argument("--levels-dir", default=None)
    parser.add_argument("--level", default=level)
    parser.add_argument("--preset", default="cpu-paper-data")
    parser.add_argument("--transitions", type=int, default=1_015_808, help="the run's --bench-transitions")
    parser.add_argument("--train-steps", type=int, default=16_000, help="the run's --bench-train-steps")
    parser.add_argument("--batch-size", type=int, default=512, help="the run's --bench-train-batch-size")
    parser.add_argument("--rollouts", type=int, default=512)


def run_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The run's flags as a result file's settings (``rtc.dev.timing.write_json``)."""
    names = ("level", "preset", "transitions", "train_steps", "batch_size", "rollouts")
    return {name: getattr(args, name) for name in names}


def load_run(args: argparse.Namespace, methods: set[str]) -> TrainedLevel:
    """The level and every model ``methods`` need, from the run's cache (trained there if absent)."""
    from rtc.bench.pipeline import policies_for
    from rtc.kinetix.levels import levels_dir
    from rtc.kinetix.ppo_experts import demonstrator_task
    from rtc.kinetix.presets import PRESETS

    base = PRESETS[args.preset]
    train = dataclasses.replace(base.bench.train, steps=args.train_steps, batch_size=args.batch_size)
    bench = dataclasses.replace(
        base.bench, transitions=args.transitions, train=train, rollouts=args.rollouts, measure_experts=False
    )
    preset = dataclasses.replace(base, levels=(args.level,), bench=bench)
    task, _ = demonstrator_task(args.level, preset, levels_dir(args.levels_dir), args.out, progress=False)
    if task is None:
        raise SystemExit(f"{args.level}: no demonstrators at the {args.preset} preset")
    return TrainedLevel(task, bench, policies_for(bench, task, args.out, methods, progress=False))
