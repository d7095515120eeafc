"""The paper's claims, checked on every run from paired per-rollout outcomes.

Every cell of a sweep runs its rollouts on the same keys (same initial states, same action noise,
same policy noise draws), so rollout ``i`` of one method and rollout ``i`` of another are a pair:
the difference of two methods is estimated from the per-rollout differences, whose spread is far
smaller than that of two independent solve rates. Intervals are normal 95% intervals of the mean
paired difference; over several tasks the mean is the average of the task means (each task
weighs the same) with the standard errors combined accordingly; "averaged over d" takes each
rollout's mean difference over those delays (the same rollout index is paired across delays too).

A claim is checked with a practical margin ``MARGIN`` (solve-rate points) and reads:

- ``ahead`` (A > B): holds if the interval is above 0; does not hold if it is below ``+MARGIN``
  (no advantage worth the name is possible); inconclusive otherwise;
- ``not_worse`` (A >= B): holds if the interval is above ``-MARGIN``; does not hold if it is below
  0; inconclusive otherwise;
- ``no_gain`` (A buys nothing over B): holds if the interval is below ``+MARGIN``; does not hold if
  it is above 0; inconclusive otherwise;
- ``positive`` (a sign, e.g. a slope or an acceleration difference): holds if the interval is above
  0, does not hold if it is below 0;
- ``equal``: holds if the interval lies inside ``(-MARGIN, +MARGIN)`` (a difference too small to
  matter); otherwise does not hold if it excludes 0, and is inconclusive if it does not.

A claim made of several parts (one per delay, say) holds if every part holds, does not hold if
any part does not hold, and is inconclusive otherwise; a claim whose methods were not run is
"not run".
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from rtc.methods import GUIDANCE_LIMIT
from rtc.timeline import headline_horizon

MARGIN = 0.05
Z95 = 1.959963984540054
HOLDS, FAILS, UNSURE, NOT_RUN = "holds", "does not hold", "inconclusive", "not run"


def outcomes_to_hex(success: np.ndarray) -> str:
    """``[rollouts]`` bools -> a compact hex string (8 rollouts a byte), for one CSV column."""
    return np.packbits(np.asarray(success, bool)).tobytes().hex()


def outcomes_from_hex(text: str, rollouts: int) -> np.ndarray:
    """The inverse of ``outcomes_to_hex``: ``[rollouts]`` float 0/1."""
    bits = np.unpackbits(np.frombuffer(bytes.fromhex(text), np.uint8))[:rollouts]
    if len(bits) != rollouts:
        raise ValueError(f"outcomes hold {len(bits)} rollouts, expected {rollouts}")
    return bits.astype(np.float64)


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A mean difference with its 95% interval."""

    mean: float
    low: float
    high: float

    @staticmethod
    def of(means: Sequence[float], ses: Sequence[float]) -> Estimate:
        """Average of per-task estimates (each task weighs the same)."""
        mean = float(np.mean(means))
        se = math.sqrt(sum(s**2 for s in ses)) / len(ses)
        return Estimate(mean, mean - Z95 * se, mean + Z95 * se)

    def __str__(self) -> str:
        return f"{self.mean:+.3f} [{self.low:+.3f}, {self.high:+.3f}]"


def paired(diffs: Sequence[np.ndarray]) -> Estimate:
    """Per-task arrays of per-rollout differences -> the pooled estimate."""
    means = [float(np.mean(x)) for x in diffs]
    ses = [float(np.std(x, ddof=1) / math.sqrt(len(x))) if len(x) > 1 else math.inf for x in diffs]
    return Estimate.of(means, ses)


def verdict(kind: str, e: Estimate, margin: float = MARGIN) -> str:
    if kind == "ahead":
        return HOLDS if e.low > 0 else FAILS if e.high < margin else UNSURE
    if kind == "not_worse":
        return HOLDS if e.low > -margin else FAILS if e.high < 0 else UNSURE
    if kind == "no_gain":
        return HOLDS if e.high < margin else FAILS if e.low > 0 else UNSURE
    if kind == "positive":  # a sign, not a size: no margin
        return HOLDS if e.low > 0 else FAILS if e.high < 0 else UNSURE
    if kind == "equal":
        return HOLDS if -margin < e.low and e.high < margin else FAILS if e.low > 0 or e.high < 0 else UNSURE
    raise ValueError(f"kind must be ahead, not_worse, no_gain, positive or equal, got {kind!r}")


def combine(verdicts: Sequence[str]) -> str:
    if not verdicts:
        return NOT_RUN
    if FAILS in verdicts:
        return FAILS
    return HOLDS if all(v == HOLDS for v in verdicts) else UNSURE


