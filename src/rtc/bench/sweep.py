"""Sweep cells through the engine into a tidy, resumable CSV (one row per task x method x knobs)."""

from __future__ import annotations

import csv
import dataclasses
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh

from rtc.bench.claims import outcomes_to_hex
from rtc.bench.engine import RolloutStats, make_rollout_fn
from rtc.bench.stats import wilson_interval
from rtc.methods import FLOW_STEPS, GUIDANCE_LIMIT, get_method
from rtc.tasks.base import Task
from rtc.timeline import headline_horizon


@dataclasses.dataclass(frozen=True)
class Cell:
    task: str
    method: str
    d: int
    s: int
    beta: float = GUIDANCE_LIMIT
    num_steps: int = FLOW_STEPS
    seed: int = 0

    def key(self) -> tuple[str, ...]:
        return tuple(str(v) for v in dataclasses.astuple(self))


KEY_FIELDS = tuple(f.name for f in dataclasses.fields(Cell))
METRIC_FIELDS = ("vel_max", "vel_rms", "acc_max", "acc_rms", "jerk_max", "jerk_rms", "jump_max", "jump_mean")
COLUMNS = (
    *KEY_FIELDS,
    "rollouts",
    "successes",
    "solve_rate",
    "ci_low",
    "ci_high",
    "throughput",
    "elapsed_mean",
    "pauses_mean",
    *METRIC_FIELDS,
    "acc_max_sd",
    "outcomes",
    "seconds",
)


def valid_horizons(d: int, horizon: int) -> range:
    """Execution horizons the paper allows for delay d: ``max(1, d) <= s <= H - d``."""
    return range(headline_horizon(d), horizon - d + 1)


def summarise(cell: Cell, stats: RolloutStats, seconds: float) -> dict[str, Any]:
    """One CSV row: successes, Wilson 95% interval, throughput and means of the smoothness metrics.

    ``throughput``: the paper's real-world metric, successes per 1000 control periods of elapsed
    time (pauses included), averaged over rollouts. ``outcomes``: every rollout's success, packed
    (``rtc.bench.claims.outcomes_to_hex``), for the paired comparisons of the claims.
    """
    st = {k: np.asarray(v, np.float64) for k, v in stats._asdict().items()}
    n, k = len(st["success"]), int(st["success"].sum())
    low, high = wilson_interval(k, n)
    row: dict[str, Any] = dataclasses.asdict(cell) | {
        "rollouts": n,
        "successes": k,
        "solve_rate": k / n,
        "ci_low": low,
        "ci_high": high,
        "throughput": float(np.mean(st["success"] / np.maximum(st["elapsed"], 1.0)) * 1000),
        "elapsed_mean": float(st["elapsed"].mean()),
        "pauses_mean": float(st["pauses"].mean()),
        "seconds": seconds,
        "acc_max_sd": float(st["acc_max"].std(ddof=1)) if n > 1 else 0.0,
        "outcomes": outcomes_to_hex(st["success"] > 0.5),
    }
    row |= {m: float(st[m].mean()) for m in METRIC_FIELDS}
    return row


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def done_keys(path: Path) -> set[tuple[str, ...]]:
    return {tuple(r[k] for k in KEY_FIELDS) for r in read_rows(path)}


def append_row(path: Path, row: dict[str, Any]) -> None:
    """Append (creating the file with a header); flushed per row, so an interrupted sweep resumes."""
    new = not path.exists()
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        if new:
            writer.writeheader()
        writer.writerow({c: row[c] for c in COLUMNS})


def run_cells(
    task: Task,
    apply: Callable[..., Any],
    params: Any,
    weak_params: Any,
    cells: Iterable[Cell],
    csv_path: Path,
    horizon: int,
    rollouts: int,
    bid_samples: int,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    mesh: Mesh | None = None,
    correction: tuple[Callable[..., Any], Any] | None = None,
    **space_options: Any,
) -> list[dict[str, Any]]:
    """Run every cell not already in ``csv_path``; one compilation per method; ``mesh`` splits the
    rollouts over devices; ``correction``: A2C2's head ``(apply, params)``, for corrected methods;
    ``space_options``: a policy in its own action space (``make_rollout_fn``'s ``action_space``,
    ``state_of``, ``anchor``)."""
    head_apply, head_params = correction if correction is not None else (None, None)
    done = done_keys(csv_path)  # read once, not once per cell
    todo = [c for c in cells if c.key() not in done]
    rows = []
    fns: dict[str, Callable[..., RolloutStats]] = {}
    for cell in todo:
        get_method(cell.method)  # a clear error for an unknown method, before any compilation
        if cell.s not in valid_horizons(cell.d, horizon):
            raise ValueError(f"cell {cell}: s must satisfy max(1, d) <= s <= H - d = {horizon - cell.d}")
        if cell.method not in fns:
            fns[cell.method] = make_rollout_fn(
                task,
                apply,
                cell.method,
                horizon,
                task.action_dim,
                rollouts,
                bid_samples,
                mesh=mesh,
                correction=head_apply,
                **space_options,
            )
        t0 = time.perf_counter()
        stats = fns[cell.method](
            params, weak_params, jax.random.key(cell.seed), cell.d, cell.s, cell.beta, cell.num_steps, head_params
        )
        stats = jax.block_until_ready(stats)
        row = summarise(cell, stats, time.perf_counter() - t0)
        append_row(csv_path, row)
        rows.append(row)
        if on_row is not None:
            on_row(row)
    return rows
