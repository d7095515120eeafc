"""How a Kinetix episode ends, for saying *why* a level fails rather than only that it does.

A solve rate of 0 hides three different failures: the agent touches a red shape and dies early
(the engine's -1), it wanders until the 256-step time limit, or it approaches the goal and stops
short. ``OutcomeProbe`` runs a policy for one episode per environment and splits the first episode
ends into those cases, with the closest the goal shape came to the goal (the engine's ``distance``,
centre to centre) against where it started. The same numbers for random actions say how much of
that any policy gets for free.

The physics engine takes over a minute to compile on a CPU, so the probe compiles once: the
level's start state and the actor's parameters are arguments. The policy is always
``actor_mean(params, features) + scale * N(0, 1)`` (plus the task's execution noise): a PPO actor
at ``scale = 0`` is its mean action (what a shipped expert does), an all-zero actor at
``scale = 1`` is the random probe.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rtc.kinetix.env import MAX_STEPS, KinetixTask


class EpisodeOutcomes(NamedTuple):
    """Fractions of first episodes (summing to 1) and goal distances, over the probe's episodes."""

    solved: float  # GoalR at the end
    died: float  # ended before the time limit without the goal: a red shape (or a NaN state)
    timed_out: float  # reached the time limit without either
    start_distance: float  # mean goal distance after the first step
    closest: float  # mean over episodes of the closest goal distance before the end

    @property
    def approach(self) -> float:
        """The share of the start distance the typical episode closed: 1 - closest / start."""
        return 1.0 - self.closest / self.start_distance if self.start_distance > 0 else float("nan")


class OutcomeProbe:
    """``probe(start, actor, key, scale) -> EpisodeOutcomes`` for any level, one compilation.

    ``task``: any level's ``KinetixTask`` (only its engine, noise and feature layout are used);
    ``episodes``: how many first episodes per call, vmapped.
    """

    def __init__(self, task: KinetixTask, episodes: int = 64):
        if episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {episodes}")
        self.task, self.episodes = task, episodes
        self._run = jax.jit(jax.vmap(self._episode, in_axes=(None, None, None, 0)))

    def _episode(self, start: Any, actor: dict[str, Any], scale: jax.Array, key: jax.Array) -> tuple[jax.Array, ...]:
        from rtc.kinetix.ppo import actor_mean

        task = self.task
        k_reset, k_run = jax.random.split(key)
        state, _ = task.reset_from(start, k_reset)

        def body(c: tuple, kk: jax.Array) -> tuple[tuple, None]:
            s, alive, end_step, solved, first, closest = c
            k_act, k_step = jax.random.split(kk)
            action = actor_mean(actor, task.features(s)) + scale * jax.random.normal(k_act, (task.action_dim,))
            s2, _, _, done, success = task.transition(k_step, s, action)
            # last_distance is the step's goal distance, or -1 on the step that ends the episode
            dist = jnp.where(s2.last_distance >= 0, s2.last_distance, jnp.inf)
            closest = jnp.where(alive, jnp.minimum(closest, dist), closest)
            first = jnp.where(first < 0, s2.last_distance, first)
            ended = alive & done
            end_step = jnp.where(ended, s2.env.timestep, end_step)
            solved = solved | (ended & success)
            s = jax.tree.map(lambda old, new: jnp.where(alive, new, old), s, s2)
            return (s, alive & ~done, end_step, solved, first, closest), None

        init = (state, jnp.bool_(True), jnp.int32(MAX_STEPS), jnp.bool_(False), jnp.float32(-1.0), jnp.float32(jnp.inf))
        (_, _, end_step, solved, first, closest), _ = jax.lax.scan(body, init, jax.random.split(k_run, MAX_STEPS))
        return end_step, solved, first, closest

    def zero_actor(self, like: dict[str, Any]) -> dict[str, Any]:
        """``like`` with every actor layer zeroed: mean action 0, so the actions are pure noise."""
        return {**like, "actor": jax.tree.map(jnp.zeros_like, like["actor"])}

    def __call__(self, start: Any, actor: dict[str, Any], key: jax.Array, scale: float = 0.0) -> EpisodeOutcomes:
        keys = jax.random.split(key, self.episodes)
        start, actor = jax.tree.map(jnp.asarray, (start, actor))  # numpy leaves would be a second cache entry
        return classify(*(np.asarray(x) for x in self._run(start, actor, jnp.float32(scale), keys)))


def classify(end_step: np.ndarray, solved: np.ndarray, first: np.ndarray, closest: np.ndarray) -> EpisodeOutcomes:
    """Per episode ``[episodes]``: the timestep it ended at (``MAX_STEPS`` = the time limit), whether it
    was solved, the goal distance after the first step (-1: it ended there) and the closest distance
    before the end (inf: none)."""
    first = np.maximum(first, 0.0)
    died = ~solved & (end_step < MAX_STEPS)
    closest = np.where(np.isfinite(closest), closest, first)  # ended at once: no approach
    return EpisodeOutcomes(
        solved=float(solved.mean()),
        died=float(died.mean()),
        timed_out=float((~solved & ~died).mean()),
        start_distance=float(first.mean()),
        closest=float(closest.mean()),
    )