@dataclasses.dataclass(frozen=True)
class Part:
    label: str  # e.g. "d=1"
    estimate: Estimate
    verdict: str


@dataclasses.dataclass(frozen=True)
class ClaimResult:
    claim: str
    verdict: str
    parts: tuple[Part, ...]


class Outcomes:
    """Per-rollout results of a results CSV's rows, indexed by (task, method, d, s, beta)."""

    def __init__(self, rows: list[dict[str, Any]]) -> None:
        self.success: dict[tuple[Any, ...], np.ndarray] = {}
        self.acc: dict[tuple[Any, ...], tuple[float, float, int]] = {}  # acc_max mean, sd, rollouts
        for r in rows:
            if not r.get("outcomes"):
                continue
            key = (r["task"], r["method"], r["d"], r["s"], r["beta"])
            self.success[key] = outcomes_from_hex(r["outcomes"], r["rollouts"])
            self.acc[key] = (r["acc_max"], float(r.get("acc_max_sd") or "nan"), r["rollouts"])

    def main(self, task: str, method: str, d: int, beta: float = GUIDANCE_LIMIT) -> np.ndarray | None:
        """The Figure-5 cell: s = max(1, d)."""
        return self.success.get((task, method, d, headline_horizon(d), beta))

    def delays(self, task: str, method: str) -> list[int]:
        return sorted(
            {k[2] for k in self.success if k[0] == task and k[1] == method and k[3] == headline_horizon(k[2])}
        )


def _diff_over(
    out: Outcomes, tasks: Sequence[str], a: str, b: str, delays: Sequence[int], beta_a: float = GUIDANCE_LIMIT
):
    """Per task, each rollout's mean over ``delays`` of ``a - b`` (None when a cell is missing)."""
    per_task = []
    for task in tasks:
        rows = [(out.main(task, a, d, beta_a), out.main(task, b, d)) for d in delays]
        if not delays or any(x is None or y is None or len(x) != len(y) for x, y in rows):
            return None
        per_task.append(np.mean([x - y for x, y in rows], axis=0))
    return per_task


def _compare(out, tasks, a, b, kind, delays, label, beta_a=GUIDANCE_LIMIT) -> Part | None:
    diffs = _diff_over(out, tasks, a, b, delays, beta_a)
    if diffs is None:
        return None
    e = paired(diffs)
    return Part(label, e, verdict(kind, e))


def _common_delays(out: Outcomes, tasks: Sequence[str], *methods: str) -> list[int]:
    sets = [set(out.delays(t, m)) for t in tasks for m in methods]
    return sorted(set.intersection(*sets)) if sets else []


def _result(claim: str, parts: Sequence[Part | None]) -> ClaimResult:
    if any(p is None for p in parts) or not parts:
        return ClaimResult(claim, NOT_RUN, ())
    return ClaimResult(claim, combine([p.verdict for p in parts]), tuple(parts))  # type: ignore[misc]


def _label(delays: Sequence[int]) -> str:
    if not delays:
        return "no delays"
    return "d=" + (str(delays[0]) if len(delays) == 1 else f"{delays[0]}..{delays[-1]}")


def claim_a(out: Outcomes, tasks: Sequence[str]) -> ClaimResult:
    delays = _common_delays(out, tasks, "rtc", "naive")
    parts = [_compare(out, tasks, "rtc", "naive", "ahead" if d >= 1 else "not_worse", [d], f"d={d}") for d in delays]
    return _result("(a) RTC >= naive at every d, ahead at d >= 1", parts)


def claim_b(out: Outcomes, tasks: Sequence[str]) -> ClaimResult:
    """Least-squares slope over d of each rollout's RTC - naive difference, per unit of d."""
    delays = _common_delays(out, tasks, "rtc", "naive")
    claim = "(b) RTC's advantage over naive grows with d (slope per step of delay)"
    if len(delays) < 2:
        return ClaimResult(claim, NOT_RUN, ())
    x = np.asarray(delays, np.float64) - np.mean(delays)
    slopes = []
    for task in tasks:
        diffs = np.stack([out.main(task, "rtc", d) - out.main(task, "naive", d) for d in delays])  # [D, N]
        slopes.append((x @ diffs) / (x @ x))
    e = paired(slopes)
    part = Part(_label(delays), e, verdict("positive", e))
    return ClaimResult(claim, part.verdict, (part,))


