"""The cost-quality frontier of guided inference: what each way of continuing a chunk costs and buys.

Run: ``.venv/bin/python benchmarks/guidance_frontier.py [--out rtc-frontier] [--batch 256]``

For every method that reads the previous chunk (exact RTC, its mask and Jacobian variants, RTC on
the first 2 steps only, inpainting, BID, training-time RTC), in one run:

1. **cost**: median ms per chunk of ``rtc.jax.sample_chunk`` for the paper-size Mixer, as a ratio
   to plain ``sample_flow`` of the same model timed alternately with it (so load changes on a
   shared machine hit both), at batch 1 and at
   ``--batch``, for the paper's shape (H = 8 x 2) and a VLA-like one (H = 50 x 14); untrained
   weights (timing only);
2. **quality**: its solve rate minus naive's on the benchmark's headline tasks at d = 1..4, paired
   over the same rollouts, pooled, 95% intervals, from ``rtc bench --preset cpu`` run here with
   exactly these methods (cached policies in ``--out`` are reused);
3. the figure ``frontier.png``: gain over naive against latency ratio, one point per method and d.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from rtc.dev.timing import add_json_argument, interleaved_ms, write_json

HEADLINE = ("obstacle", "catch")
DELAYS = (1, 2, 3, 4)
SHAPES = {"H=8 x 2 (paper)": (8, 2, 8), "H=50 x 14 (VLA-like)": (50, 14, 32)}


def guided_methods() -> list[str]:
    from rtc.methods import POLICY_METHODS, get_method

    return [m for m in POLICY_METHODS if get_method(m).uses_prev_chunk and not get_method(m).weak_policy]


def _time_shape(
    apply, params, shape: tuple[int, int, int], obs_dim: int, methods: list[str], repeats: int
) -> dict[str, float]:
    """ms of plain sampling (``"flow"``) and each method's ratio to it, for one batch shape."""
    import jax
    import jax.numpy as jnp

    from rtc.jax import sample_chunk, sample_flow
    from rtc.methods import get_method
    from rtc.models import bind

    b, h = shape[:2]
    d, s = max(1, h // 8), max(1, h // 4)

    obs = jnp.ones((b, obs_dim))
    prev = jax.random.normal(jax.random.key(1), shape)
    key = jax.random.key(0)
    flow = jax.jit(lambda p, o, k: sample_flow(bind(apply, p), o, jax.random.normal(k, shape), 5))
    bases = []
    out = {}
    for name in methods:
        method = get_method(name)
        if method.sampler == "bid" and b > 1:
            continue  # BID at a large batch is bid_samples x the batch: not a deployment shape

        def chunk(p, o, k, y, method=method):
            return sample_chunk(method, bind(apply, p), o, k, y, d, s, 5, shape, bid_samples=32)

        base, ms = interleaved_ms(flow, (params, obs, key), jax.jit(chunk), (params, obs, key, prev), repeats)
        out[name] = ms / base
        bases.append(base)
    out["flow"] = float(np.median(bases))
    return out


def latency_ratios(methods: list[str], batch: int, repeats: int) -> dict[tuple[str, str, int], float]:
    """``(method, shape, batch) -> ms(method) / ms(flow)``; also ``("flow", shape, batch) -> ms``."""
    import flax.nnx as nnx

    from rtc.models import FlowMixer, MixerConfig, as_velocity_fn
    from rtc.testing import perturb

    out = {}
    for shape_name, (h, a, obs_dim) in SHAPES.items():
        apply, params = as_velocity_fn(FlowMixer(obs_dim, a, MixerConfig(horizon=h), rngs=nnx.Rngs(0)))
        params = perturb(params)
        for b in (1, batch):
            for name, value in _time_shape(apply, params, (b, h, a), obs_dim, methods, repeats).items():
                out[name, shape_name, b] = value
            print(f"  timed {shape_name} at batch {b}", flush=True)
    return out


def quality(csv_path: Path, methods: list[str]) -> dict[tuple[str, int], tuple[float, float, float]]:
    """``(method, d) -> (mean, low, high)`` of method - naive, paired, pooled over the headline."""
    from rtc.bench import report

    rows = report.load(csv_path)
    out = {}
    for m in methods:
        for d, e in report.paired_gains(rows, m, "naive", HEADLINE).items():
            if d in DELAYS:
                out[m, d] = (e.mean, e.low, e.high)
    return out


def plot(ratios, gains, methods: list[str], path: Path) -> None:
    from rtc.utils.plotting import pyplot, save

    fig, axes = pyplot().subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, shape_name in zip(axes, SHAPES, strict=True):
        for i, m in enumerate(methods):
            x = ratios[m, shape_name, 1]
            ys = [gains[m, d][0] for d in DELAYS]
            ax.scatter([x] * len(ys), ys, s=[12 + 8 * d for d in DELAYS], color=f"C{i}", label=m, alpha=0.8)
        ax.axhline(0, color="grey", lw=0.6)
        ax.set(xlabel="latency / plain sampling (batch 1)", title=shape_name)
    axes[0].set_ylabel("solve rate - naive (d = 1..4; larger dot = larger d)")
    save(fig, path, legend_ax=axes[1])


def main() -> None:
    from rtc.bench.pipeline import run_bench
    from rtc.bench.presets import PRESETS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="rtc-frontier")
    parser.add_argument("--batch", type=int, default=256, help="the large batch (the issue asks 2048: GPU scale here)")
    parser.add_argument("--repeats", type=int, default=5)
    add_json_argument(parser)
    args = parser.parse_args()
    out = Path(args.out)
    methods = guided_methods()
    cfg = dataclasses.replace(
        PRESETS["cpu"],
        methods=("naive", *methods),
        horizon_sweep_methods=(),
        schedule_methods=(),
        control_tasks=(),
        betas=(5.0,),
        delays=(0, *DELAYS),
        command=f"python benchmarks/guidance_frontier.py --out {args.out}",
    )
    csv_path = run_bench(cfg, out, progress=False)
    gains = quality(csv_path, methods)
    ratios = latency_ratios(methods, args.batch, args.repeats)
    shapes = list(SHAPES)
    head = " | ".join(f"{s} b=1 | {s} b={args.batch}" for s in shapes)
    print(f"\n| method | {head} | " + " | ".join(f"d={d}: - naive" for d in DELAYS) + " |")
    print("| --- " * (1 + 2 * len(shapes) + len(DELAYS)) + "|")
    flow = " | ".join(f"{ratios['flow', s, 1]:.1f} ms | {ratios['flow', s, args.batch]:.0f} ms" for s in shapes)
    print(f"| flow (plain sampling) | {flow} |" + " - |" * len(DELAYS))
    for m in methods:
        lat = " | ".join(
            f"{ratios[m, s, 1]:.2f}x | " + (f"{ratios[m, s, args.batch]:.2f}x" if (m, s, args.batch) in ratios else "-")
            for s in shapes
        )
        q = " | ".join(f"{gains[m, d][0]:+.3f} [{gains[m, d][1]:+.3f}, {gains[m, d][2]:+.3f}]" for d in DELAYS)
        print(f"| {m} | {lat} | {q} |")
    plot(ratios, gains, methods, out / "frontier.png")
    latency = [
        {"method": m, "shape": s, "batch": b, "ms" if m == "flow" else "x_flow": value}
        for (m, s, b), value in ratios.items()
    ]
    write_json(args.json, "guidance_frontier", latency, batch=args.batch, repeats=args.repeats, out=args.out)
    print(f"\nwrote {out / 'frontier.png'}")


if __name__ == "__main__":
    main()
