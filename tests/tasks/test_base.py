"""The task helpers: a stochastic expert measured closed loop draws a fresh sample every step."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from rtc.tasks.base import COMPACT_MIN, compacted_size, expert_solve_rate, kept_rows


@dataclasses.dataclass(frozen=True)
class RandomWalk:
    """The expert's action is a fresh N(0, 1) draw; an episode is solved if the walk stays inside
    +-6 for 25 steps: about 0.61 for fresh draws, about 0.19 for one draw repeated every step."""

    name: str = "random-walk"
    obs_dim: int = 1
    action_dim: int = 1
    max_steps: int = 25
    action_noise: float = 0.0

    def reset(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        return jnp.zeros(2), jnp.zeros(1)  # [position, time]

    def step(self, key, state, action):
        pos, t = state[0] + action[0], state[1] + 1
        out = jnp.abs(pos) > 6.0
        return jnp.stack([pos, t]), pos[None], out | (t >= self.max_steps), ~out & (t >= self.max_steps)

    def expert(self, key: jax.Array, state: jax.Array) -> jax.Array:
        return jax.random.normal(key, (1,))


def test_a_stochastic_expert_draws_a_fresh_sample_at_every_step():
    rate = expert_solve_rate(RandomWalk(), jax.random.key(0), 2000, 1)
    assert 0.55 < rate < 0.68  # one fixed key for every plan repeats one draw: 0.0 here


def test_compacted_size_halves_the_batch_while_the_half_holds_the_running_rollouts():
    assert compacted_size(512, 300) == 512
    assert compacted_size(512, 256) == 256
    assert compacted_size(512, 57) == 64
    assert compacted_size(512, 0) == COMPACT_MIN == 16
    assert compacted_size(48, 5, devices=3) == 24  # 12 would be below the smallest batch
    assert compacted_size(40, 3, devices=4) == 20  # 10 is not a multiple of the 4 devices


def test_kept_rows_puts_the_running_rollouts_first_and_pads_with_finished_ones():
    done = np.array([True, False, True, True] * 16)  # 16 of 64 still running
    keep = kept_rows(done)
    assert keep is not None and len(keep) == 16
    np.testing.assert_array_equal(keep, np.flatnonzero(~done))
    done[:3] = False  # 18 running: the batch halves to 32, the running 18 first, then 14 finished ones
    keep = kept_rows(done)
    assert len(keep) == 32 and set(keep[:18]) == set(np.flatnonzero(~done)) and done[keep[18:]].all()
    assert kept_rows(np.zeros(64, bool)) is None  # all running: the batch stays
