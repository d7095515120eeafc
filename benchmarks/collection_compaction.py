"""Expert collection rounds on a Kinetix level with the whole round's batch stepped to its
longest episode's end against the compacted round (finished episodes dropped as they end,
``rtc.training.data.expert_episodes(compact=True)``: what ``collect`` does on every Kinetix
level), issue 45 item 2.

Run: ``.venv/bin/python benchmarks/collection_compaction.py --levels-dir L [--level
hard_lunar_lander] [--rounds 3] [--json docs/results/timing/collection_compaction.json]``. The
demonstrators are the cpu-paper-data preset's (shipped with the package: no PPO runs). Each way
is compiled once and runs one untimed round first; then every round runs once per way, the two in
turn (round k draws its episodes from key k, so both collect the same episodes: checked, the
transitions must be equal). A batch size the compacted way first reaches in a timed round
compiles there, so a round can include a compilation.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from rtc.dev.timing import add_json_argument, summed_speedup, write_json
from rtc.kinetix.levels import levels_dir
from rtc.kinetix.ppo_experts import demonstrator_task
from rtc.kinetix.presets import PRESETS
from rtc.training.data import expert_episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels-dir", default=None)
    parser.add_argument("--level", default="hard_lunar_lander")
    parser.add_argument("--rounds", type=int, default=3, help="timed rounds per way")
    parser.add_argument("--episodes", type=int, default=256, help="episodes per round (the pipeline's)")
    add_json_argument(parser)
    args = parser.parse_args()
    preset = PRESETS["cpu-paper-data"]
    task, _ = demonstrator_task(args.level, preset, levels_dir(args.levels_dir), Path(tempfile.mkdtemp()), False)
    if task is None:
        raise SystemExit(f"{args.level}: no shipped demonstrators at the cpu-paper-data preset")
    ways = {compact: expert_episodes(task, compact=compact) for compact in (False, True)}
    rows = []
    print(f"{args.level}: rounds of {args.episodes} episodes x {task.max_steps} steps")
    for k in range(-1, args.rounds):  # round -1: compilation, not timed
        seconds, out = {}, {}
        for compact in (False, True) if k % 2 else (True, False):
            t0 = time.perf_counter()
            out[compact] = [
                np.asarray(x) for x in ways[compact](jax.random.split(jax.random.key(k + 1), args.episodes))
            ]
            seconds[compact] = time.perf_counter() - t0
        (obs, actions, valid, success), (c_obs, c_actions, c_valid, c_success) = out[False], out[True]
        np.testing.assert_array_equal(c_valid, valid)
        np.testing.assert_array_equal(c_success, success)
        np.testing.assert_array_equal(c_obs[valid], obs[valid])
        np.testing.assert_array_equal(c_actions[valid], actions[valid])
        if k < 0:
            continue
        lengths = valid.sum(axis=1)
        row = {
            "round": k,
            "transitions": int(lengths.sum()),
            "mean_length": float(lengths.mean()),
            "max_length": int(lengths.max()),
            "kept_share": float(lengths.sum() / (args.episodes * lengths.max())),
            "whole_s": seconds[False],
            "compact_s": seconds[True],
            "speedup": seconds[False] / seconds[True],
        }
        rows.append(row)
        print(
            f"round {k}: {row['transitions']} transitions (mean length {row['mean_length']:.1f}, longest "
            f"{row['max_length']}), whole {row['whole_s']:.1f}s, compacted {row['compact_s']:.1f}s: {row['speedup']:.2f}x",
            flush=True,
        )
    print(f"all rounds: {summed_speedup(rows):.2f}x")
    write_json(args.json, "collection_compaction", rows, level=args.level, episodes=args.episodes, rounds=args.rounds)


if __name__ == "__main__":
    main()
