"""Why A2C2's head hurts at d = 0 on a multimodal task: what its training pairs ask of it.

Run: ``.venv/bin/python benchmarks/a2c2_pairing.py --task obstacle --out ../sweeps/bench_vlash
[--json docs/results/follow-ups/a2c2-pairing-obstacle.json]`` (the ``rtc bench`` cache of the task's
policy and data in ``--out``: trained there first if missing, as ``rtc bench`` would).

The head learns ``base_k + head(obs_{t+k}, base_k, k, d) ~ expert_{t+k}``, where ``base`` is a
chunk the policy samples at the expert's observation ``t`` and ``expert`` is that episode's
recorded actions. On a task whose expert picks a mode per episode (obstacle: above or below),
an independent policy sample picks the other mode about half the time before the decision is
visible, so the regression target is the *mean* of the modes: the head learns to pull every
chunk towards the middle, the failure temporal ensembling has. The script trains heads on the
same data with three pairings and measures closed-loop solve rate against naive at every d:

- ``one sample`` (the reference's pairing, ``base_samples = 1``): one policy sample per transition;
- ``nearest of M`` (``rtc bench``'s, ``base_samples = M``): M samples per transition, the one
  nearest the recorded expert chunk kept, so the pair agrees on the mode and the head learns what
  staleness gets wrong within it;
- ``reference size``: one sample, the reference implementation's head and budget
  (htrbao/a2c2-kinetix ``src/train_residual.py``: width 512, lr 1e-4, weight decay 1e-3, 16 epochs).

It prints a table and writes the rows (solve rates with paired differences against naive, 95%
intervals, and the mean squared distance of the training pairs) as JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from rtc.bench import pipeline
from rtc.bench.claims import paired
from rtc.bench.engine import make_rollout_fn
from rtc.bench.presets import CPU
from rtc.dev.timing import add_json_argument, write_json
from rtc.jax import sample_flow
from rtc.methods import GUIDANCE_LIMIT
from rtc.models import as_velocity_fn, bind
from rtc.models.correction import CorrectionConfig, as_correction_fn
from rtc.tasks import get_task
from rtc.training.correction import CorrectionTrainConfig, base_chunks, matched_base_chunks, train_correction


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="obstacle")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--samples", type=int, default=8, help="M, policy samples per transition")
    parser.add_argument("--rollouts", type=int, default=512)
    add_json_argument(parser)
    args = parser.parse_args()

    task = get_task(args.task)
    cfg = pipeline.budgeted(dataclasses.replace(CPU, tasks=(task.name,)), task, args.out, False, print)
    strong, _ = pipeline.policy_for(cfg, task, args.out, False, print)
    data = pipeline.demonstrations(cfg, task, args.out, print, False)
    apply, params = as_velocity_fn(strong)
    shape = (cfg.horizon, task.action_dim)

    @jax.jit
    def sample(obs: jax.Array, key: jax.Array) -> jax.Array:
        noise = jax.random.normal(key, (obs.shape[0], *shape))
        return sample_flow(bind(apply, params), obs, noise, cfg.num_flow_steps)

    t0 = time.perf_counter()
    one = base_chunks(sample, data.obs)  # draw 0, which the nearest-of-M pairing starts from too
    matched = matched_base_chunks(sample, data, args.samples)
    print(f"{args.samples} policy samples per transition in {time.perf_counter() - t0:.0f}s")
    stats = (np.asarray(strong.obs_mean[...]), np.asarray(strong.obs_std[...]))
    reference = CorrectionTrainConfig(
        head=CorrectionConfig(width=512, depth=2), learning_rate=1e-4, weight_decay=1e-3, batch_size=512
    )
    steps_16_epochs = 16 * (len(data.obs) // reference.batch_size)
    pairings = {
        "one sample": (one, cfg.correction),
        f"nearest of {args.samples}": (matched, cfg.correction),
        "reference size": (one, dataclasses.replace(reference, steps=steps_16_epochs)),
    }
    key = jax.random.key(cfg.seed + 7)
    naive = make_rollout_fn(task, apply, "naive", cfg.horizon, task.action_dim, args.rollouts)
    baseline = {d: np.asarray(naive(params, params, key, d, max(1, d), GUIDANCE_LIMIT, 5).success) for d in cfg.delays}
    rows = []
    for name, (base, train_cfg) in pairings.items():
        pair_mse = float(np.mean(np.sum((base - data.chunks) ** 2, axis=-1)))
        t0 = time.perf_counter()
        result = train_correction(data, base, cfg.horizon, max(cfg.delays), train_cfg, stats, progress=False)
        head_apply, head_params = as_correction_fn(result.head)
        fn = make_rollout_fn(task, apply, "a2c2", cfg.horizon, task.action_dim, args.rollouts, correction=head_apply)
        for d in cfg.delays:
            success = np.asarray(fn(params, params, key, d, max(1, d), GUIDANCE_LIMIT, 5, head_params).success)
            e = paired([success.astype(float) - baseline[d].astype(float)])
            diff, lo, hi = e.mean, e.low, e.high
            rows.append(
                {
                    "pairing": name,
                    "d": d,
                    "a2c2": float(success.mean()),
                    "naive": float(baseline[d].mean()),
                    "a2c2_minus_naive": diff,
                    "ci95": [lo, hi],
                    "pair_mse": pair_mse,
                    "held_out_uncorrected": result.base_val_loss,
                    "held_out_best": min(result.val_losses),
                    "train_s": time.perf_counter() - t0,
                }
            )
            print(f"{name:<16} d={d}  a2c2 {success.mean():.3f}  naive {baseline[d].mean():.3f}  diff {e}")
    written = write_json(args.json, "a2c2_pairing", rows, task=task.name, rollouts=args.rollouts, samples=args.samples)
    if written is not None:
        print(f"wrote {written}")


if __name__ == "__main__":
    main()
