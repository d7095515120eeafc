"""Which Kinetix levels does chance solve? A cheap hint of where PPO's sparse reward has signal.

Per level: ``--episodes`` first episodes of i.i.d. N(0, ``--scale``^2) commands (plus the task's
N(0, 0.1) execution noise) under the paper's step semantics; prints how they end (solved, died on a
red shape, timed out: ``rtc.kinetix.outcomes``), the start distance to the goal and the mean
closest distance reached. One compilation for all 12 levels (the start state is an argument);
about 2 min of compilation, then ~10 s per level on a CPU core::

    python scripts/kinetix_random_probe.py --levels-dir ../shared/kinetix_levels
"""

from __future__ import annotations

import argparse
import time

import jax

from rtc.kinetix import LEVELS, levels_dir
from rtc.kinetix.env import KinetixTask, load_level
from rtc.kinetix.outcomes import OutcomeProbe
from rtc.kinetix.ppo import init_params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels-dir", default=None)
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--scale", type=float, default=1.0, help="std of the random actions")
    args = parser.parse_args()
    folder = levels_dir(args.levels_dir)
    task = KinetixTask(LEVELS[0], folder)
    probe = OutcomeProbe(task, args.episodes)
    zero = probe.zero_actor(init_params(jax.random.key(0), task.feature_dim, task.action_dim, 16))

    print(f"{'level':<20} {'solved':>7} {'died':>6} {'timeout':>8} {'start dist':>11} {'closest':>8} {'s':>5}")
    for level in LEVELS:
        t0 = time.perf_counter()
        o = probe(load_level(level, folder), zero, jax.random.key(0), scale=args.scale)
        print(
            f"{level:<20} {o.solved:>7.3f} {o.died:>6.3f} {o.timed_out:>8.3f} {o.start_distance:>11.2f} "
            f"{o.closest:>8.2f} {time.perf_counter() - t0:>5.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
