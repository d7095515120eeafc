"""The one command-line entry point: ``rtc <command> [options]``."""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def _add_config_args(parser: argparse.ArgumentParser, config_cls: type) -> None:
    """Every field of a frozen config dataclass becomes ``--field-name`` with its default."""
    for field in dataclasses.fields(config_cls):
        parser.add_argument(
            f"--{field.name.replace('_', '-')}",
            type=type(field.default),
            default=field.default,
            help=f"(default: {field.default})",
        )


def _config_from_args(config_cls: type, args: argparse.Namespace) -> Any:
    return config_cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(config_cls)})


def _demo(args: argparse.Namespace) -> None:
    from rtc import demo

    demo.main(_config_from_args(demo.DemoConfig, args), Path(args.out))


def _bench(args: argparse.Namespace) -> None:
    import dataclasses as dc

    from rtc.bench.pipeline import run_bench
    from rtc.bench.presets import PRESETS

    cfg = PRESETS[args.preset]
    if args.tasks:
        names = tuple(args.tasks.split(","))
        control = tuple(t for t in cfg.control_tasks if t in names)
        cfg = dc.replace(cfg, tasks=tuple(t for t in names if t not in control), control_tasks=control)
    if args.rollouts:
        cfg = dc.replace(cfg, rollouts=args.rollouts)
    tasks = None
    if args.task:
        from rtc.tasks.user import load_task

        tasks = [load_task(spec) for spec in args.task]
    run_bench(cfg, Path(args.out), progress=not args.no_progress, tasks=tasks, devices=args.devices)


def _kinetix(args: argparse.Namespace) -> None:
    import dataclasses as dc

    from rtc.kinetix import levels_dir, pipeline

    preset = pipeline.PRESETS[args.preset]
    if args.rollouts:
        preset = dc.replace(preset, bench=dc.replace(preset.bench, rollouts=args.rollouts))
    levels = tuple(args.levels.split(",")) if args.levels else None
    out, progress = Path(args.out), not args.no_progress
    if args.stage == "train-expert":
        folder = levels_dir(args.levels_dir)
        for level in levels or preset.levels:
            pipeline.experts_for(level, preset, folder, out, progress, devices=args.devices)
    elif pipeline.run(preset, args.levels_dir, out, levels, progress, devices=args.devices) is None:
        raise SystemExit("no level reached an expert at this preset: nothing to sweep")


def _serve(args: argparse.Namespace) -> None:
    import logging

    from rtc.serving.server import ServerConfig, build_factory

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    served = build_factory(args.policy, args.checkpoint, args.num_steps)
    cfg = ServerConfig(
        host=args.host,
        port=args.port,
        token=args.token or os.environ.get("RTC_SERVE_TOKEN") or None,
        max_message_bytes=int(args.max_message_mb * 2**20),
        inject_latency_ms=args.inject_latency,
    )
    server = served.server(cfg)
    # Ctrl-C and SIGTERM (docker stop, systemd) raise KeyboardInterrupt, which serve_forever
    # suppresses, even when the starting shell ignored SIGINT (a background job inherits SIG_IGN)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    print(
        f"serving {served.name} (H={served.horizon}, action_dim={served.action_dim}) on ws://{args.host}:{args.port} "
        "(GET /healthz)"
    )
    server.serve_forever()
    print("stopped")


def _realtime(args: argparse.Namespace) -> None:
    from rtc import realtime

    cfg = realtime.RealtimeConfig(
        task=args.task,
        methods=tuple(args.methods.split(",")),
        latencies_ms=tuple(float(x) for x in args.latencies.split(",")),
        dt=args.dt,
        episodes=args.episodes,
        min_execution_horizon=args.min_execution_horizon,
        remote=args.remote,
        preset=args.preset,
        levels_dir=args.levels_dir,
    )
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


