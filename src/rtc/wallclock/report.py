"""What a run reports: the summary table, the paper's Table 2 (latency by component), the figures."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rtc.utils.plotting import pyplot, save

if TYPE_CHECKING:
    from rtc.wallclock.loop import Episode

BREAKDOWN = ("model", "queue", "network", "injected", "other", "total")  # Table 2's columns, ms


def breakdown(e: Episode, policy: Any, first_timing: int) -> dict[str, float]:
    """The paper's Table 2 for one episode: mean ms per (non-warm-up) inference by component.
    Remote policies time each component themselves; in-process, everything but the injected
    latency is the model."""
    timings = getattr(policy, "timings", None)
    if timings is not None:  # remote: the server's and the client's clocks
        parts = [t.components() for t in timings[first_timing + 1 :] or timings[first_timing:]]
        return {k: float(np.mean([p[k] for p in parts])) for k in BREAKDOWN}
    total = float(np.mean(e.latency_s) * 1e3) if e.latency_s else 0.0
    model = max(total - e.latency_ms, 0.0)
    return {"model": model, "queue": 0.0, "network": 0.0, "injected": e.latency_ms, "other": 0.0, "total": total}


def _mean(values: list[float]) -> float:
    return float(np.mean(values))


def summary(episodes: list[Episode]) -> list[dict[str, Any]]:
    """One row per method and latency: means over episodes (p99 over every tick)."""
    rows = []
    for method in dict.fromkeys(e.method for e in episodes):
        for latency in dict.fromkeys(e.latency_ms for e in episodes):
            es = [e for e in episodes if e.method == method and e.latency_ms == latency]
            if not es:
                continue
            delays = [x for e in es for x in e.observed_delays]
            with_breakdown = [e for e in es if e.breakdown]
            rows.append(
                {
                    "method": method,
                    "latency_ms": latency,
                    "episodes": len(es),
                    "success": _mean([e.success for e in es]),
                    "throughput": _mean([e.success / e.wall_s for e in es]),  # successes per second
                    "wall_s": _mean([e.wall_s for e in es]),
                    "median_d": float(np.median(delays)) if delays else 0.0,
                    "pauses": _mean([e.pauses for e in es]),
                    "underruns": _mean([e.underruns for e in es]),
                    "deadline_misses": _mean([e.deadline_misses for e in es]),
                    "excess_acc": _mean([e.excess_acc for e in es]),
                    "model_ms": _mean([x for e in es for x in e.latency_s] or [0.0]) * 1e3,
                    "acc_max": _mean([e.metrics.get("acc_max", 0.0) for e in es]),
                    "tick_late_p99_ms": float(np.percentile([x for e in es for x in e.tick_late_ms], 99)),
                    "get_action_p99_us": float(np.percentile([x for e in es for x in e.get_action_us], 99)),
                    "breakdown": {k: _mean([e.breakdown[k] for e in with_breakdown]) for k in BREAKDOWN}
                    if with_breakdown
                    else {},
                }
            )
    return rows


def format_breakdown(rows: list[dict[str, Any]]) -> str:
    """The paper's Table 2 per method and latency: mean ms per inference by component."""
    lines = [f"{'method':<14} {'+ms':>5} " + " ".join(f"{k:>9}" for k in BREAKDOWN)]
    for r in rows:
        if r["breakdown"]:
            lines.append(
                f"{r['method']:<14} {r['latency_ms']:>5.0f} "
                + " ".join(f"{r['breakdown'][k]:>9.2f}" for k in BREAKDOWN)
            )
    return "\n".join(lines)


SUMMARY_COLUMNS = (
    "success",
    "throughput",
    "median_d",
    "model_ms",
    "pauses",
    "underruns",
    "excess_acc",
    "deadline_misses",
    "tick_late_p99_ms",
)


def format_summary(rows: list[dict[str, Any]]) -> str:
    lines = [f"{'method':<14} {'+ms':>5} " + " ".join(f"{c:>16}" for c in SUMMARY_COLUMNS)]
    for r in rows:
        values = " ".join(f"{r[c]:>16.3f}" for c in SUMMARY_COLUMNS)
        lines.append(f"{r['method']:<14} {r['latency_ms']:>5.0f} " + values)
    return "\n".join(lines)


def _throughput_sem(episodes: list[Episode], method: str, latency_ms: float) -> float:
    rates = [e.success / e.wall_s for e in episodes if e.method == method and e.latency_ms == latency_ms]
    return float(np.std(rates) / np.sqrt(len(rates)))


def plots(episodes: list[Episode], out_dir: Path, dt: float) -> list[Path]:
    plt = pyplot()

    rows = summary(episodes)
    written = []
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for method in dict.fromkeys(r["method"] for r in rows):
        rs = [r for r in rows if r["method"] == method]
        sem = [_throughput_sem(episodes, method, r["latency_ms"]) for r in rs]
        ax.errorbar(
            [r["latency_ms"] for r in rs], [r["throughput"] for r in rs], yerr=sem, marker="o", capsize=3, label=method
        )
    ax.set(
        xlabel="injected latency (ms)",
        ylabel="throughput (successes / s)",
        title="Throughput vs latency (Fig. 6 right)",
    )
    written.append(save(fig, out_dir / "wallclock_throughput.png", ax))

    fig, ax = plt.subplots(figsize=(5, 3.6))
    for method in dict.fromkeys(e.method for e in episodes):
        es = [e for e in episodes if e.method == method]
        times = np.cumsum([e.wall_s for e in es])
        ax.step(times, np.cumsum([e.success for e in es]), where="post", label=method)
    ax.set(
        xlabel="wall time (s), all latencies back to back",
        ylabel="cumulative successes",
        title="Successes vs time (Fig. 6 left)",
    )
    written.append(save(fig, out_dir / "wallclock_cumulative.png", ax))

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for method in dict.fromkeys(e.method for e in episodes):
        e = next(e for e in episodes if e.method == method and e.latency_ms == max(x.latency_ms for x in episodes))
        y = np.asarray(e.lateral)
        tt = np.arange(len(y)) * dt
        axes[0].plot(tt, y, label=method)
        axes[1].plot(tt[1:], np.diff(y) / dt)
        axes[2].plot(tt[2:], np.diff(y, n=2) / dt**2)
    for ax, label in zip(axes, ("action (dim 0)", "velocity", "acceleration"), strict=True):
        ax.set_ylabel(label)
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(fontsize=7, ncol=3)
    axes[0].set_title(f"One episode per method at +{max(x.latency_ms for x in episodes):.0f} ms (Fig. 1 bottom)")
    written.append(save(fig, out_dir / "wallclock_traces.png"))
    return written
