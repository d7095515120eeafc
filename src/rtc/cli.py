"""The one command-line entry point: ``rtc <command> [options]``."""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from rtc.utils.flags import add_config_flags, command_line, config_from_args, without_flags
from rtc.utils.workunits import Shard


@dataclasses.dataclass(frozen=True)
class OutDir:
    out: str = "rtc-results"


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """Where a long run writes, whether it shows progress bars, how many devices it uses."""

    out: str = "rtc-results"
    progress: bool = True
    devices: int = 0


@dataclasses.dataclass(frozen=True)
class ShardOptions:
    """The sweep as work units on a cluster (``rtc.utils.workunits``)."""

    shard: str = ""
    merge: bool = False
    policies_only: bool = False


@dataclasses.dataclass(frozen=True)
class JobOptions:
    """Local parallelism of ``rtc bench``'s policy stage (the work units ``--shard`` splits)."""

    jobs: int = 1


@dataclasses.dataclass(frozen=True)
class ExpertShard:
    """PPO's work units on a cluster: one per level (``expert_units``); each writes its own cache folder."""

    shard: str = ""


_EXPERT_SHARD_HELP = {
    "shard": "I/N (0 <= I < N): train only the levels of the I-th of N deterministic parts (one unit per level, "
    "its own folder in --out, so nothing to merge): --shard $SLURM_ARRAY_TASK_ID/$N"
}


@dataclasses.dataclass(frozen=True)
class BenchCommand:
    preset: str = "headline"  # rtc.bench.presets.DEFAULT_PRESET (a test checks they agree)
    tasks: tuple[str, ...] | None = None
    task: tuple[str, ...] = ()
    executor: Literal["local", "ray"] = "local"
    ray_address: str = ""
    ray_units: int = 8
    ray_cpus_per_unit: float = 1.0


@dataclasses.dataclass(frozen=True)
class KinetixCommand:
    preset: str = "cpu"
    levels_dir: str | None = None


@dataclasses.dataclass(frozen=True)
class RetrainOption:
    retrain_experts: bool = False


@dataclasses.dataclass(frozen=True)
class SurveyOptions:
    outcomes: int = 0


@dataclasses.dataclass(frozen=True)
class KinetixStage:
    """One ``rtc kinetix`` stage and the options it takes (and no others)."""

    help: str
    options: tuple[type, ...]  # small option dataclasses beside the preset's fields
    skip: tuple[str, ...] = ()  # the preset's fields this stage does not read


_PRESET_SKIP = ("name", "bench.name", "bench.tasks", "bench.control_tasks", "bench.command")
_PPO_ONLY = (*_PRESET_SKIP, "bench", "data")  # stages that read only the levels and PPO's config


def kinetix_stages() -> dict[str, KinetixStage]:
    """``rtc kinetix``'s stages (a function: a stage's options may live in a module that imports JAX)."""
    from rtc.kinetix.modes import ModesConfig

    return {
        "run": KinetixStage(
            "every stage, cached and resumable (a shipped expert replaces PPO)",
            (RetrainOption, ShardOptions, RunOptions),
        ),
        "train-expert": KinetixStage("PPO only", (ExpertShard, RunOptions), _PPO_ONLY),
        "ship-expert": KinetixStage(
            "copy the experts PPO trained in --out into the package (float16, with the level's sha256)",
            (OutDir,),
            _PPO_ONLY,
        ),
        "survey": KinetixStage(
            "where PPO stands on all 12 levels in --out (learning curves of unfinished runs too)",
            (SurveyOptions, RunOptions),
            _PPO_ONLY,
        ),
        "report": KinetixStage(
            "the summary and figures of --levels from the results CSV in --out alone (merged or committed rows); "
            "the sweep's flags name the command that made them",
            (OutDir,),
        ),
        "modes": KinetixStage(
            "how many ways of acting the demonstrators and the flow policy have, at the states the demonstrators "
            "visit (rtc.kinetix.modes), into modes-<bench name>.json in --out (the policy is trained or loaded as by run)",
            (ModesConfig, RunOptions),
        ),
    }


