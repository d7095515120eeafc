"""The task interface of the benchmark engine, shared by the fast suite and Kinetix.

A task is any object with ``obs_dim``, ``action_dim``, ``max_steps`` and three pure, jittable,
*unbatched* functions (the engine ``vmap``s them):

- ``reset(key) -> (state, obs)``
- ``step(key, state, action) -> (state, obs, done, success)``: applies the commanded action plus
  the task's Gaussian action noise (drawn from ``key``); ``done`` ends the episode, ``success``
  says whether it ended well;
- ``expert(key, state) -> action``: the scripted demonstrator (it may read hidden state, such as
  which way round it decided to go).

``state`` is any pytree. A user's own task plugs in by providing the same attributes.

Optionally, a robot model (what VLASH needs, ``rtc.jax.vlash``): ``robot_obs``, the indices of
the observation that are the robot's own state, and ``robot_step(obs, action) -> obs``, pure and
unbatched, that moves those entries one noise-free step under a commanded action and leaves the
rest (the environment, as last observed) as it is. A task without them cannot run ``vlash``.

Optionally, ``action_state``: per action dimension, the observation entry a *relative* action
space makes it relative to (or None: absolute), for ``rtc bench --action-space relative``
(``rtc.action_space``); a task without it runs only the robot's and the normalised spaces.

Optionally, ``compact_batches = True``: the engine and the expert collection drop finished
episodes from their batch as they end (``compacts``), which pays where a step's cost grows with
the batch and episodes end at very different times (Kinetix: a few dozen steps to the time limit);
the results are the same, at the price of one compilation per batch size.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np


class Task(Protocol):
    name: str
    obs_dim: int
    action_dim: int
    max_steps: int
    action_noise: float

    def reset(self, key: jax.Array) -> tuple[Any, jax.Array]: ...

    def step(self, key: jax.Array, state: Any, action: jax.Array) -> tuple[Any, jax.Array, jax.Array, jax.Array]: ...

    def expert(self, key: jax.Array, state: Any) -> jax.Array: ...


class RobotModel(Protocol):
    robot_obs: tuple[int, ...]

    def robot_step(self, obs: jax.Array, action: jax.Array) -> jax.Array: ...


def robot_model(task: Any) -> RobotModel:
    """``task`` itself when it has a robot model (module doc), else a clear error."""
    if not (hasattr(task, "robot_obs") and callable(getattr(task, "robot_step", None))):
        raise ValueError(
            f"method 'vlash' rolls the robot's state forward over the delay: task {getattr(task, 'name', task)!r} "
            "has no robot model (robot_obs and robot_step, rtc.tasks.base)"
        )
    dims = tuple(task.robot_obs)
    if not dims or any(not 0 <= i < task.obs_dim for i in dims):
        raise ValueError(f"robot_obs must be indices in [0, obs_dim = {task.obs_dim}), got {dims}")
    return task


def compacts(task: Any) -> bool:
    """Whether batches of ``task``'s episodes shrink as episodes end (``compact_batches``, module doc)."""
    return bool(getattr(task, "compact_batches", False))


COMPACT_EVERY = 8  # steps between a compacted run's checks of how many rollouts still run
COMPACT_MIN = 16  # the smallest batch a compacted run shrinks to


def compacted_size(size: int, running: int, devices: int = 1) -> int:
    """The batch a compacted run continues with when ``running`` of its ``size`` rollouts still
    run: ``size`` halved while the half still holds them (each size is one compilation of the
    segment program, so halving, not the exact count), never below ``COMPACT_MIN`` and always
    a multiple of ``devices``."""
    while size // 2 >= max(running, COMPACT_MIN) and (size // 2) % devices == 0:
        size //= 2
    return size


def kept_rows(done: np.ndarray, devices: int = 1) -> np.ndarray | None:
    """The positions a compacted batch keeps after a segment that left ``done`` ``[batch]``: the
    running rollouts first, padded with finished ones to ``compacted_size``; None where the batch
    stays as it is."""
    size = compacted_size(done.size, int((~done).sum()), devices)
    if size == done.size:
        return None
    return np.concatenate([np.flatnonzero(~done), np.flatnonzero(done)])[:size]


def take_rows(tree: Any, index: Any) -> Any:
    """Every leaf's rows ``index`` (its leading axis): a batch of episodes, compacted."""
    index = jnp.asarray(index)
    return jax.tree.map(lambda x: jnp.take(x, index, axis=0), tree)


