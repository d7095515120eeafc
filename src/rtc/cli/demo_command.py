"""``rtc demo``: RTC against its baselines on the analytic obstacle policy (a table and a plot)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rtc.cli.options import HELP, OutDir
from rtc.utils.flags import add_config_flags, config_from_args


def add_parser(sub: Any) -> None:
    from rtc.demo import DemoConfig

    demo = sub.add_parser("demo", help="RTC vs baselines on the analytic obstacle policy (table + plot)")
    add_config_flags(demo, DemoConfig)
    add_config_flags(demo, OutDir, help_of=HELP)
    demo.set_defaults(func=run)


def run(args: argparse.Namespace) -> None:
    from rtc import demo

    demo.main(config_from_args(demo.DemoConfig(), args), Path(config_from_args(OutDir(), args).out))
