"""Test helpers (no production code imports this): a PPO task with a known optimum and a way to
make an untrained model do something."""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


def perturb(params: Any, seed: int = 0, scale: float = 0.2) -> Any:
    """``params + scale * N(0, 1)`` leaf by leaf: a fresh adaLN-zero model is nearly constant in
    time and observation, so tests that need a model that *does something* perturb it first."""
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(seed), len(leaves))
    return jax.tree.unflatten(
        tree, [x + scale * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    )


def chunk_atol(desired: Any, steps: int, per_step: float = 2e-6) -> float:
    """The absolute tolerance for two implementations' chunks (JAX vs torch, batched vs per-example)
    after ``steps`` Euler steps: ``per_step * steps * max(1, max|desired|)``.

    Why not an element-wise ``rtol``: float32 rounding differs between backends and CPUs (the
    order of a reduction, fused multiply-adds, vector widths), each step's velocity and
    vector-Jacobian product mixes every element of the chunk, and the guidance weight (up to beta)
    amplifies what it mixes. So an element near 0 inherits the rounding of the chunk's largest
    values, and the error grows with the number of steps: the bound scales with both, not with
    each element's own size. ``per_step`` is the relative error allowed per step; fields whose
    conversion divides by a small number (a diffusion network's ``1 / sigma``) need a larger one.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    return per_step * steps * max(1.0, float(np.max(np.abs(np.asarray(desired)))))


class ReachState(NamedTuple):
    t: jax.Array
    goal: jax.Array


class Reach:
    """Each 8-step episode asks for a hidden goal action (shown in the features); reward
    ``-||a - goal||^2``, success ``||a - goal||^2 < 0.05`` at the end (``rtc.kinetix.ppo.PPOTask``)."""

    name, feature_dim, action_dim = "reach", 2, 2
    action_bounds = ((-1.0, -1.0), (1.0, 1.0))

    def reset(self, key: jax.Array) -> tuple[ReachState, jax.Array]:
        return ReachState(jnp.int32(0), jax.random.uniform(key, (2,), minval=-0.5, maxval=0.5)), jnp.zeros(2)

    def features(self, state: ReachState) -> jax.Array:
        return state.goal

    def transition(
        self, key: jax.Array, state: ReachState, action: jax.Array
    ) -> tuple[ReachState, jax.Array, jax.Array, jax.Array, jax.Array]:
        err = jnp.sum((action - state.goal) ** 2)
        done = state.t >= 7
        return ReachState(state.t + 1, state.goal), jnp.zeros(2), -err, done, done & (err < 0.05)


def small_sweep() -> Any:
    """The smoke preset's sweep cut to naive and rtc at its delays, one task, no extras: a whole
    ``rtc bench`` run in about a minute, for the tests that run it several ways (shards, Ray)."""
    from rtc.bench.presets import SMOKE

    return dataclasses.replace(
        SMOKE,
        methods=("naive", "rtc"),
        horizon_sweep_methods=(),
        schedule_methods=(),
        betas=(5.0,),
        control_tasks=(),
        measure_experts=False,
    )
