"""Figures and the summary table, from the results CSV alone (paper Figs. 5, 7, 8).

Every figure is a function of the CSV, so a sweep run elsewhere (a GPU box) is plotted here the
same way. Bands are 95% Wilson intervals; averages over tasks pool successes and trials.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from rtc.bench import claims
from rtc.bench.stages import StageTimes
from rtc.bench.stats import wilson_interval
from rtc.bench.sweep import read_rows
from rtc.methods import GUIDANCE_LIMIT
from rtc.timeline import headline_horizon
from rtc.utils.plotting import pyplot, save

DEFAULT_BETA = GUIDANCE_LIMIT  # the beta of the main grid
# one colour per registered method (a test checks that none is missing or shared), so a figure
# with many methods never gives two of them matplotlib's same default colour
COLORS = {
    "rtc": "tab:red",
    "naive": "tab:orange",
    "hard": "tab:blue",
    "bid": "tab:purple",
    "bid_weak": "tab:pink",
    "te_sparse": "tab:brown",
    "te_dense": "tab:olive",
    "synchronous": "tab:gray",
    "linear": "tab:cyan",
    "ones": "yellowgreen",
    "inpaint": "magenta",
    "training_time": "black",
    "rtc_identity": "darkred",
    "rtc_first2": "salmon",
    "a2c2": "tab:green",
    "rtc_a2c2": "darkgreen",
    "vlash": "steelblue",
}


def _typed(rows: Iterable[dict[str, str]]) -> list[dict[str, Any]]:
    out = []
    for r in rows:
        t: dict[str, Any] = dict(r)
        for k in ("d", "s", "num_steps", "seed", "rollouts", "successes"):
            t[k] = int(r[k])
        for k, v in r.items():
            if k not in t or (isinstance(t[k], str) and k not in ("task", "method", "outcomes")):
                t[k] = float(v)
        out.append(t)
    return out


def load(csv_path: Path) -> list[dict[str, Any]]:
    return _typed(read_rows(csv_path))


def main_grid(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The Figure-5-left cells: s = max(1, d), the default beta."""
    return [r for r in rows if r["s"] == headline_horizon(r["d"]) and r["beta"] == DEFAULT_BETA]


def pooled(
    rows: list[dict[str, Any]], key: Callable[[dict[str, Any]], Any]
) -> dict[Any, tuple[float, float, float, int]]:
    """Group rows, pool successes/trials: key -> (rate, ci_low, ci_high, tasks)."""
    groups: dict[Any, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[key(r)].append(r)
    out = {}
    for k, rs in groups.items():
        succ, trials = sum(r["successes"] for r in rs), sum(r["rollouts"] for r in rs)
        out[k] = (succ / trials, *wilson_interval(succ, trials), len(rs))
    return out


def _plot_lines(
    ax: Any, series: dict[str, list[tuple[float, float, float, float]]], xlabel: str, ylabel: str = "solve rate"
) -> None:
    for method, pts in series.items():
        pts = sorted(pts)
        x, y, lo, hi = (np.array(v) for v in zip(*pts, strict=True))
        ax.plot(x, y, "-o", ms=3, color=COLORS.get(method), label=method)
        ax.fill_between(x, lo, hi, color=COLORS.get(method), alpha=0.15)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def _series(rows: list[dict[str, Any]], x: str) -> dict[str, list[tuple[float, float, float, float]]]:
    stats = pooled(rows, lambda r: (r["method"], r[x]))
    series: dict[str, list[tuple[float, float, float, float]]] = defaultdict(list)
    for (method, xv), (rate, lo, hi, _) in stats.items():
        series[method].append((xv, rate, lo, hi))
    return series


def _per_task_figure(
    rows: list[dict[str, Any]], x: str, title: str, path: Path, headline: tuple[str, ...] = ()
) -> None:
    """One panel per task, plus the average over the ``headline`` tasks (all tasks when empty)."""
    plt = pyplot()

    tasks = sorted({r["task"] for r in rows})
    pooled_rows = [r for r in rows if r["task"] in headline] if headline else rows
    panels = [*tasks, "average"] if len(tasks) > 1 else tasks
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.4), squeeze=False)
    for ax, panel in zip(axes[0], panels, strict=True):
        _plot_lines(ax, _series(pooled_rows if panel == "average" else [r for r in rows if r["task"] == panel], x), x)
        ax.set_title(panel if panel != "average" or not headline else _average_title(headline))
        ax.set_ylim(-0.02, 1.02)
    fig.suptitle(title)
    save(fig, path, axes[0][-1])


