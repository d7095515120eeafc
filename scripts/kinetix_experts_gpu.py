"""The expert stage for all 12 Kinetix levels at a larger scale, sized for one GPU in under 10 minutes.

Run on a GPU box (``pip install -e '.[bench,kinetix]'`` with a CUDA jax; the levels folder given
with ``--levels-dir`` or ``$RTC_KINETIX_LEVELS``)::

    python scripts/kinetix_experts_gpu.py --levels-dir /path/to/worlds/l --out rtc-results

Per level: ``--seeds`` PPO-RPO seeds vmapped, ``--num-envs`` environments each, ``--steps`` env
steps per seed; the experts land in the same cache as ``rtc kinetix run`` (``--preset gpu-experts``
fingerprint), so a later run reuses them; with several cards the seeds are split over them. It stops starting new levels once ``--budget-s`` is spent
and prints, per level, the best training solve rate of each seed and the wall time, so the sizes can
be tuned to the card. Not run in CI; no GPU was available when it was written, so its default
sizes are an estimate (a few 10^5 env steps/s on one H100 for 4 x 1024 environments).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from rtc.kinetix import LEVELS, levels_dir
from rtc.kinetix.pipeline import PRESETS, KinetixPreset, experts_for
from rtc.kinetix.ppo import PPOConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels-dir", default=None)
    parser.add_argument("--out", default="rtc-results")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=10_000_000, help="env steps per seed and level")
    parser.add_argument("--budget-s", type=float, default=540.0, help="start no new level after this many seconds")
    parser.add_argument("--devices", type=int, default=0, help="split the seeds over this many GPUs (0: all)")
    args = parser.parse_args()
    ppo = PPOConfig(seeds=args.seeds, num_envs=args.num_envs, rollout_steps=128, total_steps=args.steps)
    preset = KinetixPreset("gpu-experts", LEVELS, ppo, PRESETS["paper"].bench)
    folder = levels_dir(args.levels_dir)
    print(f"{jax.devices()}; {args.seeds} seeds x {args.num_envs} envs x {args.steps:,} steps per level")
    t_start, rows = time.perf_counter(), []
    for level in LEVELS:
        if time.perf_counter() - t_start > args.budget_s:
            rows.append((level, None, 0.0))
            continue
        t0 = time.perf_counter()
        _, _, meta = experts_for(level, preset, folder, Path(args.out), progress=True, devices=args.devices)
        rows.append((level, meta["best_solve_rate"], time.perf_counter() - t0))
    print(f"\n{'level':<20} {'best solve rate per seed':<36} {'wall s':>8} {'env steps/s':>12}")
    for level, rates, wall in rows:
        if rates is None:
            print(f"{level:<20} {'(not started: budget spent)':<36}")
            continue
        rate = args.seeds * args.steps / wall if wall else float("nan")
        print(f"{level:<20} {np.round(rates, 2).tolist()!s:<36} {wall:>8.0f} {rate:>12,.0f}")
    print(f"total {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
