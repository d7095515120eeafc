"""Flow sampling with and without real-time chunking, in JAX (paper sections 4.2-4.5).

Time convention everywhere: tau = 0 is noise, tau = 1 is data, Euler steps of 1/n at
tau = 0, 1/n, ..., (n-1)/n. A velocity field is any callable ``velocity_fn(obs, x_t, t) -> v``:
``obs`` a pytree batched on axis 0, ``x_t`` and ``v`` ``[batch, horizon, action_dim]``, ``t``
``[batch]`` (float32), or a ``rtc.jax.times.TokenTimes`` for a field that declares
``accepts_token_times`` (the Mixer: its time conditioning then runs once per step, not once per
example). Batch elements must be independent (no batch-norm across the batch): the
guidance VJP is taken over the whole batch at once, which equals the per-example VJP exactly then.

All samplers are pure and ``jax.jit``-able; ``inference_delay``, ``execution_horizon``,
``num_steps`` and ``max_guidance_weight`` may be Python values or traced scalars (a traced
``num_steps`` turns the loop into a ``while_loop``: fine for sampling, not differentiable).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from rtc.jax.remat import guided_vjp
from rtc.jax.times import GridStep, accepts_token_times, grid_time, shared_time
from rtc.masks import Schedule, check_schedule, guidance_weight, prefix_weights
from rtc.methods import GUIDANCE_LIMIT, Jacobian, check_jacobian
from rtc.validation import (
    check_chunk_args,
    check_chunk_ndim,
    check_guidance_weight,
    check_num_steps,
    check_shape,
    concrete_int,
)

VelocityFn = Callable[[Any, jax.Array, jax.Array], jax.Array]
# update(x, i, tau, dt) -> x at tau + dt, for Euler step i at tau = grid_time(i, n)
EulerUpdate = Callable[[jax.Array, jax.Array, jax.Array, jax.Array], jax.Array]
# field(x, i, tau) -> v: a velocity field at one observation, evaluated at Euler step i (``on_grid``)
StepField = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]


def velocity(velocity_fn: VelocityFn, obs: Any, x: jax.Array, tau: jax.Array) -> jax.Array:
    """Call the field at a scalar flow time, broadcast to ``t: [batch]`` (or, for a field that
    accepts them, one ``TokenTimes`` value shared by the batch: ``rtc.jax.times``), and check its output."""
    if accepts_token_times(velocity_fn):
        t = shared_time(tau, x.shape[1])
    else:
        t = jnp.full((x.shape[0],), tau, dtype=jnp.float32)
    return checked_velocity(velocity_fn(obs, x, t), x)


def checked_velocity(v: jax.Array, x: jax.Array) -> jax.Array:
    """A field's output ``v`` for ``x_t``: refused unless shaped like it, cast to its dtype."""
    if tuple(v.shape) != tuple(x.shape):
        raise ValueError(
            f"velocity_fn must return an array shaped like x_t {tuple(x.shape)} "
            f"[batch, horizon, action_dim], got {tuple(v.shape)}"
        )
    return v.astype(x.dtype)


def on_grid(velocity_fn: VelocityFn, obs: Any, num_steps: Any) -> StepField:
    """``velocity_fn`` at ``obs`` as a function of the Euler step: ``field(x, i, tau)``.

    A field that offers ``on_grid`` (``rtc.jax.times``; the Mixer) conditions on the observation
    and on every grid time once, here, before the loop, when ``num_steps`` is concrete; any other
    field (or a traced ``num_steps``, whose grid has no static size) is called at ``tau`` each step.
    """
    n = concrete_int(num_steps)
    grid = getattr(velocity_fn, "on_grid", None)
    if grid is None or n is None:
        return lambda x, i, tau: velocity(velocity_fn, obs, x, tau)
    step: GridStep = grid(obs, grid_time(jnp.arange(n), n))
    return lambda x, i, tau: checked_velocity(step(x, i), x)


def integrate(update: EulerUpdate, noise: jax.Array, num_steps: Any, start: Any = 0, stop: Any = None) -> jax.Array:
    """Run Euler updates ``start .. stop - 1`` (default: all ``num_steps``) of the grid tau = i / n,
    from ``noise``; ``update`` sees the step index, and tau and dt as float32 scalars."""
    dt = 1.0 / jnp.asarray(num_steps, dtype=jnp.float32)

    def body(i: jax.Array, x: jax.Array) -> jax.Array:
        return update(x, i, grid_time(i, num_steps), dt).astype(x.dtype)

    return jax.lax.fori_loop(start, num_steps if stop is None else stop, body, noise)


