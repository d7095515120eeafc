"""``rtc bench``: train flow policies on the task suite and sweep methods x delays."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any, Literal

from rtc.cli.options import HELP, JobOptions, RunOptions, ShardOptions, command_line_of, merging, preset_named, shard_of
from rtc.utils.flags import add_config_flags, config_from_args, without_flags


@dataclasses.dataclass(frozen=True)
class BenchCommand:
    preset: str = "headline"  # rtc.bench.presets.DEFAULT_PRESET (a test checks they agree)
    tasks: tuple[str, ...] | None = None
    task: tuple[str, ...] = ()
    executor: Literal["local", "ray"] = "local"
    ray_address: str = ""
    ray_units: int = 8
    ray_cpus_per_unit: float = 1.0


def add_parser(sub: Any) -> None:
    from rtc.bench.presets import DEFAULT_PRESET, PRESETS
    from rtc.methods import METHODS

    bench = sub.add_parser(
        "bench",
        help="train flow policies on the task suite and sweep methods x delays",
        description="Any field of the preset's BenchConfig is a flag (nested: --train-steps, --model-channel-dim); "
        f"presets: {', '.join(sorted(PRESETS))}; methods: {', '.join(METHODS)}.",
    )
    add_config_flags(bench, BenchCommand, help_of=HELP)
    add_config_flags(bench, ShardOptions, help_of=HELP)
    add_config_flags(bench, JobOptions, help_of=HELP)
    add_config_flags(
        bench,
        type(PRESETS[DEFAULT_PRESET]),
        shown=PRESETS[DEFAULT_PRESET],
        shown_as=f"{DEFAULT_PRESET} preset",
        skip=("name", "tasks", "command"),
    )
    add_config_flags(bench, RunOptions, help_of=HELP)
    bench.set_defaults(func=run)


def run(args: argparse.Namespace) -> None:
    from rtc.bench.pipeline import run_bench
    from rtc.bench.presets import PRESETS
    from rtc.bench.stages import StageTimes

    cmd, opts = config_from_args(BenchCommand(), args), config_from_args(RunOptions(), args)
    units = config_from_args(ShardOptions(), args)
    preset = preset_named(PRESETS, cmd.preset)
    cfg = config_from_args(preset, args)
    if cmd.tasks is not None:  # headline and control tasks in one flag: each goes where the preset puts it
        control = tuple(t for t in cfg.control_tasks if t in cmd.tasks)
        cfg = dataclasses.replace(cfg, tasks=tuple(t for t in cmd.tasks if t not in control), control_tasks=control)
    if cfg != preset:
        cfg = dataclasses.replace(cfg, command=command_line_of(args))
    tasks = None
    if cmd.task:
        from rtc.tasks.user import load_task

        tasks = [load_task(spec) for spec in cmd.task]
    if cmd.executor == "ray":
        if units.shard or units.merge or units.policies_only:
            raise SystemExit(
                "--executor ray shards and merges by itself: give it without --shard, --merge or --policies-only"
            )
        from rtc.bench.ray_executor import run_on_ray

        run_on_ray(
            cfg,
            Path(opts.out),
            cmd.ray_units,
            cmd.ray_address,
            cmd.ray_cpus_per_unit,
            tasks=tasks,
            progress=opts.progress,
        )
        return
    if merging(units):
        from rtc.bench.pipeline import merge_shards

        merge_shards(cfg, Path(opts.out), tasks=tasks)
        return
    shard = shard_of(units.shard)
    if units.policies_only:
        from rtc.bench.pipeline import train_policies

        train_policies(cfg, Path(opts.out), progress=opts.progress, tasks=tasks, shard=shard)
        return
    jobs = config_from_args(JobOptions(), args).jobs
    if jobs < 1:
        raise SystemExit(f"--jobs must be >= 1, got {jobs}")
    times = StageTimes()
    if jobs > 1:
        if shard is not None:
            raise SystemExit("--jobs splits the policy stage of a whole run: give it without --shard")
        with times.stage("all tasks", f"policies in {jobs} processes"):
            _policies_in_processes(args, jobs)
    run_bench(cfg, Path(opts.out), progress=opts.progress, tasks=tasks, devices=opts.devices, shard=shard, times=times)


def _policies_in_processes(args: argparse.Namespace, jobs: int) -> None:
    """``rtc bench``'s policy stage as ``jobs`` processes at once, each this command as one
    ``--policies-only --shard I/N`` unit (what a cluster array runs, one unit per task) on one
    device; the checkpoints land in the shared cache, which the sweep here then reads."""
    import subprocess

    argv = without_flags(args.argv, JobOptions)
    extra = ["--policies-only", "--devices", "1", "--no-progress"]
    print(f"training the policies in {jobs} processes (rtc bench --policies-only --shard I/{jobs}) ...", flush=True)
    procs = [
        subprocess.Popen([sys.executable, "-m", "rtc.cli", "bench", *argv[1:], *extra, "--shard", f"{i}/{jobs}"])
        for i in range(jobs)
    ]
    codes = [p.wait() for p in procs]
    failed = [f"{i}/{jobs} (exit {code})" for i, code in enumerate(codes) if code != 0]
    if failed:
        raise SystemExit(f"rtc bench: the policy stage failed in shard {', '.join(failed)}; its output is above")