def _average_title(headline: tuple[str, ...]) -> str:
    """Names the pooled tasks while they fit over one panel (~30 characters), else counts them."""
    names = ", ".join(headline)
    return f"average ({names})" if len(names) <= 30 else f"average of the {len(headline)} headline tasks"


def figures(
    rows: list[dict[str, Any]], out_dir: Path, horizon_sweep_delay: int, headline: tuple[str, ...] = ()
) -> list[Path]:
    """Every figure the rows allow; averages pool the ``headline`` tasks (all when empty)."""
    plt = pyplot()

    written = []
    all_main = main_grid(rows)
    h = max((r["s"] + r["d"] for r in rows), default=0)
    longest = [r for r in rows if r["s"] == h - r["d"] and r["beta"] == DEFAULT_BETA]
    if len({r["method"] for r in longest}) > 1 and len({r["d"] for r in longest}) > 1:
        p = out_dir / "solve_vs_delay_longest_horizon.png"
        title = f"Solve rate vs inference delay at the longest execution horizon (s = H - d, H = {h})"
        _per_task_figure(longest, "d", title, p, headline)
        written.append(p)
    if headline:
        rows = [r for r in rows if r["task"] in headline]
    main = main_grid(rows)
    core = [r for r in main if r["method"] not in ("linear", "ones", "inpaint")]
    if core:
        p = out_dir / "fig5_solve_vs_delay.png"
        every_task = [r for r in all_main if r["method"] not in ("linear", "ones", "inpaint")]
        _per_task_figure(
            every_task, "d", "Solve rate vs inference delay (s = max(d, 1), 95% Wilson bands)", p, headline
        )
        written.append(p)
    sweep = [r for r in rows if r["d"] == horizon_sweep_delay and r["beta"] == DEFAULT_BETA]
    if len({r["s"] for r in sweep}) > 1:
        p = out_dir / "fig5_solve_vs_horizon.png"
        _per_task_figure(sweep, "s", f"Solve rate vs execution horizon (d = {horizon_sweep_delay})", p)
        written.append(p)
    beta_rows = [r for r in rows if r["method"] == "rtc" and r["s"] == headline_horizon(r["d"])]
    if len({r["beta"] for r in beta_rows}) > 1:
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4))
        stats = pooled(beta_rows, lambda r: (f"d={r['d']}", r["beta"]))
        series: dict[str, list[tuple[float, float, float, float]]] = defaultdict(list)
        for (label, beta), (rate, lo, hi, _) in stats.items():
            series[label].append((beta, rate, lo, hi))
        _plot_lines(a1, series, "beta (guidance clip)")
        acc: dict[str, list[tuple[float, float]]] = defaultdict(list)
        for r in beta_rows:
            acc[f"d={r['d']}"].append((r["beta"], r["acc_max"]))
        for label, pts in sorted(acc.items()):
            by_beta: dict[float, list[float]] = defaultdict(list)
            for b, v in pts:
                by_beta[b].append(v)
            xs = sorted(by_beta)
            a2.plot(xs, [np.mean(by_beta[b]) for b in xs], "-o", ms=3, label=label)
        a2.set(xlabel="beta (guidance clip)", ylabel="max acceleration (mean over rollouts)")
        a1.set_xscale("log")
        a2.set_xscale("log")
        fig.suptitle("RTC: effect of the guidance clip beta (paper Fig. 7, averaged over tasks)")
        written.append(save(fig, out_dir / "fig7_beta.png", a1))
    ablation = [r for r in main if r["method"] in ("rtc", "linear", "ones", "hard", "inpaint")]
    if len({r["method"] for r in ablation}) > 2 or any(r["method"] == "inpaint" for r in ablation):
        fig, ax = plt.subplots(figsize=(5, 3.6))
        _plot_lines(ax, _series(ablation, "d"), "d")
        ax.set_title("Mask schedules and Diffuser inpainting (paper Fig. 8)")
        written.append(save(fig, out_dir / "fig8_schedules.png", ax))
    if core:
        fig, ax = plt.subplots(figsize=(5, 3.6))
        thr: dict[str, list[tuple[float, float, float, float]]] = defaultdict(list)
        for (method, d), vals in _mean_by(core, "throughput").items():
            thr[method].append((d, vals, vals, vals))
        _plot_lines(ax, thr, "d", "successes per 1000 control periods")
        ax.set_title("Throughput (pauses count as time)")
        written.append(save(fig, out_dir / "throughput_vs_delay.png", ax))
    return written


