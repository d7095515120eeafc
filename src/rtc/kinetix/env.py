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

import copy
import os
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from rtc.kinetix.levels import level_path, task_name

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
SHAPING_SCALE = 0.1  # dense reward per unit of distance closed, experts only (kinetix-env's own default scale)
# The experts' training-only dense rewards (``KinetixTask(shaping=...)``, PPO's ``--ppo-shaping``):
# "progress" pays SHAPING_SCALE per unit of goal distance closed (this project's first choice);
# "distance_penalty" is our reading of the paper's expert code (``distance_penalty``).
SHAPINGS = ("progress", "distance_penalty")
DISTANCE_SCALE = 6.0  # the paper code's divisor of the goal distance


def distance_penalty(distance: jax.Array, timestep: jax.Array, done: jax.Array, solved: jax.Array) -> jax.Array:
    """The paper expert code's dense reward, as we read it: every step costs
    ``distance / DISTANCE_SCALE / MAX_STEPS``, and an episode that ends unsolved before the time
    limit is charged that step's cost for each step it did not live (so dying early costs up to
    ``distance / DISTANCE_SCALE``, the most of any outcome). ``timestep`` counts the steps taken,
    this one included. ``progress`` pays for closing distance, which a level that kills the
    agent on its way (catcher_v3, trampoline) rewards as much as a careful approach."""
    per_step = jnp.nan_to_num(distance) / DISTANCE_SCALE / MAX_STEPS
    unlived = jnp.where(done & ~solved, jnp.maximum(MAX_STEPS - timestep, 0), 0)
    return -per_step * (1 + unlived)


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


def _checked_shaping(shaping: str) -> str:
    if shaping not in SHAPINGS:
        raise ValueError(f"shaping must be one of {SHAPINGS}, got {shaping!r}")
    return shaping


HISTORY = 4  # the experts see the last 4 observations and actions (the paper's section 5.1)
EXPERT_STREAM = 1  # folded into a step's key for a sampled expert action (``KinetixTask.expert``)


class KinetixState(NamedTuple):
    """The task's state: the engine's, the experts' history, and which expert drives this episode."""

    env: Any
    obs_hist: jax.Array  # [HISTORY, obs_dim], newest last
    act_hist: jax.Array  # [HISTORY, 6], the commanded actions, newest last
    last_distance: jax.Array  # for the training-only shaping reward
    expert: jax.Array  # index into the expert mixture, drawn at reset


