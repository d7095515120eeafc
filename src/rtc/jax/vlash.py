"""VLASH (Tang et al. 2025, arXiv 2512.01031): future-state-aware asynchronous chunking.

Under a delay of d steps the next chunk starts executing d steps after its observation was taken,
and the d actions in between are already committed (the frozen prefix). VLASH conditions the
policy on the robot's state *at the time the chunk will start*: the robot's part of the latest
observation rolled forward under the committed actions, the rest (the environment, a camera
image in the paper) left as it was seen. A policy trained with random offsets
(``rtc.training.offsets``) learns to use that input; with d = 0 the input is the observation
itself, so the method is the base policy's plain sampling.

Here the robot's state is rolled by the task's noise-free robot model (``rtc.tasks.base``); the
paper's robots command joint positions, where the rolled state is the last commanded action. The
chunk the policy returns starts at step d of the timeline the other methods use (index 0 = the
observation's step), so it is placed after the committed prefix: ``out[i] = prev[i]`` for
``i < d``, ``out[i] = new[i - d]`` after, and the new chunk's last d actions fall off the end
(never executed: ``s <= H - d``). The paper's action quantization (a speed-up) is not part of it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from rtc.jax.sampling import VelocityFn, sample_flow
from rtc.validation import check_chunk_ndim, check_num_steps, check_shape, concrete_int

RobotStep = Callable[[jax.Array, jax.Array], jax.Array]  # unbatched (obs [O], action [A]) -> obs [O]


def roll_forward(robot_step: RobotStep, obs: jax.Array, actions: jax.Array, delay: Any) -> jax.Array:
    """``obs [batch, obs_dim]`` after the first ``delay`` of ``actions [batch, H, action_dim]``
    under the robot model (``delay`` may be traced: every step runs, the ones past it are
    discarded; ``0 <= delay <= H``)."""
    step = jax.vmap(robot_step)

    def body(o: jax.Array, xs: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, None]:
        action, i = xs
        return jnp.where(i < delay, step(o, action), o), None

    h = actions.shape[1]
    return jax.lax.scan(body, obs, (jnp.swapaxes(actions, 0, 1), jnp.arange(h)))[0]


def after_prefix(new: jax.Array, prev_chunk: jax.Array, delay: Any) -> jax.Array:
    """``[batch, H, A]``: ``prev_chunk``'s first ``delay`` actions, then ``new`` from its start."""
    h = new.shape[1]
    i = jnp.arange(h)
    shifted = jnp.take(new, jnp.clip(i - delay, 0, h - 1), axis=1)
    return jnp.where((i < delay)[None, :, None], prev_chunk.astype(new.dtype), shifted)


def sample_vlash(
    velocity_fn: VelocityFn,
    forecast_obs: Any,
    noise: jax.Array,
    prev_chunk: jax.Array,
    inference_delay: Any,
    num_steps: Any,
) -> jax.Array:
    """One VLASH chunk ``[batch, H, A]`` from ``forecast_obs`` (the observation with the robot's
    part already rolled forward: ``roll_forward``, done where the control loop runs)."""
    check_chunk_ndim("noise", noise.shape)
    check_num_steps(num_steps)
    check_shape("prev_chunk", prev_chunk.shape, noise.shape)
    d = concrete_int(inference_delay)
    if d is not None and not 0 <= d <= noise.shape[1]:
        raise ValueError(f"inference_delay must satisfy 0 <= d <= horizon = {noise.shape[1]}, got {d}")
    new = sample_flow(velocity_fn, forecast_obs, noise, num_steps)
    return after_prefix(new, prev_chunk, inference_delay)