def _mean_by(rows: list[dict[str, Any]], field: str) -> dict[tuple[str, int], float]:
    groups: dict[tuple[str, int], list[float]] = defaultdict(list)
    for r in rows:
        groups[(r["method"], r["d"])].append(r[field])
    return {k: float(np.mean(v)) for k, v in groups.items()}


def summary_table(rows: list[dict[str, Any]]) -> str:
    """Markdown: solve rate per method (rows) and delay (columns), pooled over tasks, with CIs."""
    main = main_grid(rows)
    stats = pooled(main, lambda r: (r["method"], r["d"]))
    thr = _mean_by(main, "throughput")
    acc = _mean_by(main, "acc_max")
    methods = list(dict.fromkeys(r["method"] for r in main))
    delays = sorted({r["d"] for r in main})
    head = "| method | " + " | ".join(f"d={d}" for d in delays) + " | throughput (d=max) | max acc (d=max) |"
    lines = [head, "|" + " --- |" * (len(delays) + 3)]
    for m in methods:
        cells = [
            f"{stats[(m, d)][0]:.3f} [{stats[(m, d)][1]:.2f}, {stats[(m, d)][2]:.2f}]" if (m, d) in stats else ""
            for d in delays
        ]
        dm = delays[-1]
        lines.append(
            f"| {m} | "
            + " | ".join(cells)
            + f" | {thr.get((m, dm), float('nan')):.2f} | {acc.get((m, dm), float('nan')):.3f} |"
        )
    return "\n".join(lines)


def per_task_table(rows: list[dict[str, Any]]) -> str:
    main = main_grid(rows)
    delays = sorted({r["d"] for r in main})
    lines = ["| task | method | " + " | ".join(f"d={d}" for d in delays) + " |", "|" + " --- |" * (len(delays) + 2)]
    index = {(r["task"], r["method"], r["d"]): r for r in main}
    for task in sorted({r["task"] for r in main}):
        for m in dict.fromkeys(r["method"] for r in main if r["task"] == task):
            vals = [f"{index[(task, m, d)]['solve_rate']:.3f}" if (task, m, d) in index else "" for d in delays]
            lines.append(f"| {task} | {m} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def paired_gains(
    rows: list[dict[str, Any]],
    method: str,
    reference: str,
    tasks: Iterable[str],
    horizon_of: Callable[[int], int] | None = None,
    outcomes: claims.Outcomes | None = None,
) -> dict[int, claims.Estimate]:
    """``d -> (method - reference)``, paired over the same rollouts and pooled over ``tasks``
    (each weighs the same), at the default beta and ``s = horizon_of(d)`` (default: the
    Figure-5 cells, ``s = max(1, d)``); a delay is left out unless every task has both cells.
    ``outcomes`` is ``claims.Outcomes(rows)`` for a caller that asks of the same rows repeatedly
    (decoding every row's rollouts once, not once per call)."""
    out = outcomes if outcomes is not None else claims.Outcomes(rows)
    tasks = tuple(tasks)
    s_of = horizon_of or headline_horizon
    gains = {}
    for d in sorted({r["d"] for r in main_grid(rows)}):
        key = (d, s_of(d), DEFAULT_BETA)
        pairs = [(out.success.get((t, method, *key)), out.success.get((t, reference, *key))) for t in tasks]
        if tasks and all(a is not None and b is not None and len(a) == len(b) for a, b in pairs):
            gains[d] = claims.paired([a - b for a, b in pairs])
    return gains


