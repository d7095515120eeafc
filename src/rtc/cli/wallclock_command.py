"""``rtc wallclock``: the closed loop on the wall clock (a simulator at 1/dt Hz, real threads,
injected latency)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rtc.cli.options import HELP, OutDir
from rtc.utils.flags import add_config_flags, config_from_args


def add_parser(sub: Any) -> None:
    from rtc.methods import METHODS
    from rtc.wallclock import WallClockConfig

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
    add_config_flags(rt, OutDir, help_of=HELP)
    rt.set_defaults(func=run)


def run(args: argparse.Namespace) -> None:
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
