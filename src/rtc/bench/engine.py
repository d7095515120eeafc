"""The vectorised evaluation engine: the paper's simulated-delay protocol for every method, in JAX.

One jitted function per (task, method) runs ``num_rollouts`` episodes at once: ``lax.scan`` over
control steps, the task ``vmap``ped over rollouts, the policy batched over rollouts. All timing
(when an inference starts, when its chunk lands) is shared by the rollouts, so it is computed on
unbatched scalars and the inference sits behind a real ``lax.cond``: it runs only at the steps
where it starts. ``d``, ``s``, beta and the number of flow steps are traced: a sweep compiles once
per method, not once per cell.

The protocol is the runtime's (``rtc.runtime.simulate`` gives the same executed actions on the same
keys: tested on every method): the first chunk is computed at step 0 with no delay; then an
inference starts every ``s`` steps from step ``s`` (``te_dense``: every ``max(d, 1)`` steps from
step 1, as the runtime starts the next one as soon as the last has landed), conditioned on that step's observation and on the
rest of the newest chunk, and lands ``d`` steps later. Chunks live in a ring buffer; the action at a
step is the newest landed chunk covering it (switching methods) or the weighted mean of all landed
chunks covering it (temporal ensembling, ACT weights oldest first). ``synchronous`` lands every
chunk at once but the world stands still for ``d`` control periods per inference: counted as
pauses, so its cost shows in throughput, not in the solve rate.

Noise: inference at step t draws from ``fold_in(policy_key, t)``, the environment step t from
``fold_in(env_key, t)`` split over rollouts.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.sharding import Mesh

from rtc.jax import sample_chunk, sample_flow
from rtc.methods import get_method
from rtc.sharding import check_divisible, split_leading
from rtc.tasks.base import Task

Apply = Callable[[Any, Any, jax.Array, jax.Array], jax.Array]  # (params, obs, x_t, t) -> v


class RolloutStats(NamedTuple):
    """Per rollout, ``[num_rollouts]`` each."""

    success: jax.Array
    elapsed: jax.Array  # control periods until the episode ended, pauses included
    pauses: jax.Array
    vel_max: jax.Array
    vel_rms: jax.Array
    acc_max: jax.Array
    acc_rms: jax.Array
    jerk_max: jax.Array
    jerk_rms: jax.Array
    jump_max: jax.Array  # ||executed - previous chunk's plan|| at the first step of each new chunk
    jump_mean: jax.Array


def shift_chunk(chunk: jax.Array, by: jax.Array) -> jax.Array:
    """``[N, H, A]`` -> the same chunk seen ``by`` steps later, padded by repeating its last action."""
    h = chunk.shape[1]
    idx = jnp.minimum(jnp.arange(h) + by, h - 1)
    return jnp.take(chunk, idx, axis=1)


def make_rollout_fn(
    task: Task,
    apply: Apply,
    method: str,
    horizon: int,
    action_dim: int,
    num_rollouts: int,
    bid_samples: int = 32,
    bid_mode_size: int = 3,
    ensemble_decay: float = 0.01,
    record_actions: bool = False,
    mesh: Mesh | None = None,
) -> Callable[..., Any]:
    """``fn(params, weak_params, key, d, s, beta, num_steps) -> RolloutStats`` (jitted); with
    ``record_actions`` it returns ``(stats, actions [T, N, A], running [T, N])`` instead.

    ``mesh``: split the rollouts over its devices (``rtc.sharding.batch_mesh``); the schedule
    scalars stay replicated."""
    spec = get_method(method)
    check_divisible("num_rollouts", num_rollouts, mesh)
    n, h, a, k_buf = num_rollouts, horizon, action_dim, horizon + 1
    synchronous, ensemble = spec.execution == "synchronous", spec.execution == "ensemble"

    def sample(
        params: Any, weak: Any, obs: Any, key: jax.Array, prev: jax.Array, d: Any, s: Any, beta: Any, steps: Any
    ) -> jax.Array:
        return sample_chunk(
            spec,
            lambda o, x, t: apply(params, o, x, t),
            obs,
            key,
            prev,
            d,
            s,
            steps,
            (n, h, a),
            max_guidance_weight=beta,
            bid_samples=bid_samples,
            bid_mode_size=bid_mode_size,
            weak_velocity_fn=lambda o, x, t: apply(weak, o, x, t),
        )

    def run(params: Any, weak: Any, key: jax.Array, d: Any, s: Any, beta: Any, num_steps: Any) -> RolloutStats:
        d = jnp.asarray(d, jnp.int32)
        every = jnp.maximum(d, 1) if spec.dense else jnp.asarray(s, jnp.int32)
        second = jnp.int32(1) if spec.dense else every  # the step of the inference after step 0's
        lands_after = jnp.int32(0) if synchronous else d
        k_reset, k_policy, k_env = jax.random.split(key, 3)
        state, obs = jax.vmap(task.reset)(jax.random.split(k_reset, n))
        first = sample_flow(
            lambda o, x, t: apply(params, o, x, t),
            obs,
            jax.random.normal(jax.random.fold_in(k_policy, 0), (n, h, a)),
            num_steps,
        )
        buf = jnp.zeros((n, k_buf, h, a)).at[:, 0].set(first)
        big = jnp.int32(1 << 30)
        starts = jnp.full((k_buf,), -big).at[0].set(0)
        lands = jnp.full((k_buf,), big).at[0].set(0)
        zeros = jnp.zeros(n)
        carry = dict(
            state=state, obs=obs, buf=buf, starts=starts, lands=lands, newest=jnp.int32(0), shown=jnp.int32(0),
            last=first[:, 0], hist=jnp.zeros((n, 3, a)), done=jnp.zeros(n, bool), success=jnp.zeros(n, bool),
            elapsed=zeros, pauses=zeros, vmax=jnp.zeros((n, 3)), vsq=jnp.zeros((n, 3)), vcount=jnp.zeros((n, 3)),
            jmax=zeros, jsum=zeros, jcount=zeros,
        )  # fmt: skip
        shared = ("starts", "lands", "newest", "shown")  # the schedule, one value for all rollouts

        def split(c: dict[str, Any]) -> dict[str, Any]:
            return c | split_leading({k: v for k, v in c.items() if k not in shared}, mesh)

        carry = split(carry)

        def infer(c: dict[str, Any], t: jax.Array) -> dict[str, Any]:
            prev = shift_chunk(c["buf"][:, c["newest"]], t - c["starts"][c["newest"]])
            new = sample(params, weak, c["obs"], jax.random.fold_in(k_policy, t), prev, d, every, beta, num_steps)
            slot = (c["newest"] + 1) % k_buf
            return c | dict(
                buf=c["buf"].at[:, slot].set(new),
                starts=c["starts"].at[slot].set(t),
                lands=c["lands"].at[slot].set(t + lands_after),
                newest=slot,
            )

        def step(c: dict[str, Any], t: jax.Array) -> tuple[dict[str, Any], None]:
            inferring = (t >= second) & ((t - second) % every == 0)
            # once every rollout has ended nothing can change a statistic: skip the model
            c = jax.lax.cond(inferring & ~jnp.all(c["done"]), infer, lambda c_, _t: c_, c, t)
            offset = t - c["starts"]  # [K]
            live = (offset >= 0) & (offset < h) & (c["lands"] <= t)
            at_t = jnp.take_along_axis(c["buf"], jnp.clip(offset, 0, h - 1)[None, :, None, None], axis=2)[
                :, :, 0
            ]  # [N, K, A]
            newest_live = jnp.argmax(jnp.where(live, c["starts"], -big))
            if ensemble:
                rank = jnp.argsort(jnp.argsort(jnp.where(live, c["starts"], big)))  # 0 = oldest live
                w = jnp.where(live, jnp.exp(-ensemble_decay * rank), 0.0)
                action = jnp.einsum("k,nka->na", w / jnp.maximum(w.sum(), 1e-12), at_t)
            else:
                action = at_t[:, newest_live]
            any_live = jnp.any(live)
            action = jnp.where(any_live, action, c["last"])
            shown = jnp.where(any_live, newest_live, c["shown"])
            switched = (shown != c["shown"]) & (t > 0)
            old_plan = at_t[:, c["shown"]]  # the old chunk's plan for t (its last action once it has run out)
            jump = jnp.linalg.norm(action - old_plan, axis=-1)
            running = ~c["done"]
            new_state, new_obs, ended, succeeded = jax.vmap(task.step)(
                jax.random.split(jax.random.fold_in(k_env, t), n), c["state"], action
            )
            keep = lambda old, new: jnp.where(running.reshape((n,) + (1,) * (new.ndim - 1)), new, old)  # noqa: E731
            hist = jnp.concatenate([action[:, None], c["hist"][:, :2]], axis=1)  # newest first
            diffs = jnp.stack([hist[:, 0] - hist[:, 1], hist[:, 0] - 2 * hist[:, 1] + hist[:, 2],
                               action - 3 * hist[:, 1] + 3 * hist[:, 2] - c["hist"][:, 2]], axis=1)  # fmt: skip
            norms = jnp.linalg.norm(diffs, axis=-1)  # [N, 3]
            valid = running[:, None] & (t >= jnp.arange(1, 4))[None]
            pause = jnp.where(inferring & synchronous, d, 0).astype(jnp.float32)
            c = c | dict(
                state=jax.tree.map(keep, c["state"], new_state), obs=keep(c["obs"], new_obs), last=action, shown=shown,
                hist=hist, done=c["done"] | ended, success=c["success"] | (succeeded & running),
                elapsed=c["elapsed"] + running * (1.0 + pause), pauses=c["pauses"] + running * pause,
                vmax=jnp.where(valid, jnp.maximum(c["vmax"], norms), c["vmax"]),
                vsq=c["vsq"] + valid * norms**2, vcount=c["vcount"] + valid,
                jmax=jnp.where(running & switched, jnp.maximum(c["jmax"], jump), c["jmax"]),
                jsum=c["jsum"] + (running & switched) * jump, jcount=c["jcount"] + (running & switched),
            )  # fmt: skip
            return split(c), (action, running) if record_actions else None

        c, trace = jax.lax.scan(step, carry, jnp.arange(task.max_steps))
        rms = jnp.sqrt(c["vsq"] / jnp.maximum(c["vcount"], 1))
        stats = RolloutStats(
            c["success"], c["elapsed"], c["pauses"],
            c["vmax"][:, 0], rms[:, 0], c["vmax"][:, 1], rms[:, 1], c["vmax"][:, 2], rms[:, 2],
            c["jmax"], c["jsum"] / jnp.maximum(c["jcount"], 1),
        )  # fmt: skip
        return (stats, *trace) if record_actions else stats

    return jax.jit(run)
