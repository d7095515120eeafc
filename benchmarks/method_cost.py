"""Cost beside quality: what each method of the registry costs per chunk and per control step.

Run: ``.venv/bin/python benchmarks/method_cost.py [--batches 1 64] [--delay 2]
[--json docs/results/follow-ups/method-cost.json]``

The policy is the fast suite's (the cpu preset's MLP-Mixer on obstacle, untrained weights: cost
does not depend on them), so the rows sit beside the quality rows of the same methods on the
follow-ups page. Per method, at delay d and the headline execution horizon s = max(1, d):

- **per chunk**: XLA's flops of the whole compiled chunk (VLASH's roll-forward over the committed
  prefix included; BID's N candidates and their selection; a corrected method's base chunk) and
  the median latency, timed alternately with naive's chunk in the same run;
- **per control step** of the batch's robots: the chunk over the steps it serves, chunk / s
  (te_dense: a chunk every step), plus, for A2C2, the head of every robot at every step: its
  flops (XLA, the batch's) and the latency of the NumPy forward the runtime runs robot-side in
  ``get_action`` (``rtc.models.correction.corrector``, one robot's, timed per call) times the robots.
  Ratios are to naive's chunk timed in the same pair, so a drifting machine does not skew them.

Left out: ``bid_weak`` (BID plus one weak-policy pass per candidate: its cost is bid's with the
weak network's forwards added; it needs a weak checkpoint to run at all).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import flax.nnx as nnx
import jax
import numpy as np

from rtc.bench.presets import CPU
from rtc.dev.timing import add_json_argument, interleaved_ms, time_calls, write_json
from rtc.jax.methods import sample_chunk
from rtc.jax.vlash import roll_forward
from rtc.methods import BID_SAMPLES, FLOW_STEPS, Method, get_method
from rtc.models import FlowMixer, as_velocity_fn, bind
from rtc.models.correction import CorrectionConfig, CorrectionHead, as_correction_fn, correct, corrector
from rtc.tasks import get_task
from rtc.testing import perturb
from rtc.timeline import headline_horizon

METHODS = (
    "naive",
    "rtc",
    "rtc_identity",
    "training_time",
    "vlash",
    "bid",
    "a2c2",
    "rtc_a2c2",
    "te_sparse",
    "te_dense",
    "synchronous",
)
TASK = "obstacle"


def chunk_fn(method: Method, apply: Callable, task: object, d: int, s: int, bid_samples: int) -> Callable:
    """Jittable ``f(params, obs, key, prev) -> [batch, H, A]``: the chunk ``method`` samples (a
    corrected method: its base method's chunk; VLASH: from the rolled-forward observation)."""
    base = get_method(method.corrects) if method.corrects else method
    h, a = CPU.horizon, task.action_dim

    def f(params, obs, key, prev):
        obs = roll_forward(task.robot_step, obs, prev, d) if base.forecasts else obs
        shape = (obs.shape[0], h, a)
        return sample_chunk(base, bind(apply, params), obs, key, prev, d, s, FLOW_STEPS, shape, bid_samples=bid_samples)

    return f


def flops(compiled) -> float:
    c = compiled.cost_analysis()
    c = c[0] if isinstance(c, list) else c
    return float(c.get("flops", 0.0))


def head_cost(task: object, batch: int, calls: int) -> tuple[float, float]:
    """A2C2's head per control step: (flops per step of ``batch`` robots, microseconds of the
    runtime's NumPy forward for one robot)."""
    head = CorrectionHead(task.obs_dim, task.action_dim, CPU.horizon, CorrectionConfig(), rngs=nnx.Rngs(0))
    apply, params = as_correction_fn(head)
    obs, base = np.zeros((batch, task.obs_dim), np.float32), np.zeros((batch, task.action_dim), np.float32)
    index, delay = np.zeros(batch, np.int32), np.zeros(batch, np.int32)
    compiled = jax.jit(lambda p, o, b, i, k: correct(apply, p, o, b, i, k)).lower(params, obs, base, index, delay)
    run = corrector(head)
    seconds = time_calls(lambda: run(obs[0], base[0], 1, 1), calls)
    return flops(compiled.compile()), float(np.median(seconds)) * 1e6


def bench(batch: int, d: int, repeats: int, bid_samples: int) -> list[dict]:
    task = get_task(TASK)
    s = headline_horizon(d)
    apply, params = as_velocity_fn(FlowMixer(task.obs_dim, task.action_dim, CPU.model, rngs=nnx.Rngs(0)))
    params = perturb(params)
    args = (
        params,
        jax.random.normal(jax.random.key(2), (batch, task.obs_dim)),
        jax.random.key(0),
        jax.random.normal(jax.random.key(1), (batch, CPU.horizon, task.action_dim)),
    )
    compiled = {
        name: jax.jit(chunk_fn(get_method(name), apply, task, d, s, bid_samples)).lower(*args).compile()
        for name in METHODS
    }
    head_flops, head_us = head_cost(task, batch, 200 * repeats)
    naive_flops = flops(compiled["naive"])
    rows = []
    naive_step_flops = flops(compiled["naive"]) / s
    for name in METHODS:
        method = get_method(name)
        naive_ms, ms = interleaved_ms(compiled["naive"], args, compiled[name], args, repeats)
        per_step = 1 if method.dense else s  # control steps per chunk
        heads_ms = batch * head_us / 1e3 if method.corrects else 0.0  # every robot runs its own head
        step_ms = ms / per_step + heads_ms
        step_flops = flops(compiled[name]) / per_step + (head_flops if method.corrects else 0.0)
        rows.append(
            {"method": name, "batch": batch, "d": d, "s": per_step, "chunk_ms": ms, "chunk_x_naive": ms / naive_ms}
            | {"chunk_flops": flops(compiled[name]), "chunk_flops_x_naive": flops(compiled[name]) / naive_flops}
            | {"step_ms": step_ms, "step_x_naive": step_ms / (naive_ms / s), "step_flops": step_flops}
            | {"step_flops_x_naive": step_flops / naive_step_flops, "head_us": head_us if method.corrects else 0.0}
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64], help="robots served in one call")
    parser.add_argument("--delay", type=int, default=2, help="d; s = max(1, d)")
    parser.add_argument("--repeats", type=int, default=20, help="timed pairs per method")
    parser.add_argument("--bid-samples", type=int, default=BID_SAMPLES, help="BID's N candidates")
    add_json_argument(parser)
    args = parser.parse_args()
    if not 0 <= args.delay <= CPU.horizon // 2:
        parser.error(f"--delay must satisfy 0 <= d <= H / 2 = {CPU.horizon // 2}, got {args.delay}")
    print(f"{TASK}, cpu-preset Mixer, H = {CPU.horizon}, n = {FLOW_STEPS}, d = {args.delay}, {jax.devices()[0]}")
    print(f"{'batch':>5} {'method':<14} {'chunk ms':>9} {'x naive':>8} {'flops x':>8} {'step ms':>8} {'x naive':>8}")
    table = []
    for batch in args.batches:
        for r in bench(batch, args.delay, args.repeats, args.bid_samples):
            print(
                f"{batch:>5} {r['method']:<14} {r['chunk_ms']:>9.3f} {r['chunk_x_naive']:>7.2f}x "
                f"{r['chunk_flops_x_naive']:>7.2f}x {r['step_ms']:>8.3f} {r['step_x_naive']:>7.2f}x",
                flush=True,
            )
            table.append(r)
    write_json(
        args.json, "method_cost", table, task=TASK, delay=args.delay, repeats=args.repeats, bid_samples=args.bid_samples
    )


if __name__ == "__main__":
    main()
