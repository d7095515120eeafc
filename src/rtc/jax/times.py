"""Flow times handed to a velocity field, and the factored form that makes them cheap.

The velocity-field contract (``rtc.jax.sampling``) hands ``t`` as ``[batch]`` (one time per
example) or, for training-time RTC, ``[batch, horizon]`` (one per token). Both repeat the same few
values: at a sampling step every example is at the same tau, and a training-time RTC token is at
either tau or 1. A model whose time conditioning is expensive (the Mixer's time MLP and adaLN
projections cost more than the rest of it at H = 8) can condition once per distinct value if it
is handed them factored: a ``TokenTimes``. A field opts in by saying ``accepts_token_times =
True`` (an attribute; ``with_token_times`` marks a closure); every other field keeps getting the
dense arrays, so no user field sees a type it does not expect.

A step of a sampler is at a grid time tau = i / n, known before the loop starts; a field whose
conditioning on the time and the observation does not depend on ``x_t`` (the Mixer's time MLP,
adaLN projections and observation path) can compute it for every grid time at once, before the
loop, if it offers ``on_grid(obs, taus [n]) -> step(x_t, i)`` (``with_token_times(fn, on_grid)``
marks a closure). Its results are those of the field at ``grid_time(i, n)``; the samplers use it
when ``n`` is concrete (``rtc.jax.sampling.on_grid``). At batch 1 the per-step conditioning was
about a quarter of a chunk's time (benchmarks/official_rtc_speed.py).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class TokenTimes(NamedTuple):
    """Per-token flow times in factored form: token j of example b is at ``values[b, index[b, j]]``
    (``values`` of batch size 1 is shared by the whole batch; ``index`` broadcasts likewise)."""

    values: jax.Array  # [batch or 1, K] float32, the distinct times
    index: jax.Array  # [batch or 1, horizon] int32 in [0, K)

    def dense(self, batch: int | None = None) -> jax.Array:
        """The same times as a ``[batch, horizon]`` array."""
        b = max(self.values.shape[0], self.index.shape[0], batch or 1)
        values = jnp.broadcast_to(self.values, (b, self.values.shape[1]))
        return jnp.take_along_axis(values, jnp.broadcast_to(self.index, (b, self.index.shape[1])), axis=1)


def shared_time(tau: Any, horizon: int) -> TokenTimes:
    """One flow time for every token of every example (a plain sampling step)."""
    return TokenTimes(jnp.asarray(tau, jnp.float32).reshape(1, 1), jnp.zeros((1, horizon), jnp.int32))


def grid_time(i: Any, num_steps: Any) -> jax.Array:
    """The flow time of Euler step ``i`` of ``num_steps``, float32, the one definition every sampler
    and ``on_grid`` table uses (so a table row is the very time the step would have passed)."""
    return jnp.asarray(i).astype(jnp.float32) * (1.0 / jnp.asarray(num_steps, jnp.float32))


GridStep = Callable[[jax.Array, jax.Array], jax.Array]  # step(x_t [B, H, A], i) -> v [B, H, A]
OnGrid = Callable[[Any, jax.Array], GridStep]  # on_grid(obs, taus [n]) -> step


class _TokenTimesField:
    """A velocity field marked as accepting ``TokenTimes`` (see ``with_token_times``)."""

    accepts_token_times = True

    def __init__(self, fn: Callable[..., jax.Array], on_grid: OnGrid | None = None) -> None:
        self.fn = fn
        if on_grid is not None:
            self.on_grid = on_grid

    def __call__(self, obs: Any, x_t: jax.Array, t: Any) -> jax.Array:
        return self.fn(obs, x_t, t)


def with_token_times(fn: Callable[..., jax.Array], on_grid: OnGrid | None = None) -> Callable[..., jax.Array]:
    """Mark ``fn`` (e.g. a closure around ``rtc.models.FlowMixer``) as accepting ``TokenTimes``,
    and, given ``on_grid``, as conditioning once per chunk on the sampler's grid (module doc)."""
    return _TokenTimesField(fn, on_grid)


def accepts_token_times(velocity_fn: Any) -> bool:
    return bool(getattr(velocity_fn, "accepts_token_times", False))


def times_for(velocity_fn: Any, times: TokenTimes, batch: int) -> Any:
    """What ``velocity_fn`` is handed: ``times`` itself if it accepts them, else ``[batch, horizon]``."""
    return times if accepts_token_times(velocity_fn) else times.dense(batch)