def _check_common(noise: jax.Array, num_steps: Any) -> None:
    check_chunk_ndim("noise", noise.shape)
    check_num_steps(num_steps)


def _check_guided(
    noise: jax.Array, prev_chunk: jax.Array, inference_delay: Any, execution_horizon: Any, num_steps: Any
) -> None:
    _check_common(noise, num_steps)
    check_shape("prev_chunk", prev_chunk.shape, noise.shape)
    check_chunk_args(inference_delay, execution_horizon, noise.shape[1])


def sample_flow(velocity_fn: VelocityFn, obs: Any, noise: jax.Array, num_steps: Any) -> jax.Array:
    """Plain Euler flow sampling: ``A <- A + v(obs, A, tau) / n``. Returns ``[batch, horizon, action_dim]``."""
    _check_common(noise, num_steps)
    field = on_grid(velocity_fn, obs, num_steps)

    def update(x: jax.Array, i: jax.Array, tau: jax.Array, dt: jax.Array) -> jax.Array:
        return x + dt * field(x, i, tau)

    return integrate(update, noise, num_steps)


def guided_velocity(
    velocity_fn: VelocityFn,
    obs: Any,
    x: jax.Array,
    tau: jax.Array,
    target: jax.Array,
    weights: jax.Array,
    max_guidance_weight: Any,
    jacobian: Jacobian = "vjp",
) -> jax.Array:
    """The paper's eq. (2): ``v + min(beta, (1-tau)/(tau r^2)) * ((Y - A1_hat) * W)^T dA1_hat/dA_tau``.

    ``A1_hat = A_tau + (1 - tau) v(A_tau)`` and the vector-Jacobian product goes through
    ``velocity_fn`` by reverse-mode autodiff. ``weights``: ``[horizon]``. Entries of ``target``
    where the weight is 0 are never read (they may be NaN: the runtime pads with anything).
    ``jacobian="identity"`` skips the backward pass and takes dA1_hat/dA_tau = I, so the
    correction is the weighted error itself (a cheaper shortcut; the benchmark measures its cost).
    """
    return _guided(
        lambda x_: velocity(velocity_fn, obs, x_, tau), x, tau, target, weights, max_guidance_weight, jacobian
    )


def _guided(
    field: Callable[[jax.Array], jax.Array],
    x: jax.Array,
    tau: jax.Array,
    target: jax.Array,
    weights: jax.Array,
    max_guidance_weight: Any,
    jacobian: Jacobian,
) -> jax.Array:
    """``guided_velocity`` for the field ``x -> v`` at one observation and flow time."""
    check_jacobian(jacobian)
    w = weights[None, :, None]
    if jacobian == "identity":
        v = field(x)
        error = jnp.where(w > 0, (target - (x + (1.0 - tau) * v)) * w, 0.0).astype(x.dtype)
        return v + guidance_weight(tau, max_guidance_weight, xp=jnp).astype(x.dtype) * error

    def denoise(x_: jax.Array) -> tuple[jax.Array, jax.Array]:
        v_ = field(x_)
        return x_ + (1.0 - tau) * v_, v_

    with guided_vjp():  # the field may rematerialise its blocks (rtc.jax.remat)
        x1_hat, vjp_fn, v = jax.vjp(denoise, x, has_aux=True)
    error = jnp.where(w > 0, (target - x1_hat) * w, 0.0).astype(x1_hat.dtype)
    (correction,) = vjp_fn(error)
    scale = guidance_weight(tau, max_guidance_weight, xp=jnp).astype(x.dtype)
    return v + scale * correction


