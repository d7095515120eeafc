"""Which Kinetix levels does chance solve? A cheap hint of where PPO's sparse reward has signal.

Per level: ``--episodes`` episodes of i.i.d. N(0, ``--scale``^2) actions under the paper's step
semantics; prints the solve rate (GoalR at the first episode end), the start distance to the goal and
the mean closest distance reached. One compilation for all 12 levels (the level's start state is an
argument, not a constant). About 2 min on 2 CPU cores at the defaults::

    python benchmarks/kinetix_random_probe.py --levels-dir ../shared/kinetix_levels
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from rtc.kinetix import LEVELS, levels_dir
from rtc.kinetix.env import MAX_STEPS, load_level, make_env, paper_step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels-dir", default=None)
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--scale", type=float, default=1.0, help="std of the random actions")
    args = parser.parse_args()
    env, params, _ = make_env()
    folder = levels_dir(args.levels_dir)

    @jax.jit
    def probe(start: Any, key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        def episode(k: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
            _, state = env.reset_env(k, params, override_reset_state=start)

            def step(c: tuple, kk: jax.Array) -> tuple[tuple, None]:
                s, alive, ok, first, closest = c
                s, _, _, done, info = paper_step(env, params, s, args.scale * jax.random.normal(kk, (6,)))
                dist = info["distance"]
                ok = ok | (alive & done & info["GoalR"])
                closest = jnp.where(alive, jnp.minimum(closest, dist), closest)
                return (s, alive & ~done, ok, jnp.where(first < 0, dist, first), closest), None

            init = (state, jnp.bool_(True), jnp.bool_(False), jnp.float32(-1.0), jnp.float32(jnp.inf))
            (_, _, ok, first, closest), _ = jax.lax.scan(step, init, jax.random.split(k, MAX_STEPS))
            return ok, first, closest

        return jax.vmap(episode)(jax.random.split(key, args.episodes))

    print(f"{'level':<20} {'solve rate':>10} {'start dist':>11} {'closest':>8} {'s':>5}")
    for level in LEVELS:
        t0 = time.perf_counter()
        ok, first, closest = probe(load_level(level, folder), jax.random.key(0))
        print(
            f"{level:<20} {np.mean(ok):>10.3f} {np.mean(first):>11.2f} {np.mean(closest):>8.2f} "
            f"{time.perf_counter() - t0:>5.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
