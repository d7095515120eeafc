"""One Kinetix sweep cell, or PPO updates, on 1 device vs split over N devices (``--devices``), in the same run.

Each side runs in its own process (the device count is fixed when JAX starts; on a CPU
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` makes N devices). ``--what cell``: naive at
d = 1, s = 1, 256 rollouts x 256 steps of ``hard_lunar_lander`` with the cpu preset's Mixer size
(random weights: the timing does not depend on them). ``--what ppo``: the cpu preset's PPO (one
seed, so its 32 environments are split) on ``hard_lunar_lander``, timed as the difference of a
3-update and a 13-update run (both compile once), so per update. Prints the steady-state time and
the ratio::

    python benchmarks/sharding_speedup.py --levels-dir ../shared/kinetix_levels --devices 2 --what ppo
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time


def _one(levels_dir: str | None, rollouts: int) -> None:
    import flax.nnx as nnx
    import jax

    from rtc.bench.engine import make_rollout_fn
    from rtc.kinetix.env import KinetixTask
    from rtc.models import FlowMixer, MixerConfig, as_velocity_fn
    from rtc.utils.sharding import batch_mesh

    task = KinetixTask("hard_lunar_lander", levels_dir)
    model = FlowMixer(task.obs_dim, task.action_dim, MixerConfig(128, 256, 32, horizon=8), rngs=nnx.Rngs(0))
    apply, params = as_velocity_fn(model)
    fn = make_rollout_fn(task, apply, "naive", 8, task.action_dim, rollouts, mesh=batch_mesh("rollouts", rollouts))
    args = (params, params, jax.random.key(0), 1, 1, 5.0, 5)
    jax.block_until_ready(fn(*args))  # compile
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    print(f"RESULT {jax.local_device_count()} {time.perf_counter() - t0:.3f} {rollouts * 256}")


def _ppo(levels_dir: str | None) -> None:
    import jax

    from rtc.kinetix.env import KinetixTask
    from rtc.kinetix.ppo import ppo_mesh, train_experts
    from rtc.kinetix.presets import PRESETS

    task = KinetixTask("hard_lunar_lander", levels_dir)
    cfg = PRESETS["cpu"].ppo
    mesh = ppo_mesh(cfg)
    spent = {}
    for until in (3, 13):
        t0 = time.perf_counter()
        train_experts(task, cfg, progress=False, until=until, mesh=mesh)
        spent[until] = time.perf_counter() - t0
    print(f"RESULT {jax.local_device_count()} {(spent[13] - spent[3]) / 10:.3f} {cfg.num_envs * cfg.rollout_steps}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels-dir", default=None)
    parser.add_argument("--devices", type=int, default=2)
    parser.add_argument("--rollouts", type=int, default=256)
    parser.add_argument("--what", choices=("cell", "ppo"), default="cell")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        if args.what == "ppo":
            _ppo(args.levels_dir)
        else:
            _one(args.levels_dir, args.rollouts)
        return
    times = {}
    for n in (1, args.devices):
        env = os.environ | {"XLA_FLAGS": f"--xla_force_host_platform_device_count={n}"}
        cmd = [sys.executable, __file__, "--child", "--rollouts", str(args.rollouts), "--what", args.what]
        cmd += ["--levels-dir", args.levels_dir] if args.levels_dir else []
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
        result = next(line for line in out.splitlines() if line.startswith("RESULT")).split()
        times[n], steps = float(result[2]), int(result[3])
    print(f"{'devices':>8} {args.what + ' s':>8} {'env steps/s':>12}")
    for n, t in times.items():
        print(f"{n:>8} {t:>8.1f} {steps / t:>12,.0f}")
    print(f"speed-up with {args.devices} devices: {times[1] / times[args.devices]:.2f}x")


if __name__ == "__main__":
    main()
