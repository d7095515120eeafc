"""Sweep cells and collection rounds on a Kinetix level with the whole batch stepped to the last
episode's end against compacted batches (finished episodes dropped as they end:
``make_rollout_fn(compact=True)``, and ``collect`` on a task with ``compact_batches``, what every
Kinetix level has), issue 45 item 2.

Run: ``.venv/bin/python benchmarks/engine_compaction.py --out DIR --levels-dir L [--cells
naive:1:1,naive:3:3,rtc:1:1,rtc:3:3] [--json docs/results/timing/engine_compaction.json]``, where
``DIR`` holds the level's trained policy (the ``--out`` of its ``rtc kinetix run``: the
``--transitions``, ``--train-steps`` and ``--batch-size`` must be the run's, see
``rtc.dev.kinetix_run``). Each cell runs once per engine, the two in turn (alternating which goes
first); a method's first cell includes its compilations (one for the whole batch, one per batch
size for the compacted engine), the later cells of the same method none, so both the steady
ratio and the one with compilation are in the table. Every cell's successes and episode lengths
must be equal between the two (checked), the other statistics equal to float rounding. Then
``--collect-rounds`` rounds of the level's expert collection (``--round-episodes`` episodes each,
the paper protocol's demonstrators), each once per way in turn after one untimed round of each
(their compilations); the two datasets must be equal (checked).
"""

from __future__ import annotations

import argparse
import copy
import time

import jax
import numpy as np

from rtc.bench.engine import make_rollout_fn
from rtc.dev.kinetix_run import add_run_arguments, load_run, run_settings
from rtc.dev.timing import add_json_argument, write_json
from rtc.models import as_velocity_fn
from rtc.training import collect


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(parser)
    parser.add_argument("--cells", default="naive:1:1,naive:3:3,rtc:1:1,rtc:3:3", help="method:d:s, comma-separated")
    parser.add_argument("--collect-rounds", type=int, default=2, help="timed collection rounds per way (0: none)")
    parser.add_argument("--round-episodes", type=int, default=256, help="episodes per round (the pipeline's)")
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
            cell_args = (params, weak, jax.random.key(bench.seed), d, s, 5.0, bench.num_flow_steps)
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
    total = sum(r["whole_s"] for r in rows) / sum(r["compact_s"] for r in rows)
    print(
        f"all cells, compilation included: {total:.2f}x"
        + (
            f"; without compilation: {sum(r['whole_s'] for r in steady) / sum(r['compact_s'] for r in steady):.2f}x"
            if steady
            else ""
        )
    )
    print("(c): the method's first cell, its compilations included")
    collection = _collection_rounds(task, bench.horizon, args.collect_rounds, args.round_episodes)
    write_json(
        args.json,
        "engine_compaction",
        rows,
        **run_settings(args),
        round_episodes=args.round_episodes,
        collection=collection,
    )


def _collection_rounds(task: object, horizon: int, rounds: int, episodes: int) -> list[dict[str, float]]:
    """``rounds`` expert collection rounds with the whole batch and compacted, in turn (round k
    draws from key k, so both ways collect the same episodes); one untimed round of each first."""
    ways = {}
    for compact in (False, True):
        ways[compact] = copy.copy(task)
        ways[compact].compact_batches = compact
    out = []
    for k in range(-1, rounds):  # round -1: compilation, not timed
        seconds, data = {}, {}
        for compact in (False, True) if k % 2 else (True, False):
            t0 = time.perf_counter()
            data[compact] = collect(ways[compact], jax.random.key(k + 1), horizon, 1, round_episodes=episodes)
            seconds[compact] = time.perf_counter() - t0
        for field in ("obs", "chunks", "episode"):
            np.testing.assert_array_equal(getattr(data[True], field), getattr(data[False], field), err_msg=field)
        if k < 0:
            continue
        kept = len(data[True].obs) / (episodes * task.max_steps)
        row = {
            "round": k,
            "transitions": len(data[True].obs),
            "kept_share_of_the_limit": kept,
            "whole_s": seconds[False],
            "compact_s": seconds[True],
            "speedup": seconds[False] / seconds[True],
        }
        out.append(row)
        print(
            f"collection round {k}: {row['transitions']} transitions, whole {row['whole_s']:.1f}s, compacted "
            f"{row['compact_s']:.1f}s: {row['speedup']:.2f}x",
            flush=True,
        )
    return out


if __name__ == "__main__":
    main()
