"""The peer's three findings on long chunks, checked on this harness's rows.

The one public head-to-head of the asynchronous methods (arXiv 2605.08168, on Kinetix and
LIBERO) reports, at chunk lengths H = 16 and 30 with delays up to H / 2:

1. A2C2 stays above a 0.9 solve rate up to the largest delay. Checked per delay of the longest
   chunk's rows: a2c2's solve rate pooled over the tasks, a 95% interval; holds when every
   delay's interval is above 0.9, does not hold when one is below it.
2. Inference-time RTC falls towards naive at long chunks. RTC minus naive at s = max(1, d), per
   rollout averaged over the delays d >= 1 (the rollouts share initial states and noise across
   cells, so the average is paired), at H = 8 and at the longest H on the tasks both have; their
   difference is across two policies, so unpaired (standard errors added in quadrature). Holds
   when the lead at the longest H is below H = 8's (the interval of the shrink above 0), does not
   hold when above. The evidence adds both leads over the delays both lengths ran: the long
   chunks' larger delays alone can make the average shrink.
3. Training-time RTC is the most robust over the delays it was trained for. Per method at the
   longest H, the drop from d = 0 to the largest d at s = max(1, d), per rollout (paired across
   d); holds when training-time RTC's drop is below every other asynchronous method's (each
   paired difference above 0), does not hold when one method's drop is below it. Synchronous
   inference is left out: it pauses instead of executing stale actions, so its solve rate does
   not fall with the delay by construction.

A caveat read from the same rows (``tied_delays``): where a task's episodes end soon after its
first chunks (at a long chunk's largest delays), the actions that decide an episode can all come
from chunks planned on the first observations, and naive and RTC then execute the same episodes;
those delays say nothing about either method, and the findings that average over delays include
them.

Pure: rows in (as ``rtc.bench.report.load`` parses them), verdicts out.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from rtc.bench import claims
from rtc.bench.stats import wilson_interval
from rtc.methods import GUIDANCE_LIMIT
from rtc.timeline import headline_horizon

A2C2_FLOOR = 0.9  # the peer's: A2C2 "stays above 90%"


@dataclasses.dataclass(frozen=True)
class Finding:
    finding: str
    verdict: str
    evidence: str  # the numbers behind the verdict, one line


def _outcome(out: claims.Outcomes, task: str, method: str, d: int) -> np.ndarray | None:
    return out.success.get((task, method, d, headline_horizon(d), GUIDANCE_LIMIT))


def _tasks_with(out: claims.Outcomes, method: str, delays: Sequence[int]) -> list[str]:
    tasks = sorted({k[0] for k in out.success})
    return [t for t in tasks if all(_outcome(out, t, method, d) is not None for d in delays)]


def _delays(rows: list[dict[str, Any]]) -> list[int]:
    return sorted({int(r["d"]) for r in rows})


def a2c2_floor(rows: list[dict[str, Any]], horizon: int) -> Finding:
    """Finding 1 on one H's rows."""
    out, delays = claims.Outcomes(rows), _delays(rows)
    tasks = _tasks_with(out, "a2c2", delays)
    claim = f"A2C2 stays above {A2C2_FLOOR:g} solved up to d = H / 2"
    if not tasks:
        return Finding(claim, claims.NOT_RUN, f"no a2c2 rows at H = {horizon}")
    verdicts, parts = [], []
    for d in delays:
        x = np.concatenate([_outcome(out, t, "a2c2", d) for t in tasks])
        low, high = wilson_interval(int(x.sum()), len(x))
        verdicts.append(claims.HOLDS if low > A2C2_FLOOR else claims.FAILS if high < A2C2_FLOOR else claims.UNSURE)
        parts.append(f"d={d}: {x.mean():.3f} [{low:.3f}, {high:.3f}]")
    return Finding(claim, claims.combine(verdicts), f"H = {horizon} ({', '.join(tasks)}): " + "; ".join(parts))


def _lead_tasks(rows: list[dict[str, Any]]) -> set[str]:
    out = claims.Outcomes(rows)
    delays = [d for d in _delays(rows) if d >= 1]
    return set(_tasks_with(out, "rtc", delays)) & set(_tasks_with(out, "naive", delays)) if delays else set()


