"""The one command-line entry point: ``rtc <command> [options]``."""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from rtc.flags import add_config_flags, config_from_args

_OUT = "output directory (default: rtc-results)"
_DEVICES = (
    "local devices to split the sweep's rollouts (and PPO's seeds) over; 0 = all (default; on a CPU every core is "
    "a device unless XLA_FLAGS sets a count); results do not depend on it"
)


def _demo(args: argparse.Namespace) -> None:
    from rtc import demo

    demo.main(config_from_args(demo.DemoConfig(), args), Path(args.out))


def _command_line() -> str:
    """How this run was started, for the summary's reproduce line."""
    return shlex.join(["rtc", *sys.argv[1:]])


def _bench(args: argparse.Namespace) -> None:
    from rtc.bench.pipeline import run_bench
    from rtc.bench.presets import PRESETS

    cfg = config_from_args(PRESETS[args.preset], args)
    if args.tasks is not None:  # headline and control tasks in one flag: each goes where the preset puts it
        names = tuple(t for t in args.tasks.split(",") if t)
        control = tuple(t for t in cfg.control_tasks if t in names)
        cfg = dataclasses.replace(cfg, tasks=tuple(t for t in names if t not in control), control_tasks=control)
    if cfg != PRESETS[args.preset]:
        cfg = dataclasses.replace(cfg, command=_command_line())
    tasks = None
    if args.task:
        from rtc.tasks.user import load_task

        tasks = [load_task(spec) for spec in args.task]
    run_bench(cfg, Path(args.out), progress=not args.no_progress, tasks=tasks, devices=args.devices)


def _kinetix(args: argparse.Namespace) -> None:
    from rtc.kinetix import levels_dir, pipeline

    preset = config_from_args(pipeline.PRESETS[args.preset], args)
    if preset != pipeline.PRESETS[args.preset]:
        preset = dataclasses.replace(preset, bench=dataclasses.replace(preset.bench, command=_command_line()))
    out, progress = Path(args.out), not args.no_progress
    if args.stage == "train-expert":
        folder = levels_dir(args.levels_dir)
        for level in preset.levels:
            pipeline.experts_for(level, preset, folder, out, progress, devices=args.devices)
    elif pipeline.run(preset, args.levels_dir, out, preset.levels, progress, devices=args.devices) is None:
        raise SystemExit("no level reached an expert at this preset: nothing to sweep")


def _serve(args: argparse.Namespace) -> None:
    import logging

    from rtc.serving.server import ServeOptions, ServerConfig, build_factory

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    opts = config_from_args(ServeOptions(), args)
    cfg = config_from_args(ServerConfig(), args)
    if cfg.token is None and os.environ.get("RTC_SERVE_TOKEN"):
        cfg = dataclasses.replace(cfg, token=os.environ["RTC_SERVE_TOKEN"])
    served = build_factory(opts.policy, opts.checkpoint, opts.num_steps)
    server = served.server(cfg)
    # Ctrl-C and SIGTERM (docker stop, systemd) raise KeyboardInterrupt, which serve_forever
    # suppresses, even when the starting shell ignored SIGINT (a background job inherits SIG_IGN)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    print(
        f"serving {served.name} (H={served.horizon}, action_dim={served.action_dim}) on ws://{cfg.host}:{cfg.port} "
        "(GET /healthz)"
    )
    server.serve_forever()
    print("stopped")


def _realtime(args: argparse.Namespace) -> None:
    from rtc import realtime

    cfg = config_from_args(realtime.RealtimeConfig(), args)
    out = Path(args.out)
    models = realtime.load_models(cfg, out)
    episodes = realtime.run(cfg, out, models=models)
    rows = realtime.summary(episodes)
    print(realtime.format_summary(rows))
    print("latency per inference by component (ms, the paper's Table 2):")
    print(realtime.format_breakdown(rows))
    print("compared with the simulated clock at the observed delay:")
    print(realtime.format_agreement(realtime.agreement(cfg, episodes, out, models)))
    for p in realtime.plots(episodes, out, cfg.dt):
        print(f"wrote {p}")