def action_state_of(task: Any) -> tuple[int | None, ...]:
    """``task.action_state`` (module doc), checked against the task's dimensions; a clear error
    for a task without one."""
    index = getattr(task, "action_state", None)
    if index is None:
        raise ValueError(
            f"action_space 'relative' needs the observation entries the actions are relative to: task "
            f"{getattr(task, 'name', task)!r} has no action_state (rtc.tasks.base)"
        )
    if len(index) != task.action_dim or any(i is not None and not 0 <= i < task.obs_dim for i in index):
        raise ValueError(
            f"action_state must give, per action dimension ({task.action_dim}), an index in [0, obs_dim = "
            f"{task.obs_dim}) or None, got {index}"
        )
    return tuple(index)


def noisy(key: jax.Array, action: jax.Array, scale: float) -> jax.Array:
    """The executed force: the command clipped to [-1, 1], plus N(0, scale^2) noise."""
    return jnp.clip(action, -1.0, 1.0) + scale * jax.random.normal(key, action.shape)


def random_sign(key: jax.Array) -> jax.Array:
    return jnp.where(jax.random.bernoulli(key), 1.0, -1.0)


def noise_free(task: Task) -> Task:
    """The same task with ``action_noise = 0`` (a frozen dataclass is replaced, any other object copied)."""
    if dataclasses.is_dataclass(task) and not isinstance(task, type):
        return dataclasses.replace(task, action_noise=0.0)
    clean = copy.copy(task)
    clean.action_noise = 0.0
    return clean


def episode_keys(keys: jax.Array, max_steps: int) -> tuple[jax.Array, jax.Array]:
    """One key per episode ``[E]`` -> its reset keys ``[E]`` and step keys ``[T, E]`` (time first,
    for a scan over steps): the keys an episode stepped alone draws (``split(key)``, then the
    second half split into one key per step)."""
    split = jax.vmap(jax.random.split)(keys)  # [E, 2]
    steps = jax.vmap(lambda k: jax.random.split(k, max_steps))(split[:, 1])  # [E, T]
    return split[:, 0], jnp.swapaxes(steps, 0, 1)


def hold(ended: jax.Array, old: Any, new: Any) -> Any:
    """Per episode (leading axis): ``old`` where ``ended`` ``[E]``, else ``new``; any pytree."""
    return jax.tree.map(lambda o, n: jnp.where(ended.reshape((-1,) + (1,) * (n.ndim - 1)), o, n), old, new)


def expert_solve_rate(task: Task, key: jax.Array, episodes: int, replan_every: int = 1) -> float:
    """The expert's solve rate when it re-plans only every ``replan_every`` steps.

    In between it replays the actions it planned on a noise-free copy of the world, i.e. it runs
    open loop like a chunked policy with ``s = replan_every`` and no delay. ``replan_every = 1`` is
    the ordinary closed-loop expert; ``replan_every = H`` shows how much a task punishes executing
    a whole chunk blind (a task where that costs little does not need reactivity)."""
    if episodes < 1 or replan_every < 1:
        raise ValueError(f"episodes and replan_every must be >= 1, got {episodes} and {replan_every}")
    clean = noise_free(task)

    def plan(state: Any, key: jax.Array) -> jax.Array:
        # each plan draws from the step's own key: a stochastic expert (Kinetix's sampled actions)
        # given one fixed key would add the same sample to every step, a bias and not a spread
        def body(s: Any, k: jax.Array) -> tuple[Any, jax.Array]:
            a = task.expert(k, s)
            return clean.step(k, s, a)[0], a

        return jax.lax.scan(body, state, jax.random.split(key, replan_every))[1]

    def run(keys: jax.Array) -> jax.Array:
        # The episodes step together (scan over time, the task vmapped over episodes), so both
        # conds are real: the plan runs only every ``replan_every`` steps, and once every
        # episode has ended the rest of the time limit is skipped.
        reset_keys, step_keys = episode_keys(keys, task.max_steps)
        state, _ = jax.vmap(task.reset)(reset_keys)
        n = keys.shape[0]

        def act(c: Any, inp: tuple[jax.Array, jax.Array]) -> Any:
            s, done, succ, acts = c
            kk, i = inp
            acts = jax.lax.cond(i % replan_every == 0, lambda: jax.vmap(plan)(s, kk), lambda: acts)
            s2, _, d2, ok = jax.vmap(task.step)(kk, s, acts[:, i % replan_every])
            return hold(done, s, s2), done | d2, succ | (ok & ~done), acts

        def body(c: Any, inp: tuple[jax.Array, jax.Array]) -> tuple[Any, None]:
            return jax.lax.cond(jnp.all(c[1]), lambda c_, _i: c_, act, c, inp), None

        init = (state, jnp.zeros(n, bool), jnp.zeros(n, bool), jnp.zeros((n, replan_every, task.action_dim)))
        (_, _, succ, _), _ = jax.lax.scan(body, init, (step_keys, jnp.arange(task.max_steps)))
        return succ

    return float(jnp.mean(jax.jit(run)(jax.random.split(key, episodes))))