def paired_table(
    rows: list[dict[str, Any]],
    reference: str,
    methods: Iterable[str],
    groups: dict[str, tuple[str, ...]],
    horizon_of: Callable[[int], int] | None = None,
) -> str:
    """Markdown: ``method - reference`` with its paired 95% interval per delay (columns), one row
    per group of tasks (``{"pooled": (...), "obstacle": ("obstacle",)}``) and method that has the
    cells (``horizon_of`` as in ``paired_gains``)."""
    delays = sorted({r["d"] for r in main_grid(rows)})
    lines = [
        f"| tasks | method - {reference} | " + " | ".join(f"d={d}" for d in delays) + " |",
        "|" + " --- |" * (len(delays) + 2),
    ]
    out = claims.Outcomes(rows)
    for group, tasks in groups.items():
        for m in methods:
            gains = paired_gains(rows, m, reference, tasks, horizon_of, outcomes=out)
            if gains:
                cells = [str(gains[d]) if d in gains else "" for d in delays]
                lines.append(f"| {group} | {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def guidance_table(rows: list[dict[str, Any]], tasks: Iterable[str], reference: str = "naive") -> str:
    """Markdown: what the pull towards the previous chunk costs or buys as its strength and shape
    change, per task: every guided method (``rtc`` at each beta swept, ``hard``, ``linear``, ...)
    minus ``reference`` at the default beta, paired over the same rollouts, at s = max(1, d).
    Empty unless the rows vary the guidance beyond the main grid's ``rtc`` and ``hard``."""
    from rtc.methods import REGISTRY

    out = claims.Outcomes(rows)
    tasks = tuple(tasks)
    fig5 = [r for r in rows if r["task"] in tasks and r["s"] == max(1, r["d"])]
    variants = sorted(
        {
            (r["method"], r["beta"])
            for r in fig5
            if r["method"] in REGISTRY and REGISTRY[r["method"]].sampler == "guided"
        }
    )
    if not set(variants) - {("rtc", DEFAULT_BETA), ("hard", DEFAULT_BETA)}:
        return ""
    delays = sorted({r["d"] for r in fig5})
    table: list[tuple[str, str, float, list[str]]] = []
    for task in tasks:
        for method, beta in variants:
            cells = []
            for d in delays:
                a, b = out.main(task, method, d, beta), out.main(task, reference, d)
                both = a is not None and b is not None and len(a) == len(b)
                cells.append(str(claims.paired([a - b])) if both else "")
            if any(cells):
                table.append((task, method, beta, cells))
    shown = [i for i in range(len(delays)) if any(cells[i] for *_, cells in table)]
    lines = [
        f"| task | method - {reference} | beta | " + " | ".join(f"d={delays[i]}" for i in shown) + " |",
        "|" + " --- |" * (len(shown) + 3),
    ]
    lines += [f"| {t} | {m} | {b:g} | " + " | ".join(cells[i] for i in shown) + " |" for t, m, b, cells in table]
    return "\n".join(lines)


def smoothness_table(rows: list[dict[str, Any]], tasks: Iterable[str]) -> str:
    """Markdown: the mean chunk-boundary jump and max acceleration per method (rows) and delay
    (columns) of the Figure-5 cells, averaged over ``tasks``: what consistency a method buys or
    costs next to its solve rate."""
    tasks = set(tasks)
    main = [r for r in main_grid(rows) if r["task"] in tasks]
    jump, acc = _mean_by(main, "jump_mean"), _mean_by(main, "acc_max")
    delays = sorted({r["d"] for r in main})
    lines = [
        "| method | " + " | ".join(f"d={d}" for d in delays) + " |",
        "|" + " --- |" * (len(delays) + 1),
    ]
    for m in dict.fromkeys(r["method"] for r in main):
        cells = [f"{jump[(m, d)]:.3f} / {acc[(m, d)]:.2f}" if (m, d) in jump else "" for d in delays]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def spreads(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Per task, the solve rate's spread over every cell at the default beta (all methods, delays,
    horizons): a task whose spread is under ``claims.MARGIN`` ranks no method."""
    rates: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        if r["beta"] == DEFAULT_BETA:
            rates[r["task"]].append(r["solve_rate"])
    return {task: max(v) - min(v) for task, v in rates.items()}


def ranking_tasks(rows: list[dict[str, Any]]) -> tuple[str, ...]:
    """The tasks whose spread reaches ``claims.MARGIN``: the only ones a pooled claim may read, since
    pooling in tasks where every method ties dilutes a real difference until a margin-based claim
    flips to 'holds' by dilution alone."""
    return tuple(task for task, width in sorted(spreads(rows).items()) if width >= claims.MARGIN)


def quality_table(rows: list[dict[str, Any]], experts: dict[str, Any]) -> str:
    """Per task: the expert closed and open loop, the trained policy at d = 0 (naive, s = 1) and
    its ratio to the expert; a ratio under 0.9 is flagged, since every result is then read
    through a weak policy. The last column is the spread of the solve rate over every cell of
    the task (all methods, delays, horizons at the default beta): a headline task where it is
    under ``claims.MARGIN`` ranked no method, so its "does not hold" verdicts are ties, the
    instrument's bluntness there and not a finding about the methods. (The expert open loop is
    no such test: obstacle and catch lose nothing open loop yet separate the methods, because
    what they punish is a multimodal policy switching modes between chunks.)"""
    index = {(r["task"], r["method"], r["d"], r["s"], r["beta"]): r for r in rows}
    widths = spreads(rows)
    lines = [
        "| task | role | expert, closed loop | expert, open loop for a chunk (s = H) | policy at d = 0 | policy / expert "
        "| solve-rate spread over all cells |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for task in sorted({r["task"] for r in rows}):
        q = experts.get(task, {})
        policy = index.get((task, "naive", 0, 1, DEFAULT_BETA))
        closed, open_loop = q.get("closed_loop"), q.get("open_loop")
        rate = policy["solve_rate"] if policy else None
        ratio = rate / closed if rate is not None and closed else None
        flag = "" if ratio is None or ratio >= 0.9 else " (under 0.9: weak policy)"
        width = widths.get(task)
        blunt = width is not None and width < claims.MARGIN and not q.get("control")
        ranked = " (under the margin: ranks no method)" if blunt else ""
        lines.append(
            f"| {task} | {'control' if q.get('control') else 'headline'} | {_fmt(closed)} | {_fmt(open_loop)} | "
            f"{_fmt(rate)} | {_fmt(ratio)}{flag} | {_fmt(width)}{ranked} |"
        )
    return "\n".join(lines)


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def verdict_table(results: dict[str, list[claims.ClaimResult]]) -> str:
    """Markdown: one row per claim, one column per group of tasks (``claims.check_all``'s results,
    e.g. each level and the levels pooled)."""
    columns = list(results)
    lines = ["| claim | " + " | ".join(columns) + " |", "|" + " --- |" * (len(columns) + 1)]
    for i, first in enumerate(results[columns[0]]):
        lines.append(f"| {first.claim} | " + " | ".join(results[c][i].verdict for c in columns) + " |")
    return "\n".join(lines)


def claims_section(rows: list[dict[str, Any]], headline: tuple[str, ...], control: tuple[str, ...]) -> str:
    """The paper's claims per headline task and pooled over them (verdict table, then every
    paired difference behind it), and the control tasks' equality check."""
    out = claims.Outcomes(rows)
    tasks = [t for t in headline if any(k[0] == t for k in out.success)]
    if not tasks:
        return "No per-rollout outcomes in the CSV: claims not checked."
    groups = {t: (t,) for t in tasks} | ({"pooled": tuple(tasks)} if len(tasks) > 1 else {})
    results = {label: claims.check_all(out, group) for label, group in groups.items()}
    columns = list(results)
    lines = verdict_table(results).splitlines()
    details = []
    for c in columns:
        details.append(f"{c}:")
        for res in results[c]:
            parts = "; ".join(f"{p.label}: {p.estimate} {p.verdict}" for p in res.parts) or "-"
            details.append(f"  {res.claim[:3]} {res.verdict:>13}  {parts}")
    for t in control:
        if any(k[0] == t for k in out.success):
            res = claims.claim_control(out, [t])
            lines.append(f"| {res.claim} on {t} | " + " | ".join([res.verdict] + [""] * (len(columns) - 1)) + " |")
            details.append(f"{t} (control): {res.verdict}")
            details.append("  " + "; ".join(f"{p.label}: {p.estimate} {p.verdict}" for p in res.parts))
    return "\n".join(lines) + "\n\n```\n" + "\n".join(details) + "\n```"


