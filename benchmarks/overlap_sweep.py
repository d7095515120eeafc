"""Why the soft mask loses to the hard one on a Kinetix level: the guided overlap's length
decoupled from the execution horizon (issue 45, item 3).

Run: ``.venv/bin/python benchmarks/overlap_sweep.py --out DIR --levels-dir L [--level mjc_swimmer]
[--delay D] [--json docs/results/kinetix-cpu-paper-data/mjc_swimmer-transitions1m/overlap-sweep.json]`` where ``DIR`` holds the level's
trained policy (the ``--out`` of its ``rtc kinetix run``: the cache is found by the same
fingerprint, so ``--transitions``, ``--train-steps`` and ``--batch-size`` must be the run's).

At delay d (default 1) and s = max(d, 1) (one action executed per chunk at d <= 1, as the
headline cells at small d), RTC's exponential mask is computed as if the execution horizon were
``H - d - k``: its soft region covers the k actions after the frozen prefix and nothing after them
(the official code's ``get_prefix_weights(start=d, end=d + k, total=H)``), while s actions still
execute per chunk. k = 0 is the hard mask (at d = 0: no guidance at all, naive sampling), k =
H - d - s the paper's RTC; beta is swept at the paper's overlap. Every configuration runs the same episodes (the sweep's seed: paired with each
other and with the level's committed cells), so a loss that grows with k is the pull towards the
older plan, not executing fewer actions.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from rtc.bench.claims import paired
from rtc.bench.engine import make_rollout_fn
from rtc.bench.stats import wilson_interval
from rtc.dev.kinetix_run import add_run_arguments, load_run, run_settings
from rtc.dev.timing import add_json_argument, write_json
from rtc.methods import GUIDANCE_LIMIT
from rtc.models import as_velocity_fn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(parser, level="mjc_swimmer")
    parser.add_argument("--delay", type=int, default=1, help="d; the execution horizon is max(d, 1)")
    parser.add_argument("--overlaps", type=int, nargs="+", default=None, help="k values (default: 0..H-d-1)")
    parser.add_argument("--betas", type=float, nargs="+", default=[1.0, 2.0], help="swept at the paper's overlap")
    add_json_argument(parser)
    args = parser.parse_args()
    task, bench, models = load_run(args, {"rtc"})
    apply, params = as_velocity_fn(models.strong, models.cfg.train.noise_schedule())
    weak = as_velocity_fn(models.weak, models.cfg.train.noise_schedule())[1]
    h = bench.horizon
    d, s = args.delay, max(args.delay, 1)
    if not 0 <= d <= h // 2:
        raise SystemExit(f"--delay must satisfy 0 <= d <= H / 2 = {h // 2} (so that max(d, 1) <= s <= H - d), got {d}")
    full = h - d - s  # the paper's soft region
    overlaps = args.overlaps if args.overlaps is not None else list(range(full + 1))
    configs = [(k, GUIDANCE_LIMIT) for k in overlaps] + [(full, b) for b in args.betas if b != GUIDANCE_LIMIT]
    fn = make_rollout_fn(task, apply, "rtc", h, task.action_dim, args.rollouts, bench.bid_samples)
    successes = {}
    for k, beta in configs:
        t0 = time.perf_counter()
        mask_horizon = h - d - k  # prefix_weights' s: the soft region is [d, H - mask_horizon)
        stats = fn(params, weak, jax.random.key(bench.seed), d, s, beta, bench.num_flow_steps, None, mask_horizon)
        successes[(k, beta)] = np.asarray(jax.block_until_ready(stats).success, dtype=np.float64)
        print(
            f"k={k} beta={beta:g}: solved {successes[(k, beta)].mean():.3f} ({time.perf_counter() - t0:.0f}s)",
            flush=True,
        )
    hard, rtc = successes[(0, GUIDANCE_LIMIT)], successes[(full, GUIDANCE_LIMIT)]
    rows = []
    for (k, beta), won in successes.items():
        low, high = wilson_interval(int(won.sum()), len(won))
        minus_hard, minus_rtc = paired([won - hard]), paired([won - rtc])
        rows.append(
            {
                "overlap": k,
                "beta": beta,
                "solve_rate": float(won.mean()),
                "ci_low": low,
                "ci_high": high,
                "minus_hard": minus_hard.mean,
                "minus_hard_low": minus_hard.low,
                "minus_hard_high": minus_hard.high,
                "minus_rtc": minus_rtc.mean,
                "minus_rtc_low": minus_rtc.low,
                "minus_rtc_high": minus_rtc.high,
            }
        )
        print(f"k={k} beta={beta:g}: {won.mean():.3f}  - hard {minus_hard}  - rtc {minus_rtc}")
    write_json(
        args.json,
        "overlap_sweep",
        rows,
        **run_settings(args),
        d=d,
        s=s,
        horizon=h,
    )


if __name__ == "__main__":
    main()
