"""What guidance costs: per-chunk latency of every sampler of the paper-size Mixer, as ratios to
plain ``sample_flow`` of the same model, timed alternately with it in the same run.

Run: ``.venv/bin/python benchmarks/sampler_latency.py [--batches 1 2048] [--repeats 10]``

Shapes (n = 5 flow steps): the paper's simulated benchmark (H = 8 x 2), its Kinetix policy (H = 8 x
6, 679-D observations) and a VLA-like action shape (H = 50 x 14). Rows:

- ``rtc``: exact RTC, one VJP of the whole batch (``rtc.jax.sample_rtc``);
- ``rtc_reference``: the same guidance as the paper's code takes it, a per-example ``jax.vjp``
  under ``jax.vmap`` (``rtc.jax.reference``), so the speed-up of the batched VJP shows;
- ``rtc_identity``: guidance with the Jacobian taken as the identity (no backward pass);
- ``training_time``: training-time RTC, times handed factored (``rtc.jax.times``);
- ``*_dense_time``: the same sampler handed dense times (``t [batch]`` / ``[batch, horizon]``), as
  every field that does not accept ``TokenTimes`` is: what the factored times save.

Also the compiled program's flops and bytes as ratios to ``sample_flow``'s (XLA's cost analysis):
a profile in two numbers, which says whether a ratio is compute (flops) or memory (bytes) bound.
Targets (issue 18): ``rtc`` <= 1.6x at batch 1 and <= 2.1x at batch 2048; training-time <= 1.05x.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import flax.nnx as nnx
import jax
import numpy as np

from rtc.dev.timing import add_json_argument, interleaved_ms, write_json
from rtc.jax import sample_flow, sample_rtc, sample_training_time
from rtc.jax.reference import reference_sample_rtc
from rtc.models import FlowMixer, MixerConfig, as_velocity_fn, bind
from rtc.testing import perturb

SHAPES = {  # name: (horizon, action_dim, obs_dim)
    "H=8 x 2 (paper)": (8, 2, 8),
    "H=8 x 6 (Kinetix, 679-D obs)": (8, 6, 679),
    "H=50 x 14 (VLA-like)": (50, 14, 32),
}


def samplers(apply: Callable, horizon: int) -> dict[str, Callable]:
    """name -> jittable ``f(params, obs, noise, prev)``; ``"flow"`` is the baseline."""
    d, s, n = max(1, horizon // 8), max(1, horizon // 4), 5

    def dense_time(p):  # a field that does not accept TokenTimes
        return lambda o, x, t: apply(p, o, x, t)

    return {
        "flow": lambda p, o, x, y: sample_flow(bind(apply, p), o, x, n),
        "flow_dense_time": lambda p, o, x, y: sample_flow(dense_time(p), o, x, n),
        "rtc": lambda p, o, x, y: sample_rtc(bind(apply, p), o, x, y, d, s, n),
        "rtc_reference": lambda p, o, x, y: reference_sample_rtc(bind(apply, p), o, x, y, d, s, n),
        "rtc_identity": lambda p, o, x, y: sample_rtc(bind(apply, p), o, x, y, d, s, n, jacobian="identity"),
        "training_time": lambda p, o, x, y: sample_training_time(bind(apply, p), o, x, y, d, n),
        "training_time_dense_time": lambda p, o, x, y: sample_training_time(dense_time(p), o, x, y, d, n),
    }


def cost(compiled) -> tuple[float, float]:
    c = compiled.cost_analysis()
    c = c[0] if isinstance(c, list) else c
    return float(c.get("flops", 0.0)), float(c.get("bytes accessed", 0.0))


def bench(shape: str, batch: int, repeats: int) -> list[tuple[str, float, float, float, float]]:
    """``(name, ms, ratio to flow, flops ratio, bytes ratio)`` rows for one shape and batch."""
    h, a, obs_dim = SHAPES[shape]
    apply, params = as_velocity_fn(FlowMixer(obs_dim, a, MixerConfig(horizon=h), rngs=nnx.Rngs(0)))
    params = perturb(params)
    args = (
        params,
        jax.random.normal(jax.random.key(2), (batch, obs_dim)),
        jax.random.normal(jax.random.key(0), (batch, h, a)),
        jax.random.normal(jax.random.key(1), (batch, h, a)),
    )
    compiled = {k: jax.jit(f).lower(*args).compile() for k, f in samplers(apply, h).items()}
    base_cost = cost(compiled["flow"])
    rows, bases = [], []
    for name, fn in compiled.items():
        if name == "flow":
            continue
        base_ms, ms = interleaved_ms(compiled["flow"], args, fn, args, repeats)
        bases.append(base_ms)
        flops, nbytes = cost(fn)
        rows.append((name, ms, ms / base_ms, flops / base_cost[0], nbytes / base_cost[1]))
    rows.insert(0, ("flow", float(np.median(bases)), 1.0, 1.0, 1.0))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 2048])
    parser.add_argument("--repeats", type=int, default=10, help="timed pairs per sampler at batch 1")
    parser.add_argument("--large-repeats", type=int, default=3, help="timed pairs per sampler at larger batches")
    parser.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=list(SHAPES))
    add_json_argument(parser)
    args = parser.parse_args()
    table = []
    print(f"median per-chunk latency, n = 5, {jax.devices()[0]}; ratios to sample_flow timed alternately with it")
    print(f"{'shape':<30} {'batch':>5} {'sampler':<26} {'ms':>9} {'x flow':>7} {'flops':>6} {'bytes':>6}")
    for shape in args.shapes:
        for batch in args.batches:
            repeats = args.repeats if batch == 1 else args.large_repeats
            for name, ms, ratio, flops, nbytes in bench(shape, batch, repeats):
                print(f"{shape:<30} {batch:>5} {name:<26} {ms:>9.2f} {ratio:>6.2f}x {flops:>5.2f}x {nbytes:>5.2f}x")
                table.append(
                    {"shape": shape, "batch": batch, "sampler": name, "ms": ms, "x_flow": ratio}
                    | {"flops_ratio": flops, "bytes_ratio": nbytes}
                )
            print(flush=True)
    write_json(args.json, "sampler_latency", table, repeats=args.repeats, large_repeats=args.large_repeats)


if __name__ == "__main__":
    main()
