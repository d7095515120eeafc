"""Shared fixtures: the Figure-2 obstacle scenario with a previous chunk committed to one mode."""

import dataclasses

import jax
import jax.numpy as jnp
import pytest

from rtc.analytic import obstacle_field


@dataclasses.dataclass(frozen=True)
class Scenario:
    field: object
    obs: jax.Array  # phase of the new chunk [batch]
    prev_chunk: jax.Array  # previous chunk, shifted to the new chunk's steps [batch, H, 2]
    prev_mode: int
    d: int
    s: int
    horizon: int


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    """The previous chunk (phase 4, mode 2: above, highest clearance) has run s = 5 steps; d = 3."""
    horizon, d, s, batch = 16, 3, 5, 256
    field = obstacle_field(horizon)
    prev_phase = jnp.full((batch,), 4.0)
    prev_full = field.means_fn(prev_phase)[:, 2]
    prev_full = prev_full + 0.05 * jax.random.normal(jax.random.key(1), prev_full.shape)
    shifted = jnp.concatenate([prev_full[:, s:], jnp.zeros_like(prev_full[:, :s])], axis=1)
    return Scenario(field, prev_phase + s, shifted, 2, d, s, horizon)
