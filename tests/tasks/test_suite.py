"""Each task of the fast suite: jittable, vmappable, the expert solves it, noise punishes open loop."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.tasks import SUITE, get_task
from rtc.training import collect


def _solve_rate(task, key, n, replan_every):
    """The expert re-planning every `replan_every` steps: in between it replays the actions it
    planned on a noise-free copy of the world (open loop), as a chunked policy with s = replan_every."""
    clean = dataclasses.replace(task, action_noise=0.0)

    def plan(state):
        def body(s, _):
            a = task.expert(None, s)
            return clean.step(jax.random.key(0), s, a)[0], a

        return jax.lax.scan(body, state, None, length=replan_every)[1]

    def episode(k):
        k0, k1 = jax.random.split(k)
        state, _ = task.reset(k0)

        def body(c, inp):
            s, done, succ, acts = c
            kk, i = inp
            acts = jax.lax.cond(i % replan_every == 0, lambda: plan(s), lambda: acts)
            s2, _, d2, ok = task.step(kk, s, acts[i % replan_every])
            s = jax.tree.map(lambda x, y: jnp.where(done, x, y), s, s2)
            return (s, done | d2, succ | (ok & ~done), acts), None

        init = (state, jnp.bool_(False), jnp.bool_(False), jnp.zeros((replan_every, task.action_dim)))
        (_, _, succ, _), _ = jax.lax.scan(
            body, init, (jax.random.split(k1, task.max_steps), jnp.arange(task.max_steps))
        )
        return succ

    return float(jnp.mean(jax.jit(jax.vmap(episode))(jax.random.split(key, n))))


# measured with 1000 episodes (seed 0): clean expert 1.0 everywhere; noisy closed loop
# obstacle 0.93, catch 1.0, swingup 0.98; open loop H = 8: 0.62, 0.79, 0.78
@pytest.mark.parametrize("name", sorted(SUITE))
def test_expert_solves_and_open_loop_suffers_under_noise(name):
    task = get_task(name)
    key = jax.random.key(0)
    assert _solve_rate(dataclasses.replace(task, action_noise=0.0), key, 200, 1) >= 0.98
    closed = _solve_rate(task, key, 400, 1)
    open_loop = _solve_rate(task, key, 400, 8)
    assert closed >= 0.85
    assert open_loop < closed - 0.1, (closed, open_loop)


@pytest.mark.parametrize("name", sorted(SUITE))
def test_expert_is_multimodal(name):
    """Two experts started from the same state but with their hidden choice flipped act differently."""
    task = get_task(name)
    states, _ = jax.vmap(task.reset)(jax.random.split(jax.random.key(1), 64))
    field = {"obstacle": "side", "catch": "target", "swingup": "first_push"}[name]
    choice = getattr(states, field)
    flipped = states._replace(**{field: (1 - choice) if name == "catch" else -choice})

    def run(s):
        def body(s, k):
            a = task.expert(k, s)
            return task.step(k, s, a)[0], a

        return jax.lax.scan(body, s, jax.random.split(jax.random.key(2), task.max_steps // 2))[1]

    a, b = jax.vmap(run)(states), jax.vmap(run)(flipped)
    gap = jnp.mean(jnp.abs(a - b))
    assert float(gap) > 0.1


def test_collect_builds_chunks_from_the_next_actions():
    task = get_task("catch")
    data = collect(task, jax.random.key(0), 8, horizon=8)
    assert data.obs.shape[1] == task.obs_dim and data.chunks.shape[1:] == (8, 1)
    assert 0.0 <= data.expert_success <= 1.0
    # consecutive rows of an episode: chunk[t+1][:-1] == chunk[t][1:]
    np.testing.assert_allclose(data.chunks[1, :-1], data.chunks[0, 1:])


def test_unknown_task():
    with pytest.raises(ValueError, match="task must be one of"):
        get_task("pong")
