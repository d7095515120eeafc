"""The one command-line entry point: ``rtc <command> [options]``."""

from __future__ import annotations

import argparse
import dataclasses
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rtc", description="Real-time chunking for action-chunking flow policies.")
    sub = parser.add_subparsers(dest="command", required=True)
    from rtc.demo import DemoConfig

    demo = sub.add_parser("demo", help="RTC vs baselines on the analytic obstacle policy (table + plot)")
    _add_config_args(demo, DemoConfig)
    demo.add_argument("--out", default="rtc-results", help="output directory (default: rtc-results)")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