def _lead(
    rows: list[dict[str, Any]], tasks: list[str], delays: Sequence[int] | None = None
) -> tuple[claims.Estimate, list[str]] | None:
    """RTC - naive per rollout averaged over ``delays`` (default: every d >= 1), pooled over ``tasks``."""
    out = claims.Outcomes(rows)
    delays = [d for d in _delays(rows) if d >= 1] if delays is None else list(delays)
    if not tasks or not delays:
        return None
    diffs = [
        np.mean([_outcome(out, t, "rtc", d) - _outcome(out, t, "naive", d) for d in delays], axis=0) for t in tasks
    ]
    return claims.paired(diffs), tasks


def rtc_lead_shrinks(short: list[dict[str, Any]], long: list[dict[str, Any]], horizons: tuple[int, int]) -> Finding:
    """Finding 2: ``short`` the H = 8 rows, ``long`` the longest H's."""
    claim = "Inference-time RTC's lead over naive shrinks at long chunks"
    tasks = sorted(_lead_tasks(short) & _lead_tasks(long))  # the same tasks at both lengths
    a, b = _lead(short, tasks), _lead(long, tasks)
    if a is None or b is None:
        return Finding(claim, claims.NOT_RUN, "rtc and naive rows at both chunk lengths are needed")
    (lead_short, tasks_short), (lead_long, tasks_long) = a, b
    half = math.hypot(lead_short.high - lead_short.mean, lead_long.high - lead_long.mean)  # Z95 x the joint se
    gap = lead_short.mean - lead_long.mean
    shrink = claims.Estimate(gap, gap - half, gap + half)
    h_short, h_long = horizons
    evidence = (
        f"RTC - naive over d >= 1: H = {h_short} {lead_short} ({', '.join(tasks_short)}), H = {h_long} {lead_long} "
        f"({', '.join(tasks_long)}); shrink {shrink}"
    )
    # the long chunks' delays reach H / 2: at the delays both lengths ran, the lead compares like for like
    common = sorted(set(_delays(short)) & set(_delays(long)) - {0})
    if common and (a := _lead(short, tasks, common)) and (b := _lead(long, tasks, common)):
        evidence += (
            f"; at the delays both ran (d = {', '.join(map(str, common))}): H = {h_short} {a[0]}, H = {h_long} {b[0]}"
        )
    return Finding(claim, claims.verdict("positive", shrink), evidence)


def training_time_most_robust(rows: list[dict[str, Any]], horizon: int) -> Finding:
    """Finding 3 on one H's rows."""
    claim = "Training-time RTC is the most robust over its trained delays"
    out, delays = claims.Outcomes(rows), _delays(rows)
    first, last = delays[0], delays[-1]
    methods = sorted({k[1] for k in out.success} - {"training_time", "synchronous"})
    tasks = _tasks_with(out, "training_time", [first, last])
    if not tasks or not methods:
        return Finding(claim, claims.NOT_RUN, f"no training_time rows at H = {horizon}")

    def drop(method: str, task: str) -> np.ndarray:
        return _outcome(out, task, method, first) - _outcome(out, task, method, last)

    verdicts, parts = [], []
    for m in methods:
        if not all(_outcome(out, t, m, d) is not None for t in tasks for d in (first, last)):
            continue
        e = claims.paired([drop(m, t) - drop("training_time", t) for t in tasks])
        verdicts.append(claims.verdict("positive", e))
        parts.append(f"{m} {e}")
    own = claims.paired([drop("training_time", t) for t in tasks])
    evidence = (
        f"H = {horizon} ({', '.join(tasks)}), solve-rate drop from d = {first} to d = {last}: training_time's {own}; "
        "each other method's drop minus it (below 0: more robust): " + ", ".join(parts)
    )
    return Finding(claim, claims.combine(verdicts), evidence)


def tied_delays(rows: list[dict[str, Any]], a: str = "rtc", b: str = "naive") -> dict[str, list[int]]:
    """Per task, the delays (s = max(1, d)) at which ``a`` and ``b`` had the same outcome in every
    rollout: with shared initial states and noise, the sign that no action either method chose
    differently reached an outcome (e.g. the episode ended before a chunk planned after the first
    observations executed). Tasks without such a delay are left out."""
    out = claims.Outcomes(rows)
    ties: dict[str, list[int]] = {}
    for task in sorted({k[0] for k in out.success}):
        for d in _delays(rows):
            x, y = _outcome(out, task, a, d), _outcome(out, task, b, d)
            if x is not None and y is not None and np.array_equal(x, y):
                ties.setdefault(task, []).append(d)
    return ties