_DEVICES = (
    "local devices to split the sweep's rollouts (and PPO's seeds) over; 0 = all (default; on a CPU every core is "
    "a device unless XLA_FLAGS sets a count); results do not depend on it"
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rtc", description="Real-time chunking for action-chunking flow policies.")
    sub = parser.add_subparsers(dest="command", required=True)
    from rtc.demo import DemoConfig

    demo = sub.add_parser("demo", help="RTC vs baselines on the analytic obstacle policy (table + plot)")
    _add_config_args(demo, DemoConfig)
    demo.add_argument("--out", default="rtc-results", help="output directory (default: rtc-results)")
    demo.set_defaults(func=_demo)

    from rtc.bench.presets import PRESETS

    bench = sub.add_parser("bench", help="train flow policies on the task suite and sweep methods x delays")
    bench.add_argument(
        "--preset", choices=sorted(PRESETS), default="cpu", help="cpu (default, ~16 min on 2 cores), paper, smoke"
    )
    bench.add_argument("--tasks", default="", help="comma-separated subset of the preset's tasks")
    bench.add_argument(
        "--task",
        action="append",
        default=[],
        metavar="MODULE:NAME",
        help="your own task instead of the suite: package.module:Name or path/to/file.py:Name (a class, factory "
        "or object with the rtc.tasks.Task attributes); repeat for several",
    )
    bench.add_argument("--rollouts", type=int, default=0, help="override rollouts per cell")
    bench.add_argument("--out", default="rtc-results", help="output directory (default: rtc-results)")
    bench.add_argument("--no-progress", action="store_true", help="no progress bars")
    bench.add_argument("--devices", type=int, default=0, help=_DEVICES)
    bench.set_defaults(func=_bench)

    kin = sub.add_parser("kinetix", help="the paper's Kinetix levels: PPO experts -> data -> flow policy -> sweep")
    kin.add_argument(
        "stage", choices=("run", "train-expert"), help="run: every stage (cached, resumable); train-expert: PPO only"
    )
    kin.add_argument(
        "--preset", choices=("smoke", "cpu", "paper"), default="cpu", help="cpu: ~2 h per level on 2 cores"
    )
    kin.add_argument("--levels", default="", help="comma-separated levels (default: the preset's)")
    kin.add_argument("--levels-dir", default=None, help="folder with the paper's level files (or $RTC_KINETIX_LEVELS)")
    kin.add_argument("--rollouts", type=int, default=0, help="override rollouts per cell")
    kin.add_argument("--out", default="rtc-results", help="output directory (default: rtc-results)")
    kin.add_argument("--no-progress", action="store_true", help="no progress bars")
    kin.add_argument("--devices", type=int, default=0, help=_DEVICES)
    kin.set_defaults(func=_kinetix)

    serve = sub.add_parser("serve", help="serve a policy over WebSocket (openpi-wire-compatible, with RTC fields)")
    serve.add_argument("--policy", choices=("obstacle", "checkpoint"), default="obstacle")
    serve.add_argument("--checkpoint", default=None, help="a policy.msgpack written by rtc bench")
    serve.add_argument("--host", default="127.0.0.1", help="bind address (default: loopback only)")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument(
        "--token",
        default=None,
        help="require 'Authorization: Api-Key TOKEN' (better: set $RTC_SERVE_TOKEN, which the process list does not show)",
    )
    serve.add_argument("--max-message-mb", type=float, default=16.0)
    serve.add_argument("--inject-latency", type=float, default=0.0, metavar="MS", help="extra latency per reply")
    serve.add_argument("--num-steps", type=int, default=5, help="flow steps")
    serve.set_defaults(func=_serve)

    rt = sub.add_parser("realtime", help="wall-clock closed loop: simulator at 1/dt Hz, real threads, injected latency")
    rt.add_argument(
        "--task", default="obstacle", help="a suite task, or kinetix-<level> (experts from rtc kinetix run)"
    )
    rt.add_argument("--levels-dir", default=None, help="Kinetix level files (or $RTC_KINETIX_LEVELS)")
    rt.add_argument(
        "--methods", default="synchronous,naive,te_sparse,te_dense,rtc,training_time", help="any runtime method"
    )
    rt.add_argument("--latencies", default="0,100,200", help="injected latencies in ms, comma-separated")
    rt.add_argument("--dt", type=float, default=0.02, help="control period in seconds (default 0.02: 50 Hz)")
    rt.add_argument("--episodes", type=int, default=8, help="episodes per method and latency")
    rt.add_argument("--min-execution-horizon", type=int, default=4)
    rt.add_argument("--remote", action="store_true", help="run the policy behind rtc serve on loopback")
    rt.add_argument("--preset", default="cpu", help="the rtc bench preset whose cached policy is used")
    rt.add_argument("--out", default="rtc-results")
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