_HELP = {
    "out": "output directory",
    "progress": "progress bars",
    "devices": "local devices to split the sweep's rollouts (and PPO's seeds, or one seed's environments) over; 0 = all (on a CPU every core "
    "is a device unless XLA_FLAGS sets a count); results do not depend on it",
    "tasks": "a subset of the preset's tasks (control tasks stay control tasks)",
    "shard": "I/N (0 <= I < N): sweep only the I-th of N deterministic parts of the cells, into "
    "results-<preset>.shard-I-of-N.csv (a cluster job array: --shard $SLURM_ARRAY_TASK_ID/$N)",
    "executor": "local: this process; ray: the sweep as --ray-units shards, each a Ray task (rtc[ray]), merged at the end",
    "ray_address": "the Ray cluster to join ('auto': the running one); empty: start Ray on this machine",
    "ray_units": "how many shards (Ray tasks) the sweep is split into",
    "ray_cpus_per_unit": "CPUs Ray reserves for each unit",
    "jobs": "train the tasks' policies in this many processes at once (each one `--policies-only --shard I/N` "
    "unit, one device each), then sweep here: on N cores, N tasks' policies train side by side; 1 = all in this "
    "process",
    "policies_only": "train (or load) only the models of the tasks this --shard owns (one unit per task), no sweep: "
    "run it as a first job array so that the sweep's shards only load them",
    "merge": "combine the shard CSVs in --out into results-<preset>.csv (refuses disagreeing cells, names missing "
    "ones), then write the summary and figures",
    "task": "your own tasks instead of the suite: package.module:Name or path/to/file.py:Name (a class, factory "
    "or object with the rtc.tasks.Task attributes)",
    "levels_dir": "folder with the paper's level files (or $RTC_KINETIX_LEVELS)",
    "retrain_experts": "run PPO even for levels whose expert ships with the package (rtc/kinetix/experts/)",
    "outcomes": "survey: also run this many episodes per level of random actions and of PPO's policy, and say how "
    "they end (solved / died / timed out, share of the way to the goal); 0 = skip (needs --levels-dir; the "
    "engine compiles once for all levels)",
}


def _preset(presets: dict[str, object], name: str) -> object:
    if name not in presets:
        raise SystemExit(f"--preset must be one of {sorted(presets)}, got {name!r}")
    return presets[name]


def _demo(args: argparse.Namespace) -> None:
    from rtc import demo

    demo.main(config_from_args(demo.DemoConfig(), args), Path(config_from_args(OutDir(), args).out))


def _command_line(args: argparse.Namespace, replace: dict[str, str] | None = None) -> str:
    """How this run was started, for the summary's reproduce line, less the work-unit flags
    (``--shard``, ``--merge``: a merge's rows are the whole run's); ``replace`` swaps the first
    occurrence of each given word (``rtc kinetix report`` names the sweep that made its rows)."""
    argv = without_flags(without_flags(args.argv, ShardOptions), JobOptions)
    for old, new in (replace or {}).items():
        if old in argv:
            argv[argv.index(old)] = new
    return command_line(argv)


def _bench(args: argparse.Namespace) -> None:
    from rtc.bench.pipeline import run_bench
    from rtc.bench.presets import PRESETS
    from rtc.bench.stages import StageTimes

    cmd, run = config_from_args(BenchCommand(), args), config_from_args(RunOptions(), args)
    units = config_from_args(ShardOptions(), args)
    preset = _preset(PRESETS, cmd.preset)
    cfg = config_from_args(preset, args)
    if cmd.tasks is not None:  # headline and control tasks in one flag: each goes where the preset puts it
        control = tuple(t for t in cfg.control_tasks if t in cmd.tasks)
        cfg = dataclasses.replace(cfg, tasks=tuple(t for t in cmd.tasks if t not in control), control_tasks=control)
    if cfg != preset:
        cfg = dataclasses.replace(cfg, command=_command_line(args))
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
            Path(run.out),
            cmd.ray_units,
            cmd.ray_address,
            cmd.ray_cpus_per_unit,
            tasks=tasks,
            progress=run.progress,
        )
        return
    if _merging(units):
        from rtc.bench.pipeline import merge_shards

        merge_shards(cfg, Path(run.out), tasks=tasks)
        return
    shard = _shard(units.shard)
    if units.policies_only:
        from rtc.bench.pipeline import train_policies

        train_policies(cfg, Path(run.out), progress=run.progress, tasks=tasks, shard=shard)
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
    run_bench(cfg, Path(run.out), progress=run.progress, tasks=tasks, devices=run.devices, shard=shard, times=times)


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