CLAIMS_TEXT = (
    "Paired differences over the same rollouts (same initial states and noise for every method), "
    f"95% normal intervals; practical margin {claims.MARGIN} (see `rtc/bench/claims.py`): "
    "'ahead' holds when the interval is above 0, '>=' when it is above -margin, 'buys nothing' when "
    "it is below +margin; a claim over several delays holds when every part holds."
)


def write_all(csv_path: Path, out_dir: Path, cfg: Any, log: Any = print, times: StageTimes | None = None) -> Path:
    """The summary, figures and claims of a run's CSV; ``times``: this run's stages, tabled at the end."""
    rows = load(csv_path)
    headline = tuple(getattr(cfg, "tasks", ()))
    control = tuple(getattr(cfg, "control_tasks", ()))
    experts_path = out_dir / f"experts-{cfg.name}.json"
    experts = json.loads(experts_path.read_text()) if experts_path.exists() else {}
    head_rows = [r for r in rows if r["task"] in headline] if headline else rows
    pngs = figures(rows, out_dir, cfg.horizon_sweep_delay, headline)
    table, tasks = summary_table(head_rows), per_task_table(rows)
    quality = quality_table(rows, experts)
    claim_text = claims_section(rows, headline or tuple(sorted({r["task"] for r in rows})), control)
    command = getattr(cfg, "command", "") or f"rtc bench --preset {cfg.name}"
    control_note = f" Control tasks (not pooled): {', '.join(control)}." if control else ""
    stages = times.table() if times is not None and times.rows else ""
    md = out_dir / f"summary-{cfg.name}.md"
    md.write_text(
        f"# rtc bench: preset `{cfg.name}`\n\n"
        f"Reproduce: `{command}`. Headline tasks: {', '.join(headline)}.{control_note} "
        f"{cfg.rollouts} rollouts per cell; H = {cfg.horizon}, n = {cfg.num_flow_steps} flow steps, "
        "beta = 5 unless swept.\n\n"
        f"## Policies against their experts\n\n{quality}\n\n"
        f"## The paper's claims\n\n{CLAIMS_TEXT}\n\n{claim_text}\n\n"
        "## Solve rate, pooled over the headline tasks (s = max(d, 1); 95% Wilson interval)\n\n"
        f"{table}\n\nThroughput: successes per 1000 control periods, pauses included.\n\n"
        f"## Per task\n\n{tasks}\n\n"
        "## Figures\n\n"
        + "\n".join(f"![{p.stem}]({p.name})" for p in pngs)
        + "\n"
        + (f"\n## Where this run's time went\n\n{stages}\n" if stages else "")
    )
    log("\n" + quality)
    log("\n" + table)
    log("\n" + claim_text)
    if stages:
        log("\n" + stages)
    log(f"\nwrote {csv_path}, {md} and {len(pngs)} figures in {out_dir}")
    return md