class KinetixTask:
    """One of the paper's levels as a benchmark ``Task`` (pure, jittable, unbatched functions).

    ``expert_params``: the surviving PPO experts' actor parameters stacked on axis 0 (see
    ``rtc.kinetix.ppo``); each episode draws one of them at reset, so demonstrations are a mixture.
    ``expert_actions``: "mean" (the expert's mean action) or "sampled" (a draw of its Gaussian,
    with ``expert_std`` in place of the learned std where given: ``rtc.kinetix.protocol``);
    ``expert_clip``: that action clipped into ``action_bounds`` before anyone sees it.
    The flow policy sees only the current observation; the experts read their history from the
    state, as the scripted experts of the fast suite read their hidden decision.
    """

    action_dim = 6
    max_steps = MAX_STEPS
    # a level's episodes end anywhere from a few dozen steps to the time limit and the physics of
    # every episode still in a batch is most of a step: batches shrink as episodes end
    # (rtc.tasks.base.compacts; benchmarks/engine_compaction.py measures what it saves)
    compact_batches = True
    # what the engine clips to: motors in [-1, 1], then thrusters in [0, 1] (PPO's ``squash`` reads it)
    action_bounds = (
        (-1.0,) * STATIC_PARAMS["num_motor_bindings"] + (0.0,) * STATIC_PARAMS["num_thruster_bindings"],
        (1.0,) * (STATIC_PARAMS["num_motor_bindings"] + STATIC_PARAMS["num_thruster_bindings"]),
    )

    def __init__(
        self,
        level: str,
        levels_dir: str | os.PathLike[str] | None = None,
        action_noise: float = ACTION_NOISE,
        expert_params: Any = None,
        fingerprint: str = "",
        shaping: str = "progress",
        expert_actions: str = "mean",
        expert_std: float | None = None,
        expert_clip: bool = False,
    ):
        if action_noise < 0:
            raise ValueError(f"action_noise must be >= 0, got {action_noise}")
        if expert_actions not in ("mean", "sampled"):
            raise ValueError(f"expert_actions must be 'mean' or 'sampled', got {expert_actions!r}")
        self.expert_actions, self.expert_std, self.expert_clip = expert_actions, expert_std, expert_clip
        self.shaping = _checked_shaping(shaping)
        self.level, self.name, self.action_noise = level, task_name(level), action_noise
        self.expert_params = None if expert_params is None else jax.tree.map(jnp.asarray, expert_params)
        self.fingerprint = fingerprint
        self.num_experts = 0 if expert_params is None else int(jax.tree.leaves(expert_params)[0].shape[0])
        self.env, self.params, _ = make_env()
        self.start = load_level(level, levels_dir)
        self.obs_dim = int(self.env.get_obs(self.start).shape[0])
        self.feature_dim = HISTORY * (self.obs_dim + self.action_dim)

    def with_shaping(self, shaping: str) -> KinetixTask:
        """This level with another training reward (PPO's ``shaping``); all else shared."""
        other = copy.copy(self)
        other.shaping = _checked_shaping(shaping)
        return other

    def reset(self, key: jax.Array) -> tuple[KinetixState, jax.Array]:
        return self.reset_from(self.start, key)

    def reset_from(self, start: Any, key: jax.Array) -> tuple[KinetixState, jax.Array]:
        """``reset`` from another level's start state (every level shares the engine and shapes), so
        one compiled function can serve all twelve with the start as an argument."""
        k_reset, k_expert = jax.random.split(key)
        obs, env_state = self.env.reset_env(k_reset, self.params, override_reset_state=start)
        expert = jax.random.randint(k_expert, (), 0, max(self.num_experts, 1))
        hist = jnp.tile(obs[None], (HISTORY, 1))
        state = KinetixState(env_state, hist, jnp.zeros((HISTORY, self.action_dim)), jnp.float32(-1.0), expert)
        return state, obs

    def transition(
        self, key: jax.Array, state: KinetixState, action: jax.Array
    ) -> tuple[KinetixState, jax.Array, jax.Array, jax.Array, jax.Array]:
        """``(state, obs, shaped reward, done, success)``: the executed action is ``action`` plus
        N(0, action_noise^2). The shaped reward (experts' training only) adds the dense term named
        by ``shaping`` (``SHAPINGS``) to the sparse +1 / -1 of the engine."""
        executed = action + self.action_noise * jax.random.normal(key, action.shape)
        env_state, obs, reward, done, info = paper_step(self.env, self.params, state.env, executed)
        dist = info["distance"]
        if self.shaping == "progress":
            closed = jnp.where(state.last_distance < 0, 0.0, jnp.nan_to_num(state.last_distance - dist))
            dense = SHAPING_SCALE * closed
        else:
            dense = distance_penalty(dist, env_state.timestep, done, info["GoalR"])
        new = KinetixState(
            env_state,
            jnp.concatenate([state.obs_hist[1:], obs[None]]),
            jnp.concatenate([state.act_hist[1:], action[None]]),
            jnp.where(done, -1.0, dist),
            state.expert,
        )
        return new, obs, reward + dense, done, done & info["GoalR"]

    def step(
        self, key: jax.Array, state: KinetixState, action: jax.Array
    ) -> tuple[KinetixState, jax.Array, jax.Array, jax.Array]:
        state, obs, _, done, success = self.transition(key, state, action)
        return state, obs, done, success

    def features(self, state: KinetixState) -> jax.Array:
        """What the experts see: the last 4 observations and actions, ``[feature_dim]``."""
        return jnp.concatenate([state.obs_hist.reshape(-1), state.act_hist.reshape(-1)])

    def expert(self, key: jax.Array, state: KinetixState) -> jax.Array:
        """The drawn expert's action, its mean or a sample (``expert_actions``); the task adds the
        execution noise. Callers hand ``expert`` and ``step`` the same key, so the sample draws
        from a stream of its own: otherwise its noise and the execution noise would be equal."""
        if self.expert_params is None:
            raise NotImplementedError(
                f"{self.name}: no experts given; train them with `rtc kinetix train-expert` (PPO)"
            )
        from rtc.kinetix.ppo import actor_mean, sample_action

        params = jax.tree.map(lambda p: p[state.expert], self.expert_params)
        if self.expert_actions == "sampled":
            action = sample_action(
                params, self.features(state), jax.random.fold_in(key, EXPERT_STREAM), self.expert_std
            )
        else:
            action = actor_mean(params, self.features(state))
        return self.clip(action) if self.expert_clip else action

    def clip(self, action: jax.Array) -> jax.Array:
        """``action`` ``[..., 6]`` inside ``action_bounds``: the part of it the engine executes."""
        low, high = (jnp.asarray(b) for b in self.action_bounds)
        return jnp.clip(action, low, high)
