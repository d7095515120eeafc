"""The paper's Kinetix environment on ``kinetix-env==3.0.2``, with the paper's engine semantics.

The paper's benchmark pinned a pre-1.0 Kinetix. ``kinetix-env`` 3.0.2 changed what one step
returns; ``paper_step`` re-creates the old semantics from 3.0.2's own physics engine and reward
function (``../shared/kinetix_reference/README.md`` lists the differences):

1. reward: the max over the ``frame_skip`` substeps (3.0.2: the first done substep's);
2. ``GoalR`` and ``distance``: the last substep's (3.0.2: the first done substep's);
3. no built-in dense reward (3.0.2 adds ``dense_reward_scale * -delta distance``);
4. done: any substep ended the episode (reward != 0), a NaN in the state, or the time limit.

``KinetixTask`` puts a level behind the benchmark's ``Task`` interface: symbolic observations
(679-D), 6-D continuous actions (4 motors in [-1, 1], 2 thrusters in [0, 1]), N(0, 0.1) noise on
every executed action, 256 steps; success is ``GoalR`` when the episode ends. Resets are
deterministic (each level has one start state), so the action noise is the only randomness.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp

from rtc.kinetix.levels import level_path

# The paper's static parameters (``Kinetix-Symbolic-Continuous-v1``).
STATIC_PARAMS = {
    "num_polygons": 12,
    "num_circles": 4,
    "num_joints": 6,
    "num_thrusters": 2,
    "num_motor_bindings": 4,
    "num_thruster_bindings": 2,
    "frame_skip": 2,
}
ACTION_NOISE = 0.1
MAX_STEPS = 256


def make_env() -> tuple[Any, Any, Any]:
    """``(env, env_params, static_params)``: symbolic observations, continuous actions, no auto-reset."""
    from kinetix.environment.env import make_kinetix_env
    from kinetix.environment.env_state import EnvParams, StaticEnvParams
    from kinetix.environment.spaces import ActionType, ObservationType

    static = StaticEnvParams(**STATIC_PARAMS)
    params = EnvParams(max_timesteps=MAX_STEPS)
    env = make_kinetix_env(ActionType.CONTINUOUS, ObservationType.SYMBOLIC_FLAT, None, params, static, auto_reset=False)
    return env, params, static


def paper_step(
    env: Any, params: Any, state: Any, action: jax.Array
) -> tuple[Any, jax.Array, jax.Array, jax.Array, dict]:
    """One control step with the old engine's semantics: ``(state, obs, reward, done, info)``."""
    processed = env.action_type.process_action(action, state, env.static_env_params)

    def substep(s: Any, _: None) -> tuple[Any, tuple[jax.Array, jax.Array, dict]]:
        s, manifolds = env.physics_engine.step(s, params, processed)
        reward, info = env.compute_reward_info(s, manifolds)
        return s, (reward, reward != 0, info)

    state, (rewards, dones, infos) = jax.lax.scan(substep, state, None, length=env.static_env_params.frame_skip)
    state = state.replace(timestep=state.timestep + 1)
    has_nan = jax.tree.reduce(jnp.logical_or, jax.tree.map(lambda x: jnp.isnan(x).any(), state), False)
    done = dones.any() | has_nan | (state.timestep >= params.max_timesteps)
    info = jax.tree.map(lambda x: x[-1], infos)
    return state, env.get_obs(state), rewards.max(), done, info


def load_level(level: str, levels_dir: str | os.PathLike[str] | None = None) -> Any:
    """A level file's start state (an ``EnvState`` pytree)."""
    from kinetix.util.saving import load_from_json_file

    state, static, _ = load_from_json_file(str(level_path(level, levels_dir)))
    expected = {k: getattr(static, k) for k in STATIC_PARAMS}
    if expected != STATIC_PARAMS:
        raise ValueError(f"level {level} was saved with static params {expected}, expected {STATIC_PARAMS}")
    return state


class KinetixTask:
    """One of the paper's levels as a benchmark ``Task`` (pure, jittable, unbatched functions)."""

    action_dim = 6
    max_steps = MAX_STEPS

    def __init__(
        self, level: str, levels_dir: str | os.PathLike[str] | None = None, action_noise: float = ACTION_NOISE
    ):
        if action_noise < 0:
            raise ValueError(f"action_noise must be >= 0, got {action_noise}")
        self.level, self.name, self.action_noise = level, f"kinetix-{level}", action_noise
        self.env, self.params, self.static = make_env()
        self.start = load_level(level, levels_dir)
        self.obs_dim = int(self.reset(jax.random.key(0))[1].shape[0])

    def reset(self, key: jax.Array) -> tuple[Any, jax.Array]:
        obs, state = self.env.reset_env(key, self.params, override_reset_state=self.start)
        return state, obs

    def step(self, key: jax.Array, state: Any, action: jax.Array) -> tuple[Any, jax.Array, jax.Array, jax.Array]:
        executed = action + self.action_noise * jax.random.normal(key, action.shape)
        state, obs, _, done, info = paper_step(self.env, self.params, state, executed)
        return state, obs, done, done & info["GoalR"]

    def expert(self, key: jax.Array, state: Any) -> jax.Array:
        raise NotImplementedError(
            f"{self.name}: Kinetix experts are RL policies (PPO), not scripted; the expert stage is not built yet"
        )
