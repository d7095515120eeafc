"""Exact RTC against the official implementation: the same network, the same noise, ms per chunk.

Run: ``.venv/bin/python benchmarks/official_rtc_speed.py --official PATH [--batches 1 64 2048]``
where ``PATH`` is a checkout of github.com/Physical-Intelligence/real-time-chunking-kinetix (its
``src/model.py`` is imported from there at run time; nothing of it is in this project).

The official ``FlowPolicy`` (its default sizes: channel 256, hidden 512, token hidden 64, 4
layers, H = 8) is built with random weights (the adaLN-zero layers perturbed, so the network
depends on time and observation), and the same weights are loaded into ``rtc.models.FlowMixer``
(the official token and channel MLPs have no biases: ours are set to zero). Both sample a chunk
with exact RTC from the same noise and previous chunk (n = 5, d = 1, s = 2, exp schedule, beta =
5: ``FlowPolicy.realtime_action`` against ``rtc.jax.sample_rtc``); the rows give the largest
difference between the two chunks and the median ms of each, timed alternately in one run
(``rtc.dev.timing.interleaved_ms``), with our time as a ratio of the official's. Plain sampling
(``FlowPolicy.action`` against ``sample_flow``) is timed the same way for reference.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path
from typing import Any

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np

from rtc.dev.timing import add_json_argument, interleaved_ms, write_json
from rtc.jax import sample_flow, sample_rtc
from rtc.methods import FLOW_STEPS, GUIDANCE_LIMIT
from rtc.models import FlowMixer, MixerConfig, as_velocity_fn, bind
from rtc.testing import perturb

OBS_DIM, ACTION_DIM = 679, 6  # a Kinetix level's observation and action sizes
D, S = 1, 2


def official_module(checkout: Path) -> Any:
    """The official ``src/model.py``, imported from ``checkout``."""
    path = checkout / "src" / "model.py"
    if not path.exists():
        raise SystemExit(f"--official: no src/model.py under {checkout} (a checkout of real-time-chunking-kinetix)")
    if importlib.util.find_spec("einops") is None:
        raise SystemExit("the official model imports einops: pip install einops")
    spec = importlib.util.spec_from_file_location("official_model", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["official_model"] = module
    spec.loader.exec_module(module)
    return module


def twins(official: Any) -> tuple[Any, Any, Any]:
    """``(official policy, our apply, our params)`` computing the same velocity field."""
    cfg = official.ModelConfig()

    class FlowPolicy(official.FlowPolicy, pytree=False):  # its plain list of blocks, under today's Flax
        pass

    theirs = FlowPolicy(obs_dim=OBS_DIM, action_dim=ACTION_DIM, config=cfg, rngs=nnx.Rngs(0))
    graphdef, state = nnx.split(theirs)
    state = perturb(state, seed=1, scale=0.05)
    theirs = nnx.merge(graphdef, state)
    ours = FlowMixer(
        OBS_DIM,
        ACTION_DIM,
        MixerConfig(
            channel_dim=cfg.channel_dim,
            channel_hidden_dim=cfg.channel_hidden_dim,
            token_hidden_dim=cfg.token_hidden_dim,
            num_layers=cfg.num_layers,
            horizon=cfg.action_chunk_size,
        ),
        rngs=nnx.Rngs(0),
    )

    def copy(dst: nnx.Linear, src: nnx.Linear) -> None:
        dst.kernel.set_value(src.kernel[...])
        dst.bias.set_value(src.bias[...] if src.bias is not None else jnp.zeros_like(dst.bias[...]))

    copy(ours.in_proj, theirs.in_proj)
    copy(ours.time1, theirs.time_mlp.layers[0])
    copy(ours.time2, theirs.time_mlp.layers[2])
    copy(ours.final_ada, theirs.final_adaln)
    copy(ours.out_proj, theirs.out_proj)
    for mine, block in zip(ours.blocks, theirs.mlp_stack, strict=True):
        copy(mine.token_in, block.token_mix_in)
        copy(mine.token_out, block.token_mix_out)
        copy(mine.channel_in, block.channel_mix_in)
        copy(mine.channel_out, block.channel_mix_out)
        mine.ada.kernel.set_value(jnp.concatenate([block.adaln_1.kernel[...], block.adaln_2.kernel[...]], axis=1))
        mine.ada.bias.set_value(jnp.concatenate([block.adaln_1.bias[...], block.adaln_2.bias[...]]))
    apply, params = as_velocity_fn(ours)
    return theirs, apply, params


def rows_for(official: Any, batches: list[int], repeats: int) -> list[dict[str, Any]]:
    theirs, apply, params = twins(official)
    horizon = theirs.action_chunk_size
    graphdef, state = nnx.split(theirs)

    def official_rtc(state, rng, obs, prev):
        return nnx.merge(graphdef, state).realtime_action(
            rng, obs, FLOW_STEPS, prev, D, horizon - S, "exp", GUIDANCE_LIMIT
        )

    def official_flow(state, rng, obs, prev):
        return nnx.merge(graphdef, state).action(rng, obs, FLOW_STEPS)

    def our_rtc(params, rng, obs, prev):
        noise = jax.random.normal(rng, (obs.shape[0], horizon, ACTION_DIM))
        return sample_rtc(bind(apply, params), obs, noise, prev, D, S, FLOW_STEPS, "exp", GUIDANCE_LIMIT)

    def our_flow(params, rng, obs, prev):
        noise = jax.random.normal(rng, (obs.shape[0], horizon, ACTION_DIM))
        return sample_flow(bind(apply, params), obs, noise, FLOW_STEPS)

    rows = []
    for batch in batches:
        rng = jax.random.key(3)
        obs = jax.random.normal(jax.random.key(4), (batch, OBS_DIM))
        prev = jax.random.normal(jax.random.key(5), (batch, horizon, ACTION_DIM))
        for name, theirs_fn, ours_fn in (("rtc", official_rtc, our_rtc), ("flow", official_flow, our_flow)):
            theirs_jit, ours_jit = jax.jit(theirs_fn), jax.jit(ours_fn)
            a = np.asarray(theirs_jit(state, rng, obs, prev))
            b = np.asarray(ours_jit(params, rng, obs, prev))
            official_ms, ours_ms = interleaved_ms(
                theirs_jit, (state, rng, obs, prev), ours_jit, (params, rng, obs, prev), repeats
            )
            rows.append(
                {
                    "sampler": name,
                    "batch": batch,
                    "official_ms": official_ms,
                    "ours_ms": ours_ms,
                    "ratio": ours_ms / official_ms,
                    "max_abs_diff": float(np.max(np.abs(a - b))),
                    "max_abs_value": float(np.max(np.abs(a))),
                }
            )
            print(
                f"{name:5s} B={batch:5d}  official {official_ms:9.2f} ms  ours {ours_ms:9.2f} ms  "
                f"ratio {ours_ms / official_ms:.3f}  max |diff| {rows[-1]['max_abs_diff']:.2e}",
                flush=True,
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--official", type=Path, required=True, help="a checkout of real-time-chunking-kinetix")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 2048])
    parser.add_argument("--repeats", type=int, default=20)
    add_json_argument(parser)
    args = parser.parse_args()
    rows = rows_for(official_module(args.official), args.batches, args.repeats)
    write_json(
        args.json,
        "official_rtc_speed",
        rows,
        batches=args.batches,
        repeats=args.repeats,
        obs_dim=OBS_DIM,
        action_dim=ACTION_DIM,
        d=D,
        s=S,
        n=FLOW_STEPS,
        load_average=os.getloadavg()[0],  # other work on the machine while it ran (the ratios are interleaved)
    )


if __name__ == "__main__":
    main()