def claim_c(out: Outcomes, tasks: Sequence[str]) -> ClaimResult:
    others = [m for m in ("naive", "rtc", "hard", "bid") if _common_delays(out, tasks, m)]
    delays = _common_delays(out, tasks, "te_sparse", *others)
    if not delays:
        return ClaimResult("(c) TE is the worst asynchronous method (averaged over d)", NOT_RUN, ())
    parts = [
        _compare(out, tasks, m, "te_sparse", "ahead", delays, f"{m} - te_sparse, {_label(delays)}") for m in others
    ]
    return _result("(c) TE is the worst asynchronous method (averaged over d)", parts or [None])


def _upper(delays: Sequence[int]) -> list[int]:
    return [d for d in delays if d > max(delays) / 2]


def _small(delays: Sequence[int]) -> list[int]:
    return [d for d in delays if 1 <= d <= max(delays) / 2]


def claim_d(out: Outcomes, tasks: Sequence[str]) -> ClaimResult:
    delays = _upper(_common_delays(out, tasks, "rtc", "bid") or [0])
    parts = [_compare(out, tasks, "rtc", "bid", "not_worse", [d], f"d={d}") for d in delays]
    return _result("(d) RTC >= BID at the larger delays", parts or [None])


def claim_e(out: Outcomes, tasks: Sequence[str]) -> ClaimResult:
    delays = _small(_common_delays(out, tasks, "rtc", "hard") or [0])
    parts = [_compare(out, tasks, "rtc", "hard", "not_worse", [d], f"d={d}") for d in delays]
    return _result("(e) soft mask >= hard mask at small d", parts or [None])


def _averaged_over_delays(out: Outcomes, tasks: Sequence[str], a: str, b: str, kind: str, claim: str) -> ClaimResult:
    """One part: ``a - b`` averaged over every delay >= 1 both were run at."""
    delays = [d for d in _common_delays(out, tasks, a, b) if d >= 1]
    part = _compare(out, tasks, a, b, kind, delays, _label(delays)) if delays else None
    return _result(claim, [part])


def claim_f(out: Outcomes, tasks: Sequence[str]) -> ClaimResult:
    return _averaged_over_delays(
        out, tasks, "rtc", "linear", "not_worse", "(f) exponential schedule >= linear (averaged over d >= 1)"
    )


def claim_g(out: Outcomes, tasks: Sequence[str]) -> ClaimResult:
    """Solve rate at each beta > 5 vs beta = 5 (no gain), and its max acceleration (higher: an
    unpaired interval from the per-cell mean and standard deviation), both averaged over d."""
    betas = sorted({k[4] for k in out.success if k[0] in tasks and k[1] == "rtc" and k[4] > GUIDANCE_LIMIT})
    delays = _common_delays(out, tasks, "rtc")
    parts: list[Part | None] = []
    for beta in betas:
        have = [d for d in delays if all(out.main(t, "rtc", d, beta) is not None for t in tasks)]
        if not have:
            continue
        parts.append(_compare(out, tasks, "rtc", "rtc", "no_gain", have, f"solve, beta={beta:g} - 5", beta_a=beta))
        means, ses = [], []
        for t in tasks:
            cells = [
                (
                    out.acc[(t, "rtc", d, headline_horizon(d), beta)],
                    out.acc[(t, "rtc", d, headline_horizon(d), GUIDANCE_LIMIT)],
                )
                for d in have
            ]
            means.append(float(np.mean([a[0] - b[0] for a, b in cells])))
            ses.append(math.sqrt(sum(a[1] ** 2 / a[2] + b[1] ** 2 / b[2] for a, b in cells)) / len(cells))
        e = Estimate.of(means, ses)
        parts.append(Part(f"max acc, beta={beta:g} - 5", e, verdict("positive", e)))
    return _result("(g) beta above 5 buys nothing and raises max acceleration", parts or [None])


def claim_h(out: Outcomes, tasks: Sequence[str]) -> ClaimResult:
    return _averaged_over_delays(
        out, tasks, "rtc", "inpaint", "ahead", "(h) Diffuser-style inpainting < RTC (averaged over d >= 1)"
    )


def claim_control(out: Outcomes, tasks: Sequence[str]) -> ClaimResult:
    delays = _common_delays(out, tasks, "rtc", "naive")
    parts = [_compare(out, tasks, "rtc", "naive", "equal", [d], f"d={d}") for d in delays]
    return _result("(control) RTC = naive where consistency does not matter", parts or [None])


CLAIMS: tuple[Callable[[Outcomes, Sequence[str]], ClaimResult], ...] = (
    claim_a,
    claim_b,
    claim_c,
    claim_d,
    claim_e,
    claim_f,
    claim_g,
    claim_h,
)


def check_all(out: Outcomes, tasks: Sequence[str]) -> list[ClaimResult]:
    return [claim(out, tasks) for claim in CLAIMS]
