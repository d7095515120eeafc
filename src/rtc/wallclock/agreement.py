"""Does the simulated clock (the benchmark's protocol) predict the wall clock? The same policy swept
on the simulated clock at the delay each wall-clock cell produced, Wilson intervals side by side."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np

from rtc.wallclock.config import WallClockConfig
from rtc.wallclock.loop import Episode
from rtc.wallclock.report import summary
from rtc.wallclock.setup import Models, load_models

SIM_ROLLOUTS = 512


def agreement(
    cfg: WallClockConfig, episodes: list[Episode], out_dir: Path, models: Models | None = None
) -> list[dict[str, Any]]:
    """Simulated-clock solve rate (and Wilson interval) at the median delay the wall clock produced.

    Rows whose wall-clock delay exceeds ``H/2`` get ``sim = None`` (the simulated protocol needs
    ``d <= s <= H - d``; clamping d would compare different experiments). ``synchronous`` is left
    out: on the simulated clock the world waits for each chunk, on the wall clock it runs on while
    the robot holds its last action, so the two are different experiments."""
    from rtc.bench.engine import make_rollout_fn
    from rtc.bench.stats import wilson_interval
    from rtc.methods import GUIDANCE_LIMIT, get_method
    from rtc.models import as_velocity_fn
    from rtc.models.correction import as_correction_fn

    models = models if models is not None else load_models(cfg, out_dir, lambda *_: None)
    task, h = models.task, models.horizon
    head_apply, head_params = as_correction_fn(models.correction) if models.correction is not None else (None, None)
    rows, fns = [], {}
    for r in summary(episodes):
        if r["method"] == "synchronous":
            continue
        d = round(r["median_d"])
        wall_ci = wilson_interval(round(r["success"] * r["episodes"]), r["episodes"])
        row = {"method": r["method"], "latency_ms": r["latency_ms"], "d": d, "wall": r["success"], "wall_ci": wall_ci}
        if d > h // 2:  # the simulated protocol needs d <= s <= H - d
            rows.append(row | {"s": None, "sim": None, "sim_ci": None, "overlap": None})
            continue
        s = min(max(d, cfg.min_execution_horizon, 1), h - d)
        apply, params = as_velocity_fn(models.model_for(r["method"]))
        corrected = get_method(r["method"]).corrected
        if r["method"] not in fns:
            fns[r["method"]] = make_rollout_fn(
                task, apply, r["method"], h, task.action_dim, SIM_ROLLOUTS, correction=head_apply if corrected else None
            )
        key = jax.random.key(cfg.seed + 1)
        n_steps = models.bench_cfg.num_flow_steps
        stats = fns[r["method"]](params, params, key, d, s, GUIDANCE_LIMIT, n_steps, head_params if corrected else None)
        success = np.asarray(stats.success)
        k, n = int(np.sum(success)), len(success)
        lo, hi = wilson_interval(k, n)
        overlap = wall_ci[0] <= hi and lo <= wall_ci[1]
        rows.append(row | {"s": s, "sim": k / n, "sim_ci": (lo, hi), "overlap": overlap})
    return rows


def format_agreement(rows: list[dict[str, Any]]) -> str:
    lines = [
        f"{'method':<12} {'+ms':>5} {'d':>3} {'s':>3} {'wall clock':>22} {'simulated clock':>22}  intervals overlap"
    ]
    for r in rows:
        w, sm = r["wall_ci"], r["sim_ci"]
        s = "-" if r["s"] is None else str(r["s"])
        head = (
            f"{r['method']:<12} {r['latency_ms']:>5.0f} {r['d']:>3} {s:>3} {r['wall']:>6.2f} [{w[0]:.2f}, {w[1]:.2f}]"
        )
        if sm is None:
            lines.append(f"{head}     not comparable: d > H/2")
            continue
        verdict = "yes" if r["overlap"] else "NO"
        lines.append(f"{head}     {r['sim']:>6.2f} [{sm[0]:.2f}, {sm[1]:.2f}]  {verdict}")
    return "\n".join(lines)