def sample_rtc(
    velocity_fn: VelocityFn,
    obs: Any,
    noise: jax.Array,
    prev_chunk: jax.Array,
    inference_delay: Any,
    execution_horizon: Any,
    num_steps: Any,
    schedule: Schedule = "exp",
    max_guidance_weight: Any = GUIDANCE_LIMIT,
    jacobian: Jacobian = "vjp",
    guided_steps: int | None = None,
) -> jax.Array:
    """Real-time chunking (paper Algorithm 1, GUIDEDINFERENCE): inpaint the new chunk so that it
    continues ``prev_chunk``, with the soft mask of eq. (5) and guidance clipped at beta.

    Args:
        noise: ``[batch, horizon, action_dim]``, the initial A^0.
        prev_chunk: ``[batch, horizon, action_dim]``; ``prev_chunk[:, i]`` is the previous chunk's
            action planned for the same control step as the new chunk's index i (already shifted
            by what was executed). Entries at ``i >= H - s`` are ignored.
        inference_delay: d, the number of leading actions that will execute before the new chunk
            is ready (weight 1).
        execution_horizon: s; the last s actions of the chunk are free (weight 0).
        schedule: ``"exp"`` (paper), ``"linear"``, ``"hard"`` or ``"ones"`` (see ``prefix_weights``).
        max_guidance_weight: beta, the clip of the guidance weight (paper: 5).
        jacobian: ``"vjp"`` (the paper) or ``"identity"`` (see ``guided_velocity``).
        guided_steps: guide only the first k Euler steps, then sample plainly (None: every step).
    """
    _check_guided(noise, prev_chunk, inference_delay, execution_horizon, num_steps)
    if guided_steps is not None and guided_steps < 0:
        raise ValueError(f"guided_steps must be >= 0 (or None: every step), got {guided_steps}")
    check_schedule(schedule)
    check_guidance_weight(max_guidance_weight)
    weights = prefix_weights(inference_delay, execution_horizon, noise.shape[1], schedule, xp=jnp)
    target = prev_chunk.astype(noise.dtype)
    field = on_grid(velocity_fn, obs, num_steps)

    def update(x: jax.Array, i: jax.Array, tau: jax.Array, dt: jax.Array) -> jax.Array:
        v = _guided(lambda x_: field(x_, i, tau), x, tau, target, weights, max_guidance_weight, jacobian)
        return x + dt * v

    if guided_steps is None:
        return integrate(update, noise, num_steps)

    def plain(x: jax.Array, i: jax.Array, tau: jax.Array, dt: jax.Array) -> jax.Array:
        return x + dt * field(x, i, tau)

    k = jnp.minimum(guided_steps, num_steps)
    return integrate(plain, integrate(update, noise, num_steps, 0, k), num_steps, k)


def sample_inpaint(
    velocity_fn: VelocityFn,
    obs: Any,
    noise: jax.Array,
    prev_chunk: jax.Array,
    inference_delay: Any,
    execution_horizon: Any,
    num_steps: Any,
    schedule: Schedule = "hard",
) -> jax.Array:
    """Diffuser-style inpainting (Janner et al. 2022; paper appendix, Fig. 8 right).

    Before every Euler step the constrained actions are overwritten with the target noised to
    the current flow time along the same linear path as training, ``(1 - tau) noise + tau Y``,
    and the final chunk gets ``Y`` itself. No gradient, no guidance weight.

    Choice: the overwrite is a blend ``W * Y_tau + (1 - W) * A_tau`` with the mask W of
    ``prefix_weights``. The default ``"hard"`` schedule is Diffuser's exact overwrite of the
    first d actions; ``"exp"`` gives the soft-mask variant compared in the paper's figure.
    """
    _check_guided(noise, prev_chunk, inference_delay, execution_horizon, num_steps)
    check_schedule(schedule)
    w = prefix_weights(inference_delay, execution_horizon, noise.shape[1], schedule, xp=jnp)[None, :, None]
    w = w.astype(noise.dtype)
    target = jnp.where(w > 0, prev_chunk.astype(noise.dtype), 0.0)

    def overwrite(x: jax.Array, tau: jax.Array) -> jax.Array:
        y_tau = (1.0 - tau) * noise + tau * target
        return w * y_tau + (1.0 - w) * x

    field = on_grid(velocity_fn, obs, num_steps)

    def update(x: jax.Array, i: jax.Array, tau: jax.Array, dt: jax.Array) -> jax.Array:
        x = overwrite(x, tau)
        return x + dt * field(x, i, tau)

    return overwrite(integrate(update, noise, num_steps), jnp.float32(1.0)).astype(noise.dtype)
