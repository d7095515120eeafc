"""What a Kinetix environment step costs on a CPU core, against the number of vmapped environments
and XLA's CPU threading, and how much of a collection round's work is wasted on finished episodes.

Run: ``.venv/bin/python benchmarks/kinetix_step.py [--level mjc_swimmer] [--json docs/results/timing/kinetix_step.json]``
(needs the ``kinetix`` extra and ``$RTC_KINETIX_LEVELS`` or ``--levels-dir``).

Each cell times ``--steps`` engine steps of ``N`` environments vmapped inside one ``lax.scan``
(zero actions plus the paper's N(0, 0.1) noise; the physics dominates, the policy is not run),
after one untimed call that compiles it; the rows interleave the settings ``--repeats`` times
(these machines are noisy) and report the median. Each XLA setting runs in its own process (the
flags are read when XLA starts). The last part rolls out one collection round of the level's
shipped expert, as ``rtc.training.collect`` does, and counts the valid transitions against the
steps the vmapped scan executed (every episode of the round steps until the last one ends).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

# one process per XLA setting; the parent passes the setting in the environment
XLA_SETTINGS = {
    "default": "",
    "single-threaded Eigen": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}


def _child(level: str, levels_dir: str | None, sizes: list[int], steps: int, repeats: int) -> None:
    import jax
    import jax.numpy as jnp

    from rtc.kinetix.env import KinetixTask

    task = KinetixTask(level, levels_dir)

    def make(n: int):
        def run(key):
            keys = jax.random.split(key, n)
            state, _ = jax.vmap(task.reset)(keys)

            def body(state, k):
                ks = jax.random.split(k, n)
                new, *_ = jax.vmap(task.transition)(ks, state, jnp.zeros((n, task.action_dim)))
                return new, None

            state, _ = jax.lax.scan(body, state, jax.random.split(key, steps))
            return state.last_distance

        return jax.jit(run)

    runs = {n: make(n) for n in sizes}
    for run in runs.values():
        run(jax.random.key(0)).block_until_ready()  # compile
    times: dict[int, list[float]] = {n: [] for n in sizes}
    for r in range(repeats):
        for n, run in runs.items():
            t0 = time.perf_counter()
            run(jax.random.key(r + 1)).block_until_ready()
            times[n].append(time.perf_counter() - t0)
    print(json.dumps({str(n): t for n, t in times.items()}))


def _waste(level: str, levels_dir: str | None, episodes: int) -> dict[str, float]:
    """One collection round of the shipped expert: valid transitions / executed env steps."""
    import tempfile
    from pathlib import Path

    import jax

    from rtc.kinetix.ppo_experts import demonstrator_task
    from rtc.kinetix.presets import PRESETS
    from rtc.training.data import expert_episodes

    # the cpu-paper-data preset's shipped demonstrators (no PPO runs: they ship with the package)
    task, _ = demonstrator_task(level, PRESETS["cpu-paper-data"], levels_dir, Path(tempfile.mkdtemp()), progress=False)
    run = expert_episodes(task, compact=False)  # the whole round, as this note's measurement stepped it
    valid = run(jax.random.split(jax.random.key(0), episodes))[2]
    lengths = valid.sum(axis=1)
    return {
        "episodes": episodes,
        "mean_length": float(lengths.mean()),
        "max_length": float(lengths.max()),
        "valid_share": float(lengths.sum() / (episodes * lengths.max())),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--level", default="mjc_swimmer")
    parser.add_argument("--levels-dir", default=os.environ.get("RTC_KINETIX_LEVELS"))
    parser.add_argument("--sizes", default="32,128,256,512,1024")
    parser.add_argument("--steps", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    sizes = [int(n) for n in args.sizes.split(",")]
    if args.child:
        _child(args.level, args.levels_dir, sizes, args.steps, args.repeats)
        return
    rows = []
    for name, flags in XLA_SETTINGS.items():
        env = os.environ | {"XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
        cmd = [sys.executable, __file__, "--child", "--level", args.level, "--sizes", args.sizes]
        cmd += ["--steps", str(args.steps), "--repeats", str(args.repeats)]
        if args.levels_dir:
            cmd += ["--levels-dir", args.levels_dir]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
        times = json.loads(out.strip().splitlines()[-1])
        for n in sizes:
            median = sorted(times[str(n)])[len(times[str(n)]) // 2]
            rows.append({"xla": name, "envs": n, "env_steps_per_s": n * args.steps / median, "s_per_call": median})
    base = {r["envs"]: r["env_steps_per_s"] for r in rows if r["xla"] == "default"}
    print(
        f"{args.level}: {args.steps} steps per call, median of {args.repeats}, {len(os.sched_getaffinity(0))} core(s)"
    )
    print(f"{'xla':<24} {'envs':>6} {'env steps/s':>12} {'ms per env step':>16} {'vs default, 32 envs':>20}")
    for r in rows:
        print(
            f"{r['xla']:<24} {r['envs']:>6} {r['env_steps_per_s']:>12.0f} {1e3 / r['env_steps_per_s']:>16.2f} "
            f"{r['env_steps_per_s'] / base[sizes[0]]:>19.2f}x"
        )
    waste = _waste(args.level, args.levels_dir, 256)
    print(
        f"\na collection round of 256 episodes: mean length {waste['mean_length']:.0f}, longest "
        f"{waste['max_length']:.0f}: {waste['valid_share']:.0%} of the executed env steps are transitions kept"
    )
    if args.json:
        from pathlib import Path

        from rtc.dev.timing import write_json

        write_json(
            Path(args.json), "kinetix_step", rows, level=args.level, steps=args.steps, repeats=args.repeats,
            cores=len(os.sched_getaffinity(0)), collection_round=waste,
        )  # fmt: skip


if __name__ == "__main__":
    main()
