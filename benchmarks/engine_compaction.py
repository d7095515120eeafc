"""Sweep cells on a Kinetix level with the whole batch stepped to the last episode's end against
the compacted engine (``make_rollout_fn(compact=True)``: finished rollouts dropped as they end,
what every Kinetix level's sweep does), issue 45 item 2; ``benchmarks/collection_compaction.py``
measures the same for the expert collection.

Run: ``.venv/bin/python benchmarks/engine_compaction.py --out DIR --levels-dir L [--cells
naive:1:1,naive:3:3,rtc:1:1,rtc:3:3] [--json docs/results/timing/engine_compaction.json]``, where
``DIR`` holds the level's trained policy (the ``--out`` of its ``rtc kinetix run``: the
``--transitions``, ``--train-steps`` and ``--batch-size`` must be the run's, see
``rtc.dev.kinetix_run``). Each cell runs once per engine, the two in turn (alternating which goes
first); a method's first cell includes its compilations (one for the whole batch, one per batch
size for the compacted engine), the later cells of the same method none, so both the steady
ratio and the one with compilation are in the table. Every cell's successes and episode lengths
must be equal between the two (checked), the other statistics equal to float rounding.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from rtc.bench.engine import make_rollout_fn
from rtc.dev.kinetix_run import add_run_arguments, load_run, run_settings
from rtc.dev.timing import add_json_argument, summed_speedup, write_json
from rtc.methods import GUIDANCE_LIMIT
from rtc.models import as_velocity_fn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(parser)
    parser.add_argument("--cells", default="naive:1:1,naive:3:3,rtc:1:1,rtc:3:3", help="method:d:s, comma-separated")
    add_json_argument(parser)
    args = parser.parse_args()
    cells = [(m, int(d), int(s)) for m, d, s in (c.split(":") for c in args.cells.split(","))]
    task, bench, models = load_run(args, {m for m, _, _ in cells})
    apply, params = as_velocity_fn(models.strong, models.cfg.train.noise_schedule())
    weak = as_velocity_fn(models.weak, models.cfg.train.noise_schedule())[1]
    fns: dict[tuple[str, bool], object] = {}
    rows = []
    print(f"{args.level}: {args.rollouts} rollouts x {task.max_steps} steps; seconds per cell")
    print(f"{'cell':>12} {'solve':>6} {'mean len':>8} {'max len':>7} {'whole s':>8} {'compact s':>9} {'speedup':>8}")
    for i, (method, d, s) in enumerate(cells):
        first = not any(key[0] == method for key in fns)
        cell_args = (params, weak, jax.random.key(bench.seed), d, s, GUIDANCE_LIMIT, bench.num_flow_steps)
        seconds, stats = {}, {}
        for compact in (False, True) if i % 2 == 0 else (True, False):
            key = (method, compact)
            if key not in fns:
                fns[key] = make_rollout_fn(
                    task,
                    apply,
                    method,
                    bench.horizon,
                    task.action_dim,
                    args.rollouts,
                    bench.bid_samples,
                    compact=compact,
                )
            t0 = time.perf_counter()
            stats[compact] = jax.block_until_ready(fns[key](*cell_args))
            seconds[compact] = time.perf_counter() - t0
        whole, compacted = stats[False], stats[True]
        np.testing.assert_array_equal(compacted.success, whole.success, err_msg=f"{method} {d} {s}")
        np.testing.assert_array_equal(compacted.elapsed, whole.elapsed, err_msg=f"{method} {d} {s}")
        largest = max(
            float(np.max(np.abs(np.asarray(getattr(compacted, n)) - np.asarray(getattr(whole, n)))))
            for n in ("vel_rms", "acc_max", "jerk_rms", "jump_max", "jump_mean")
        )
        elapsed = np.asarray(whole.elapsed)
        row = {
            "method": method,
            "d": d,
            "s": s,
            "with_compilation": first,
            "solve_rate": float(np.mean(whole.success)),
            "mean_length": float(elapsed.mean()),
            "max_length": float(elapsed.max()),
            "whole_s": seconds[False],
            "compact_s": seconds[True],
            "speedup": seconds[False] / seconds[True],
            "largest_float_difference": largest,
        }
        rows.append(row)
        label = f"{method} {d}:{s}" + (" (c)" if first else "")
        print(
            f"{label:>12} {row['solve_rate']:>6.3f} {row['mean_length']:>8.1f} {row['max_length']:>7.0f} "
            f"{row['whole_s']:>8.1f} {row['compact_s']:>9.1f} {row['speedup']:>7.2f}x",
            flush=True,
        )
    steady = [r for r in rows if not r["with_compilation"]]
    print(
        f"all cells, compilation included: {summed_speedup(rows):.2f}x"
        + (f"; without compilation: {summed_speedup(steady):.2f}x" if steady else "")
    )
    print("(c): the method's first cell, its compilations included")
    write_json(
        args.json,
        "engine_compaction",
        rows,
        **run_settings(args),
    )


if __name__ == "__main__":
    main()
