"""Timing for the benchmark scripts (``benchmarks/``): one way to time calls, to time a baseline and
a candidate alternately, to summarise samples, and to write the result file a results page is
generated from.

Interleaved because these machines are shared and noisy: timing the baseline and the candidate
alternately (A, B, A, B, ...) makes a change of load hit both alike, so their ratio, which is what
a benchmark reports, stays meaningful when the absolute times do not. JAX results are waited for
(``block_until_ready``) inside the timed region, since JAX dispatches asynchronously.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def rss_mb(pid: int | str = "self") -> float:
    """A process's resident memory in MB (Linux ``/proc``): what the soaks compare at start and end."""
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024


def _wait(result: Any) -> Any:
    """Block on JAX arrays in ``result`` (a no-op for anything else, and when JAX is not loaded)."""
    if "jax" in sys.modules:
        import jax

        return jax.block_until_ready(result)
    return result


def time_calls(fn: Callable[[], Any], calls: int, warmup: int = 1) -> np.ndarray:
    """Seconds per call of ``fn()``, ``calls`` times after ``warmup`` untimed calls (compilation)."""
    if calls < 1:
        raise ValueError(f"calls must be >= 1, got {calls}")
    for _ in range(warmup):
        _wait(fn())
    out = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        _wait(fn())
        out[i] = time.perf_counter() - t0
    return out


def interleaved(fns: Sequence[Callable[[], Any]], repeats: int, warmup: int = 1) -> list[np.ndarray]:
    """Seconds per call of each of ``fns``, timed in turn ``repeats`` times (module doc)."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    for fn in fns:
        for _ in range(warmup):
            _wait(fn())
    samples = [np.empty(repeats) for _ in fns]
    for r in range(repeats):
        for out, fn in zip(samples, fns, strict=True):
            t0 = time.perf_counter()
            _wait(fn())
            out[r] = time.perf_counter() - t0
    return samples


def interleaved_ms(
    base: Callable[..., Any], base_args: Sequence[Any], fn: Callable[..., Any], fn_args: Sequence[Any], repeats: int
) -> tuple[float, float]:
    """Median milliseconds of ``base(*base_args)`` and of ``fn(*fn_args)``, timed alternately."""
    a, b = interleaved([lambda: base(*base_args), lambda: fn(*fn_args)], repeats)
    return float(np.median(a)) * 1e3, float(np.median(b)) * 1e3


def percentiles(seconds: np.ndarray | Sequence[float], unit: str = "ms") -> dict[str, float]:
    """``{"p50", "p99", "max"}`` of ``seconds`` in ``unit`` ("s", "ms" or "us")."""
    scale = {"s": 1.0, "ms": 1e3, "us": 1e6}
    if unit not in scale:
        raise ValueError(f"unit must be one of {sorted(scale)}, got {unit!r}")
    x = np.asarray(seconds, dtype=np.float64) * scale[unit]
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def summed_speedup(rows: Sequence[dict[str, Any]], base: str = "whole_s", candidate: str = "compact_s") -> float:
    """The baseline's seconds over the candidate's, each summed over ``rows`` (a result file's):
    several cells or rounds as one ratio, each weighted by its time (a mean of per-row ratios
    would weigh a short row as much as a long one)."""
    if not rows:
        raise ValueError("rows must not be empty")
    return sum(r[base] for r in rows) / sum(r[candidate] for r in rows)


def add_json_argument(parser: argparse.ArgumentParser) -> None:
    """``--json PATH``: also write the rows as a result file (``write_json``)."""
    parser.add_argument("--json", type=Path, default=None, help="also write the rows to this JSON file")


def machine() -> dict[str, Any]:
    """What a timing was measured on: the processor (its model name where Linux gives one) and its
    core count, and Python's version."""
    processor = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    names = (
        [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines() if line.startswith("model name")]
        if cpuinfo.exists()
        else []
    )
    if names:
        processor = f"{names[0]}, {os.cpu_count()} cores"
    return {"processor": processor, "python": platform.python_version()}


def write_json(path: Path | None, benchmark: str, rows: list[dict[str, Any]], **settings: Any) -> Path | None:
    """The rows of one run as ``{"benchmark", "command", "machine", "settings", "rows"}``, so that a
    results page can be generated from the file and say how to reproduce it; nothing for ``None``."""
    if path is None:
        return None
    payload = {
        "benchmark": benchmark,
        "command": shlex.join(["python", *sys.argv]),
        "machine": machine(),
        "settings": settings,
        "rows": rows,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=1, sort_keys=True, default=str) + "\n")
    return path
