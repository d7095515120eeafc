"""The one command-line entry point: ``rtc <command> [options]``, one module per command
(``*_command.py``: its parser and what it runs) and the option groups they share (``options``)."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from rtc.cli import bench_command, demo_command, kinetix_command, serve_command, wallclock_command
from rtc.cli.bench_command import BenchCommand
from rtc.cli.options import ShardOptions

__all__ = ["BenchCommand", "ShardOptions", "build_parser", "main", "use_every_core"]

_COMMANDS = (demo_command, bench_command, kinetix_command, serve_command, wallclock_command)


def build_parser() -> argparse.ArgumentParser:
    """Every subcommand's options come from config dataclasses (``rtc.utils.flags``): the subcommand's
    own config (a flag replaces that field of the chosen preset) and the small option dataclasses
    (``rtc.cli.options``: where to write, progress bars, devices, which preset)."""
    parser = argparse.ArgumentParser(prog="rtc", description="Real-time chunking for action-chunking flow policies.")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in _COMMANDS:
        command.add_parser(sub)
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
