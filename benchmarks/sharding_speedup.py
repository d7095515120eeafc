"""One Kinetix sweep cell on 1 device vs split over N devices (``--devices``), in the same run.

Each side runs in its own process (the device count is fixed when JAX starts; on a CPU
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` makes N devices). The cell: naive at d = 1,
s = 1, 256 rollouts x 256 steps of ``hard_lunar_lander`` with the cpu preset's Mixer size (random
weights: the timing does not depend on them). Prints the steady-state time and the ratio::

    python benchmarks/sharding_speedup.py --levels-dir ../shared/kinetix_levels --devices 2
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
    from rtc.sharding import batch_mesh

    task = KinetixTask("hard_lunar_lander", levels_dir)
    model = FlowMixer(task.obs_dim, task.action_dim, MixerConfig(128, 256, 32, horizon=8), rngs=nnx.Rngs(0))
    apply, params = as_velocity_fn(model)
    fn = make_rollout_fn(task, apply, "naive", 8, task.action_dim, rollouts, mesh=batch_mesh("rollouts", rollouts))
    args = (params, params, jax.random.key(0), 1, 1, 5.0, 5)
    jax.block_until_ready(fn(*args))  # compile
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    print(f"RESULT {jax.local_device_count()} {time.perf_counter() - t0:.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels-dir", default=None)
    parser.add_argument("--devices", type=int, default=2)
    parser.add_argument("--rollouts", type=int, default=256)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _one(args.levels_dir, args.rollouts)
        return
    times = {}
    for n in (1, args.devices):
        env = os.environ | {"XLA_FLAGS": f"--xla_force_host_platform_device_count={n}"}
        cmd = [sys.executable, __file__, "--child", "--rollouts", str(args.rollouts)]
        cmd += ["--levels-dir", args.levels_dir] if args.levels_dir else []
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
        times[n] = float(next(line for line in out.splitlines() if line.startswith("RESULT")).split()[2])
    steps = args.rollouts * 256
    print(f"{'devices':>8} {'cell s':>8} {'env steps/s':>12}")
    for n, t in times.items():
        print(f"{n:>8} {t:>8.1f} {steps / t:>12,.0f}")
    print(f"speed-up with {args.devices} devices: {times[1] / times[args.devices]:.2f}x")


if __name__ == "__main__":
    main()
