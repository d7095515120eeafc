"""Per-chunk latency of sample_flow vs sample_rtc vs sample_training_time (JAX, MLP-Mixer policy).

Run: ``.venv/bin/python benchmarks/sampler_latency.py [--repeats 20]``

Two shapes, batch 1, n = 5 flow steps, all in the same run: the paper's simulated benchmark policy
(H = 8, 2-D actions, channel 256) and a VLA-like action shape (H = 50, 14-D actions). Ratios are
against ``sample_flow`` of the same shape; the paper reports 14 ms -> 35 ms per five denoising
steps (2.5x) for inference-time RTC on pi0.5.
"""

from __future__ import annotations

import argparse
import time

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np

from rtc.jax import sample_flow, sample_rtc, sample_training_time
from rtc.models import FlowMixer, MixerConfig, as_velocity_fn
from rtc.testing import perturb


def timed(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))  # compile
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        samples.append(time.perf_counter() - t0)
    return float(np.median(samples)) * 1e3


def bench_shape(horizon: int, action_dim: int, obs_dim: int, repeats: int) -> tuple[float, float, float]:
    """Median ms per chunk of (flow, rtc, training_time) for a paper-size Mixer of this shape."""
    model = FlowMixer(obs_dim, action_dim, MixerConfig(horizon=horizon), rngs=nnx.Rngs(0))
    apply, params = as_velocity_fn(model)
    params = perturb(params)
    obs = jnp.ones((1, obs_dim))
    noise = jax.random.normal(jax.random.key(0), (1, horizon, action_dim))
    prev = jax.random.normal(jax.random.key(1), (1, horizon, action_dim))
    d, s = max(1, horizon // 8), max(1, horizon // 4)

    def field(p):
        return lambda o, x, t: apply(p, o, x, t)

    flow = jax.jit(lambda p, o, n: sample_flow(field(p), o, n, 5))
    rtc = jax.jit(lambda p, o, n, y: sample_rtc(field(p), o, n, y, d, s, 5))
    tt = jax.jit(lambda p, o, n, y: sample_training_time(field(p), o, n, y, d, 5))
    return (
        timed(flow, params, obs, noise, repeats=repeats),
        timed(rtc, params, obs, noise, prev, repeats=repeats),
        timed(tt, params, obs, noise, prev, repeats=repeats),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    print(f"median per-chunk latency, batch 1, n = 5, {jax.devices()[0]} (ms)")
    print(f"{'shape':<28} {'flow':>8} {'rtc':>8} {'training_time':>14} {'rtc/flow':>9} {'tt/flow':>8}")
    for label, horizon, action_dim, obs_dim in (("kinetix-like H=8 x 2", 8, 2, 16), ("VLA-like H=50 x 14", 50, 14, 32)):
        t_flow, t_rtc, t_tt = bench_shape(horizon, action_dim, obs_dim, args.repeats)
        print(f"{label:<28} {t_flow:>8.2f} {t_rtc:>8.2f} {t_tt:>14.2f} {t_rtc / t_flow:>8.2f}x {t_tt / t_flow:>7.2f}x")


if __name__ == "__main__":
    main()