def build_parser() -> argparse.ArgumentParser:
    """Every subcommand's options come from its config dataclass (``rtc.flags``): a flag replaces
    that field of the chosen preset; the few options that are not config fields are added here."""
    from rtc.bench.presets import PRESETS
    from rtc.demo import DemoConfig
    from rtc.kinetix.pipeline import PRESETS as KINETIX_PRESETS
    from rtc.kinetix.pipeline import KinetixPreset
    from rtc.methods import METHODS
    from rtc.realtime import RealtimeConfig
    from rtc.serving.server import ServeOptions, ServerConfig

    parser = argparse.ArgumentParser(prog="rtc", description="Real-time chunking for action-chunking flow policies.")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="RTC vs baselines on the analytic obstacle policy (table + plot)")
    add_config_flags(demo, DemoConfig)
    demo.add_argument("--out", default="rtc-results", help=_OUT)
    demo.set_defaults(func=_demo)

    bench = sub.add_parser(
        "bench",
        help="train flow policies on the task suite and sweep methods x delays",
        description="Any field of the preset's BenchConfig is a flag (nested: --train-steps, --model-channel-dim); "
        f"methods: {', '.join(METHODS)}.",
    )
    bench.add_argument(
        "--preset", choices=sorted(PRESETS), default="cpu", help="cpu (default, ~18 min on 2 cores), paper, smoke"
    )
    bench.add_argument(
        "--tasks", default=None, help="comma-separated subset of the preset's tasks (control tasks stay control)"
    )
    bench.add_argument(
        "--task",
        action="append",
        default=[],
        metavar="MODULE:NAME",
        help="your own task instead of the suite: package.module:Name or path/to/file.py:Name (a class, factory "
        "or object with the rtc.tasks.Task attributes); repeat for several",
    )
    add_config_flags(
        bench, type(PRESETS["cpu"]), shown=PRESETS["cpu"], shown_as="cpu preset", skip=("name", "tasks", "command")
    )
    bench.add_argument("--out", default="rtc-results", help=_OUT)
    bench.add_argument("--no-progress", action="store_true", help="no progress bars")
    bench.add_argument("--devices", type=int, default=0, help=_DEVICES)
    bench.set_defaults(func=_bench)

    kin = sub.add_parser(
        "kinetix",
        help="the paper's Kinetix levels: PPO experts -> data -> flow policy -> sweep",
        description="Any field of the preset (KinetixPreset: --levels, --ppo-*, --bench-*) is a flag.",
    )
    kin.add_argument(
        "stage", choices=("run", "train-expert"), help="run: every stage (cached, resumable); train-expert: PPO only"
    )
    kin.add_argument(
        "--preset", choices=sorted(KINETIX_PRESETS), default="cpu", help="cpu: up to ~95 min of PPO per level a core"
    )
    kin_skip = ("name", "bench.name", "bench.tasks", "bench.control_tasks", "bench.command")
    add_config_flags(kin, KinetixPreset, shown=KINETIX_PRESETS["cpu"], shown_as="cpu preset", skip=kin_skip)
    kin.add_argument("--levels-dir", default=None, help="folder with the paper's level files (or $RTC_KINETIX_LEVELS)")
    kin.add_argument("--out", default="rtc-results", help=_OUT)
    kin.add_argument("--no-progress", action="store_true", help="no progress bars")
    kin.add_argument("--devices", type=int, default=0, help=_DEVICES)
    kin.set_defaults(func=_kinetix)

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
        "realtime",
        help="wall-clock closed loop: simulator at 1/dt Hz, real threads, injected latency",
        description=f"Every field of RealtimeConfig is a flag. Methods: {', '.join(METHODS)}.",
    )
    add_config_flags(
        rt,
        RealtimeConfig,
        help_of={
            "task": "a suite task, or kinetix-<level> (experts from rtc kinetix run)",
            "latencies_ms": "injected latencies in ms",
            "dt": "control period in seconds",
            "preset": "the rtc bench (or rtc kinetix) preset whose cached policy is used",
        },
    )
    rt.add_argument("--out", default="rtc-results", help=_OUT)
    rt.set_defaults(func=_realtime)
    return parser


def use_every_core() -> None:
    """Make each CPU core a JAX device (before JAX starts), so ``--devices 0`` splits rollouts and
    PPO seeds over all of them. A no-op once JAX is imported or when ``XLA_FLAGS`` already sets
    a device count; it does not affect GPUs."""
    flag = "--xla_force_host_platform_device_count"
    if "jax" in sys.modules or flag in os.environ.get("XLA_FLAGS", ""):
        return
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flag}={os.cpu_count() or 1}".strip()


def main(argv: Sequence[str] | None = None) -> None:
    use_every_core()
    args = build_parser().parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