def _merging(units: ShardOptions) -> bool:
    if units.merge and units.shard:
        raise SystemExit("--merge combines the shards' CSVs: give it without --shard")
    if units.merge and units.policies_only:
        raise SystemExit("--merge combines the shards' CSVs: give it without --policies-only")
    return units.merge


def _shard(text: str) -> Shard | None:
    """``--shard I/N`` (empty: the whole run), or a clear exit."""
    if not text:
        return None
    try:
        return Shard.parse(text)
    except ValueError as e:
        raise SystemExit(f"--shard: {e}") from None


def _levels_folder(path: str | None) -> Path:
    """The Kinetix level folder, or a one-line refusal saying where the files come from."""
    from rtc.kinetix import levels_dir

    try:
        return levels_dir(path)
    except FileNotFoundError as exc:
        raise SystemExit(f"rtc kinetix: {exc}") from exc


def _kinetix(args: argparse.Namespace) -> None:
    from rtc.kinetix import pipeline
    from rtc.kinetix.levels import check_levels

    cmd, run = config_from_args(KinetixCommand(), args), config_from_args(RunOptions(), args)
    retrain, survey = config_from_args(RetrainOption(), args), config_from_args(SurveyOptions(), args)
    base = _preset(pipeline.PRESETS, cmd.preset)
    preset = config_from_args(base, args)
    if preset != base:
        line = _command_line(args, {"report": "run"})  # a report's rows came from the sweep with the same flags
        preset = dataclasses.replace(preset, bench=dataclasses.replace(preset.bench, command=line))
    try:
        check_levels(preset.levels, param="--levels")
    except ValueError as exc:
        raise SystemExit(f"rtc kinetix: {exc}") from exc
    out = Path(run.out)
    if args.stage == "survey":
        from rtc.kinetix.survey import add_outcomes, format_survey, survey_rows

        if survey.outcomes < 0:
            raise SystemExit(f"--outcomes must be >= 0 (episodes per level; 0 = skip), got {survey.outcomes}")
        rows = survey_rows(preset, out)
        if survey.outcomes:
            add_outcomes(rows, preset, out, _levels_folder(cmd.levels_dir), survey.outcomes, progress=run.progress)
        print(format_survey(rows))
        return
    if args.stage == "report":
        try:
            pipeline.report(preset, out)
        except ValueError as exc:
            raise SystemExit(f"rtc kinetix report: {exc}") from exc
        return
    folder = _levels_folder(cmd.levels_dir)
    if args.stage == "modes":
        from rtc.kinetix.modes import ModesConfig

        try:
            modes_cfg = config_from_args(ModesConfig(), args)
        except ValueError as exc:
            raise SystemExit(f"rtc kinetix modes: {exc}") from exc
        for level in preset.levels:
            try:
                pipeline.measure_modes(level, preset, folder, out, modes_cfg, run.progress)
            except ValueError as exc:
                raise SystemExit(f"rtc kinetix modes: {exc}") from exc
        return
    if args.stage in ("train-expert", "ship-expert"):
        levels = preset.levels
        if args.stage == "train-expert":
            levels = pipeline.expert_units(levels, _shard(config_from_args(ExpertShard(), args).shard))
            if not levels:
                print("this shard owns none of the levels: nothing to train")
        for level in levels:
            if args.stage == "ship-expert":
                try:
                    pipeline.ship(level, preset, folder, out)
                except (ValueError, FileNotFoundError) as exc:  # a refusal (nothing trained, too weak): one line
                    raise SystemExit(f"rtc kinetix ship-expert: {exc}") from exc
            else:
                pipeline.experts_for(level, preset, folder, out, run.progress, devices=run.devices, retrain=True)
    elif _merging(units := config_from_args(ShardOptions(), args)):
        from rtc.bench.pipeline import merge_shards

        names = tuple(f"kinetix-{level}" for level in preset.levels)
        merge_shards(dataclasses.replace(preset.bench, tasks=names, control_tasks=()), out)
    elif (
        pipeline.run(
            preset,
            folder,
            out,
            preset.levels,
            run.progress,
            devices=run.devices,
            retrain=retrain.retrain_experts,
            shard=_shard(units.shard),
            policies_only=units.policies_only,
        )
        is None
    ):
        raise SystemExit("no level reached an expert at this preset: nothing to sweep")


