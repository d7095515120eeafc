"""RTC with a policy that acts in its own space: the prefix re-anchored, anchored at the old state, or not converted.

Run: ``.venv/bin/python benchmarks/action_space_anchoring.py [--json docs/results/follow-ups/action-space-anchoring.json]``

The policy of the cpu preset's size is trained on obstacle's expert data in a relative,
normalised action space (each force relative to the velocity the chunk was planned from, then
mean/std normalised over the data: ``rtc.action_space``, the space ``rtc bench --action-space
relative`` fits), so every chunk is read back to robot units at its own observation's velocity.
``rtc bench --action-space relative --anchor old`` (or ``none``) runs one anchoring through the
whole pipeline; this script runs the three side by side on one policy. The engine then runs RTC three ways (``anchor``): the
previous chunk's rest converted to the model's space at the new observation's state (the
contract), at the state its own chunk was planned from, and not converted at all; naive (no
prefix) is the reference. Paired over the same rollouts; 95% intervals.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

from rtc.action_space import ActionSpace
from rtc.bench.claims import paired
from rtc.bench.engine import make_rollout_fn
from rtc.bench.presets import CPU
from rtc.dev.timing import add_json_argument, write_json
from rtc.methods import GUIDANCE_LIMIT
from rtc.models import as_velocity_fn
from rtc.tasks import get_task
from rtc.training import collect, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rollouts", type=int, default=512)
    parser.add_argument("--steps", type=int, default=CPU.train.steps)
    add_json_argument(parser)
    args = parser.parse_args()

    task, h = get_task("obstacle"), CPU.horizon
    t0 = time.perf_counter()
    data = collect(task, jax.random.key(CPU.seed), h, CPU.transitions)
    # what `rtc bench --action-space relative` fits: each force relative to the velocity along it
    space = ActionSpace.fit(data.chunks, data.obs, task.action_state)
    model_data = dataclasses.replace(data, chunks=space.to_model(data.chunks, data.obs).astype(np.float32))
    cfg = dataclasses.replace(CPU.train, steps=args.steps)
    policy = train(model_data, task.obs_dim, task.action_dim, CPU.model, cfg, progress=False).model
    print(f"trained in the relative, normalised space in {time.perf_counter() - t0:.0f}s")
    apply, params = as_velocity_fn(policy)
    key = jax.random.key(CPU.seed + 11)
    common = {"action_space": space, "state_of": lambda obs: obs}

    def rollouts(method: str, anchor: str, d: int):
        fn = make_rollout_fn(task, apply, method, h, task.action_dim, args.rollouts, anchor=anchor, **common)
        return fn(params, params, key, d, max(1, d), GUIDANCE_LIMIT, CPU.num_flow_steps)

    rows = []
    for d in CPU.delays:
        out = {"naive": rollouts("naive", "new", d)} | {a: rollouts("rtc", a, d) for a in ("new", "old", "none")}
        success = {k: np.asarray(v.success, float) for k, v in out.items()}
        for name in ("new", "old", "none", "naive"):
            e = paired([success[name] - success["new"]])
            rows.append(
                {
                    "variant": name if name == "naive" else f"rtc, prefix anchored: {name}",
                    "d": d,
                    "success": float(success[name].mean()),
                    "minus_reanchored": e.mean,
                    "ci95": [e.low, e.high],
                    "jump_mean": float(np.mean(out[name].jump_mean)),
                }
            )
            print(f"d={d} {rows[-1]['variant']:<30} {success[name].mean():.3f}  vs re-anchored {e}")
    written = write_json(args.json, "action_space_anchoring", rows, rollouts=args.rollouts, steps=args.steps)
    if written is not None:
        print(f"wrote {written}")


if __name__ == "__main__":
    main()
