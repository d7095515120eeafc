"""The task helpers: a stochastic expert measured closed loop draws a fresh sample every step."""

import dataclasses

import jax
import jax.numpy as jnp

from rtc.tasks.base import expert_solve_rate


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