def _serve(args: argparse.Namespace) -> None:
    import logging

    from rtc.serving.policies import ServeOptions
    from rtc.serving.server import ServerConfig

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)  # not a line per connection opened and closed
    opts = config_from_args(ServeOptions(), args)
    cfg = config_from_args(ServerConfig(), args)
    if cfg.token is None and os.environ.get("RTC_SERVE_TOKEN"):
        cfg = dataclasses.replace(cfg, token=os.environ["RTC_SERVE_TOKEN"])
    served = opts.build()
    server = served.server(cfg)
    # until the server's loop takes the signals over (PolicyServer._serve), Ctrl-C and SIGTERM raise
    # KeyboardInterrupt, which serve_forever suppresses, even when the starting shell ignored SIGINT
    # (a background job inherits SIG_IGN)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    print(
        f"serving {served.name} (H={served.horizon}, action_dim={served.action_dim}) on ws://{cfg.host}:{cfg.port} "
        "(GET /healthz)"
    )
    server.serve_forever()
    print("stopped")


def _wallclock(args: argparse.Namespace) -> None:
    from rtc import wallclock

    cfg = config_from_args(wallclock.WallClockConfig(), args)
    out = Path(config_from_args(OutDir(), args).out)
    models = wallclock.load_models(cfg, out)
    episodes = wallclock.run(cfg, out, models=models)
    rows = wallclock.summary(episodes)
    print(wallclock.format_summary(rows))
    print("latency per inference by component (ms, the paper's Table 2):")
    print(wallclock.format_breakdown(rows))
    print("compared with the simulated clock at the observed delay:")
    print(wallclock.format_agreement(wallclock.agreement(cfg, episodes, out, models)))
    for p in wallclock.plots(episodes, out, cfg.dt):
        print(f"wrote {p}")


