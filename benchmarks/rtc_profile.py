"""Where exact RTC's time goes: XLA's own per-op trace of one chunk of the Kinetix-size Mixer.

Run: ``.venv/bin/python benchmarks/rtc_profile.py [--batches 1 64] [--calls 3] [--json PATH]``

The paper-size Mixer (channel 256, hidden 512, token hidden 64, 4 layers, H = 8, a Kinetix level's
679-D observation and 6 actions), exact RTC (n = 5, d = 1, s = 2), compiled once, then ``--calls``
chunks under ``jax.profiler``; every executed XLA op (a "thunk" of the CPU runtime) is attributed
to the forward or the backward (VJP) pass by the op's JAX name, and to a class: matmul, reduction
(LayerNorm statistics) or elementwise (fusions: GELU, modulation, residuals). Rows: ms per chunk
of each class and pass, its share of the ops' time, and the ops per Euler step; ``ops_ms`` beside
``wall_ms`` says how much of a chunk is spent outside the ops (dispatch: what batch 1 is made of).
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import tempfile
import time
from typing import Any

import flax.nnx as nnx
import jax

from rtc.dev.timing import add_json_argument, write_json
from rtc.jax import sample_rtc
from rtc.methods import FLOW_STEPS, GUIDANCE_LIMIT
from rtc.models import FlowMixer, MixerConfig, as_velocity_fn, bind
from rtc.testing import perturb

OBS_DIM, ACTION_DIM, D, S = 679, 6, 1, 2


def op_passes(hlo: str) -> dict[str, str]:
    """Each op of the compiled program -> ``"backward"`` (JAX names it ``transpose(jvp(...))``) or
    ``"forward"``."""
    out = {}
    for line in hlo.splitlines():
        m = re.match(r"\s*(?:ROOT )?%([\w.\-]+) = ", line)
        if m:
            name = re.search(r'op_name="([^"]*)"', line)
            out[m.group(1)] = "backward" if name and "transpose(" in name.group(1) else "forward"
    return out


def op_class(name: str) -> str:
    if name.startswith("dot") or "dot_" in name:
        return "matmul"
    if "reduce" in name:
        return "reduction"
    return "elementwise"


def profile(batch: int, calls: int) -> list[dict[str, Any]]:
    model = FlowMixer(OBS_DIM, ACTION_DIM, MixerConfig(), rngs=nnx.Rngs(0))
    graphdef, state = nnx.split(model)
    apply, params = as_velocity_fn(nnx.merge(graphdef, perturb(state, seed=1, scale=0.05)))
    keys = jax.random.split(jax.random.key(0), 3)
    obs = jax.random.normal(keys[0], (batch, OBS_DIM))
    noise = jax.random.normal(keys[1], (batch, MixerConfig().horizon, ACTION_DIM))
    prev = jax.random.normal(keys[2], noise.shape)

    def chunk(p: Any, o: jax.Array, x: jax.Array, y: jax.Array) -> jax.Array:
        return sample_rtc(bind(apply, p), o, x, y, D, S, FLOW_STEPS, "exp", GUIDANCE_LIMIT)

    fn = jax.jit(chunk)
    passes = op_passes(fn.lower(params, obs, noise, prev).compile().as_text())
    jax.block_until_ready(fn(params, obs, noise, prev))
    with tempfile.TemporaryDirectory() as folder:
        jax.profiler.start_trace(folder, create_perfetto_trace=True)
        t0 = time.perf_counter()
        for _ in range(calls):
            jax.block_until_ready(fn(params, obs, noise, prev))
        wall = (time.perf_counter() - t0) / calls
        jax.profiler.stop_trace()
        (trace,) = glob.glob(f"{folder}/**/perfetto_trace.json.gz", recursive=True)
        with gzip.open(trace) as f:
            events = json.load(f)["traceEvents"]
    us: collections.Counter[tuple[str, str]] = collections.Counter()
    count: collections.Counter[tuple[str, str]] = collections.Counter()
    for e in events:
        if e.get("ph") == "X" and e["name"] in passes:
            key = (passes[e["name"]], op_class(e["name"]))
            us[key] += e["dur"]
            count[key] += 1
    total = sum(us.values())
    rows = [
        {
            "batch": batch,
            "pass": phase,
            "class": kind,
            "ms": us[(phase, kind)] / calls / 1e3,
            "share": us[(phase, kind)] / total,
            "ops_per_step": count[(phase, kind)] / calls / FLOW_STEPS,
        }
        for phase, kind in sorted(us, key=lambda k: -us[k])
    ]
    rows.append({"batch": batch, "pass": "all", "class": "all", "ms": total / calls / 1e3, "wall_ms": wall * 1e3})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    parser.add_argument("--calls", type=int, default=3)
    add_json_argument(parser)
    args = parser.parse_args()
    rows = []
    for batch in args.batches:
        for row in profile(batch, args.calls):
            rows.append(row)
            extra = f"  wall {row['wall_ms']:.2f} ms" if "wall_ms" in row else ""
            share = f"{100 * row['share']:5.1f}%  {row['ops_per_step']:6.1f} ops/step" if "share" in row else ""
            print(f"B={batch:5d} {row['pass']:8s} {row['class']:11s} {row['ms']:9.2f} ms  {share}{extra}", flush=True)
    write_json(args.json, "rtc_profile", rows, batches=args.batches, calls=args.calls, n=FLOW_STEPS, d=D, s=S)


if __name__ == "__main__":
    main()
