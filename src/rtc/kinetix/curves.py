"""PPO learning curves: training solve rate and episode return vs environment steps, per seed.

Written next to the experts (``learning_curve.csv`` and ``.png``) so a level that fails shows how:
flat at zero (never found the goal), rising but cut off (needs more steps), or collapsing.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from rtc.kinetix.ppo import ExpertResult, PPOConfig

COLUMNS = ("update", "env_steps", "seed", "solve_rate", "mean_return")


def curve_rows(result: ExpertResult, cfg: PPOConfig) -> list[dict[str, float]]:
    """One row per update and seed; NaN where no episode ended in the window (rate) or update (return)."""
    per_update = cfg.num_envs * cfg.rollout_steps
    return [
        {
            "update": u + 1,
            "env_steps": (u + 1) * per_update,
            "seed": seed,
            "solve_rate": float(result.history[u, seed]),
            "mean_return": float(result.returns[u, seed]),
        }
        for u in range(len(result.history))
        for seed in range(result.history.shape[1])
    ]


def write_learning_curve(result: ExpertResult, cfg: PPOConfig, folder: Path, title: str) -> tuple[Path, Path]:
    """``(csv, png)`` in ``folder``."""
    from rtc.utils.plotting import pyplot, save

    csv_path, png_path = folder / "learning_curve.csv", folder / "learning_curve.png"
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(curve_rows(result, cfg))
    steps = np.arange(1, len(result.history) + 1) * cfg.num_envs * cfg.rollout_steps
    fig, (ax_rate, ax_ret) = pyplot().subplots(1, 2, figsize=(9, 3.2))
    for seed in range(result.history.shape[1]):
        ax_rate.plot(steps, result.history[:, seed], lw=1, label=f"seed {seed}")
        ax_ret.plot(steps, result.returns[:, seed], lw=1, label=f"seed {seed}")
    ax_rate.axhline(cfg.stop_solve_rate, color="grey", lw=0.6, ls="--")
    ax_rate.set(
        xlabel="env steps per seed", ylabel=f"training solve rate ({cfg.eval_window}-update window)", ylim=(-0.02, 1.02)
    )
    ax_ret.set(xlabel="env steps per seed", ylabel="episode return (shaped, unscaled)")
    fig.suptitle(title, fontsize=9)
    save(fig, png_path, legend_ax=ax_rate if result.history.shape[1] > 1 else None)
    return csv_path, png_path