def build_parser() -> argparse.ArgumentParser:
    """Every subcommand's options come from config dataclasses (``rtc.utils.flags``): the subcommand's
    own config (a flag replaces that field of the chosen preset) and the small option dataclasses
    above (where to write, progress bars, devices, which preset)."""
    from rtc.bench.presets import DEFAULT_PRESET, PRESETS
    from rtc.demo import DemoConfig
    from rtc.kinetix.pipeline import PRESETS as KINETIX_PRESETS
    from rtc.kinetix.pipeline import KinetixPreset
    from rtc.methods import METHODS
    from rtc.serving.policies import ServeOptions
    from rtc.serving.server import ServerConfig
    from rtc.wallclock import WallClockConfig

    parser = argparse.ArgumentParser(prog="rtc", description="Real-time chunking for action-chunking flow policies.")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="RTC vs baselines on the analytic obstacle policy (table + plot)")
    add_config_flags(demo, DemoConfig)
    add_config_flags(demo, OutDir, help_of=_HELP)
    demo.set_defaults(func=_demo)

    bench = sub.add_parser(
        "bench",
        help="train flow policies on the task suite and sweep methods x delays",
        description="Any field of the preset's BenchConfig is a flag (nested: --train-steps, --model-channel-dim); "
        f"presets: {', '.join(sorted(PRESETS))}; methods: {', '.join(METHODS)}.",
    )
    add_config_flags(bench, BenchCommand, help_of=_HELP)
    add_config_flags(bench, ShardOptions, help_of=_HELP)
    add_config_flags(bench, JobOptions, help_of=_HELP)
    add_config_flags(
        bench,
        type(PRESETS[DEFAULT_PRESET]),
        shown=PRESETS[DEFAULT_PRESET],
        shown_as=f"{DEFAULT_PRESET} preset",
        skip=("name", "tasks", "command"),
    )
    add_config_flags(bench, RunOptions, help_of=_HELP)
    bench.set_defaults(func=_bench)

    kin = sub.add_parser(
        "kinetix",
        help="the paper's Kinetix levels: PPO experts -> data -> flow policy -> sweep",
        description="One subcommand per stage, each with its own options; any field of the preset that the stage "
        "reads is a flag (--levels, --ppo-*, --bench-*, --data-*); presets: "
        f"{', '.join(sorted(KINETIX_PRESETS))} (docs/guides/kinetix.md; measured costs in docs/notes/).",
    )
    stages = kin.add_subparsers(dest="stage", required=True, metavar="STAGE")
    for name, stage in kinetix_stages().items():
        p = stages.add_parser(name, help=stage.help, description=stage.help)
        add_config_flags(p, KinetixCommand, help_of=_HELP)
        add_config_flags(p, KinetixPreset, shown=KINETIX_PRESETS["cpu"], shown_as="cpu preset", skip=stage.skip)
        for options in stage.options:
            add_config_flags(p, options, help_of=_EXPERT_SHARD_HELP if options is ExpertShard else _HELP)
        p.set_defaults(func=_kinetix)

    serve = sub.add_parser("serve", help="serve a policy over WebSocket (openpi-wire-compatible, with RTC fields)")
    add_config_flags(serve, ServeOptions)
    add_config_flags(
        serve,
        ServerConfig,
        help_of={
            "host": "bind address",
            "token": "require 'Authorization: Api-Key TOKEN' (better: set $RTC_SERVE_TOKEN, which the process "
            "list does not show)",
            "inject_latency_ms": "extra latency per reply",
        },
    )
    serve.set_defaults(func=_serve)

    rt = sub.add_parser(
        "wallclock",
        aliases=["realtime"],  # its name before the package was named for what it is (rtc.wallclock)
        help="wall-clock closed loop: simulator at 1/dt Hz, real threads, injected latency",
        description=f"Every field of WallClockConfig is a flag. Methods: {', '.join(METHODS)}.",
    )
    add_config_flags(
        rt,
        WallClockConfig,
        help_of={
            "task": "a suite task, or kinetix-<level> (experts from rtc kinetix run)",
            "latencies_ms": "injected latencies in ms",
            "dt": "control period in seconds",
            "preset": "the rtc bench (or rtc kinetix) preset whose cached policy is used",
        },
    )
    add_config_flags(rt, OutDir, help_of=_HELP)
    rt.set_defaults(func=_wallclock)
    return parser


def usable_cores() -> int:
    """The cores this process may run on: its affinity mask where the OS has one (``taskset -c 0``
    gives 1 on a 2-core machine, where ``os.cpu_count()`` says 2), else the machine's count."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def use_every_core() -> None:
    """Make each usable CPU core a JAX device (before JAX starts), so ``--devices 0`` splits
    rollouts and PPO seeds over all of them. A no-op once JAX is imported or when ``XLA_FLAGS``
    already sets a device count; it does not affect GPUs."""
    flag = "--xla_force_host_platform_device_count"
    if "jax" in sys.modules or flag in os.environ.get("XLA_FLAGS", ""):
        return
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flag}={usable_cores()}".strip()


_EXTRA_OF = {"jax": "bench", "flax": "bench", "optax": "bench", "matplotlib": "bench", "tqdm": "bench"}
_EXTRA_OF |= {"torch": "torch", "kinetix": "kinetix", "diffusers": "diffusion"}


def main(argv: Sequence[str] | None = None) -> None:
    use_every_core()
    try:
        args = build_parser().parse_args(argv)
        args.argv = list(sys.argv[1:] if argv is None else argv)
        args.func(args)
    except ModuleNotFoundError as exc:  # a robot-side install (rtc[client]) has NumPy, msgpack, websockets only
        extra = _EXTRA_OF.get((exc.name or "").split(".")[0])
        if extra is None:
            raise
        raise SystemExit(f"rtc: this needs {exc.name}, which is not installed: pip install 'rtc[{extra}]'") from exc


if __name__ == "__main__":
    main()
