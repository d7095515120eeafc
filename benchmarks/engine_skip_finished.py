"""One Kinetix sweep cell with and without skipping the steps after every rollout has ended.

The engine scans every episode to the time limit (256 steps on Kinetix), but Kinetix episodes
end much earlier (solved or crashed: ~55 steps on average on hard_lunar_lander); once all of a
cell's rollouts have ended, ``make_rollout_fn(skip_finished=True)`` (the default) skips the model
and the physics. This measures both on the same cell and checks they give the same statistics.

It needs a finished (or at least trained) ``rtc kinetix run`` output folder for the level, whose
cached flow policy it loads; the level's shipped expert must exist::

    rtc kinetix run --preset cpu --levels hard_lunar_lander --out runs/hll --levels-dir ../shared/kinetix_levels
    python benchmarks/engine_skip_finished.py --run-dir runs/hll --level hard_lunar_lander \\
        --levels-dir ../shared/kinetix_levels
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def main() -> None:
    import jax
    import numpy as np

    from rtc.bench.engine import make_rollout_fn
    from rtc.bench.pipeline import policy_for
    from rtc.kinetix.env import KinetixTask
    from rtc.kinetix.levels import levels_dir as resolve
    from rtc.kinetix.ppo_experts import experts_for
    from rtc.kinetix.presets import PRESETS
    from rtc.models import as_velocity_fn

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, required=True, help="an `rtc kinetix run --preset cpu` --out folder")
    parser.add_argument("--level", default="hard_lunar_lander")
    parser.add_argument("--levels-dir", default=None)
    parser.add_argument("--method", default="naive")
    parser.add_argument("--cells", default="1:1,3:3", help="d:s pairs, comma-separated")
    args = parser.parse_args()

    preset, folder = PRESETS["cpu"], resolve(args.levels_dir)
    params, fingerprint, _ = experts_for(args.level, preset, folder, args.run_dir, progress=False, log=lambda *_: None)
    if params is None:
        raise SystemExit(f"{args.level}: no expert (shipped or cached in {args.run_dir})")
    task = KinetixTask(args.level, folder, expert_params=params, fingerprint=fingerprint)
    strong, weak = policy_for(preset.bench, task, args.run_dir, progress=True)
    apply, flow = as_velocity_fn(strong, preset.bench.train.noise_schedule())
    _, weak_flow = as_velocity_fn(weak)
    n = preset.bench.rollouts
    fns = {
        # compact=False: the one-program engine this measures (benchmarks/engine_compaction.py: compacted)
        skip: make_rollout_fn(
            task, apply, args.method, preset.bench.horizon, task.action_dim, n, 8, skip_finished=skip, compact=False
        )
        for skip in (False, True)
    }
    compiled = {}
    print(f"{args.level}, {args.method}, {n} rollouts x {task.max_steps} steps; seconds after compilation")
    print(f"{'d':>3} {'s':>3} {'solve':>6} {'mean len':>8} {'max len':>7} {'full s':>7} {'skip s':>7} {'speedup':>8}")
    for pair in args.cells.split(","):
        d, s = (int(x) for x in pair.split(":"))
        cell_args = (flow, weak_flow, jax.random.key(0), d, s, 5.0, preset.bench.num_flow_steps)
        seconds, stats = {}, {}
        for skip, fn in fns.items():
            if skip not in compiled:  # d, s, beta and the step count are traced: one compilation serves every cell
                compiled[skip] = fn.lower(*cell_args).compile()
            t0 = time.perf_counter()
            stats[skip] = jax.block_until_ready(compiled[skip](*cell_args))
            seconds[skip] = time.perf_counter() - t0
        for name, value in stats[True]._asdict().items():
            np.testing.assert_array_equal(value, getattr(stats[False], name), err_msg=name)
        elapsed = np.asarray(stats[True].elapsed)
        print(
            f"{d:>3} {s:>3} {float(np.mean(stats[True].success)):>6.3f} {elapsed.mean():>8.1f} {elapsed.max():>7.0f} "
            f"{seconds[False]:>7.1f} {seconds[True]:>7.1f} {seconds[False] / seconds[True]:>7.2f}x"
        )


if __name__ == "__main__":
    main()
