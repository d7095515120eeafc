"""Compare PPO learning curves (``learning_curve.csv`` of ``rtc kinetix train-expert``) on one plot.

A ``PPOConfig`` switch earns its place on a learning curve: run the same level with and without it
(the cache keys each config apart), then

    python scripts/ppo_curves.py --out curves.png \\
        plain=OUT/kinetix-experts/catapult-70d5e31e1f squash=OUT/kinetix-experts/catapult-96b7e0a3ad

prints, per run, the training solve rate (averaged over the run's ``eval_window``; or with
``--metric mean_return`` the episode return) in blocks of ``--block`` updates, over the updates
every run has reached, and draws all curves against
environment steps. Folders of unfinished runs work too: ``rtc kinetix survey`` writes their CSV
from the checkpoint.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def read_curve(path: Path) -> dict[str, np.ndarray]:
    """``learning_curve.csv`` (or the folder holding it) as arrays; seeds averaged."""
    csv_path = path / "learning_curve.csv" if path.is_dir() else path
    if csv_path.suffix != ".csv" or not csv_path.exists():
        raise FileNotFoundError(
            f"no learning curve at {csv_path}: give a PPO cache folder or its learning_curve.csv "
            "(`rtc kinetix survey` writes it for an unfinished run)"
        )
    rows = list(csv.DictReader(csv_path.open()))
    updates = sorted({int(r["update"]) for r in rows})
    by_update: dict[int, list[dict[str, str]]] = {u: [] for u in updates}
    for r in rows:
        by_update[int(r["update"])].append(r)

    def mean(u: int, key: str) -> float:
        vals = [float(r[key]) for r in by_update[u] if r[key] not in ("", "nan")]
        return float(np.mean(vals)) if vals else np.nan

    return {
        "update": np.asarray(updates),
        "env_steps": np.asarray([float(by_update[u][0]["env_steps"]) for u in updates]),
        "solve_rate": np.asarray([mean(u, "solve_rate") for u in updates]),
        "mean_return": np.asarray([mean(u, "mean_return") for u in updates]),
    }


def block_table(curves: dict[str, dict[str, np.ndarray]], block: int, metric: str = "solve_rate") -> str:
    """Markdown: the mean of ``metric`` (``solve_rate`` or ``mean_return``) per block of ``block``
    updates, up to the shortest run."""
    common = min(len(c["update"]) for c in curves.values())
    edges = list(range(0, common, block))
    head = "| run | updates | best | " + " | ".join(f"{e}-{min(e + block, common) - 1}" for e in edges) + " |"
    lines = [head, "| --- " * (len(edges) + 3) + "|"]
    for name, c in curves.items():
        values = c[metric]
        cells = [f"{np.nanmean(values[e : min(e + block, common)]):.3f}" for e in edges]
        lines.append(f"| {name} | {len(values)} | {np.nanmax(values):.3f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(curves: dict[str, dict[str, np.ndarray]], out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_rate, ax_ret) = plt.subplots(1, 2, figsize=(10, 3.6))
    for name, c in curves.items():
        steps = c["env_steps"] / 1e6
        ax_rate.plot(steps, c["solve_rate"], label=name, lw=1.2)
        ax_ret.plot(steps, c["mean_return"], label=name, lw=1.0)
    ax_rate.set(xlabel="environment steps (M)", ylabel="training solve rate", ylim=(-0.02, 1.02))
    ax_ret.set(xlabel="environment steps (M)", ylabel="episode return")
    ax_rate.legend()
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="label=folder (or label=learning_curve.csv)")
    parser.add_argument("--out", type=Path, default=Path("ppo_curves.png"))
    parser.add_argument("--block", type=int, default=50, help="updates per column of the table")
    parser.add_argument(
        "--metric", choices=("solve_rate", "mean_return"), default="solve_rate", help="what the table shows"
    )
    parser.add_argument("--title", default="PPO learning curves")
    args = parser.parse_args()
    if args.block < 1:
        parser.error(f"--block must be >= 1, got {args.block}")
    curves = {}
    for run in args.runs:
        label, sep, path = run.partition("=")
        if not sep:
            parser.error(f"each run is label=folder, got {run!r}")
        curves[label] = read_curve(Path(path))
    print(block_table(curves, args.block, args.metric))
    plot(curves, args.out, args.title)
    print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
