"""The Kinetix experts: PPO with the RPO variant (the paper's section 5.1), seeds vmapped.

Pure JAX: parameters are pytrees, one ``update`` is a jitted function of (params, optimiser state,
carry, key) for all seeds at once. The actor is a Gaussian over the 6-D action with a
state-independent log-std; RPO perturbs the mean by U(-alpha, alpha) when the update re-evaluates
log-probabilities, which keeps exploration alive. The observation is the task's expert features
(the last 4 observations and actions). Rewards are the engine's sparse +1 / -1 plus the task's
shaping term (``KinetixTask.transition``); success is ``GoalR`` at the episode end. Per seed the
parameters with the best training solve rate (over ``eval_window`` updates) are kept; seeds whose
best is under ``success_threshold`` are discarded by ``survivors``. Every ``snapshot_every``
updates the acting part of every seed's parameters is also kept with its training solve rate
(``ExpertResult.snapshots``): the paper's data protocol draws its demonstrators among those
(``rtc.kinetix.protocol``).

What cleanrl's and purejaxrl's continuous PPO do, each behind a ``PPOConfig`` switch so that a
learning curve can show what it is worth (observation normalisation and reward scaling each
*prevented* learning on hard_lunar_lander at this scale, so both are off by default; the curves are
in docs/notes/2026-12-17-kinetix-cpu-findings.md):

- ``obs_norm``: running mean / variance of the features (all environments, every rollout), inputs
  normalised and clipped to +-10. The statistics are *part of the parameters*
  (``params["obs_norm"]``, never trained: the loss reads them through ``stop_gradient``, so Adam's
  update for them is exactly 0), so every consumer of ``actor_mean`` -- data collection, the
  benchmark's expert, a saved expert -- applies the same normalisation without knowing about it.
  A rollout is collected and re-evaluated with the statistics of its start; they are updated
  after the epochs.
- ``reward_scaling``: rewards divided by the running standard deviation of the discounted return
  (gymnasium's ``NormalizeReward``: per-environment return, reset at episode end); only for the
  update, never for the reported returns.
- advantages normalised per minibatch (always on, as both references do);
- ``anneal_lr``: the learning rate decays linearly to 0 over all of ``total_steps``.
- early stop: a run ends once every seed's training solve rate has stayed at or above
  ``stop_solve_rate`` for ``stop_window`` consecutive updates (0 disables it).

And one switch from the paper's own expert code:

- ``squash``: the Gaussian is over a pre-squash action, and the task executes
  ``low + (high - low) * sigmoid(2 x)`` inside its ``action_bounds`` (= tanh on the motors' [-1, 1],
  a sigmoid on the thrusters' [0, 1], as the paper's code does). Without it the task clips an
  unbounded Gaussian, and where PPO finds no signal the clipped Gaussian widens (catapult's log-std
  went from -0.5 to +0.2 in 350 updates: bang-bang noise). The bounds are stored in the parameters
  (``params["squash"]``, no gradient reaches them), so ``actor_mean`` -- and so every consumer of an
  expert -- squashes exactly when the expert was trained squashed. PPO's probability ratio is taken
  on the pre-squash sample (the squash's Jacobian is the same in both densities and cancels).
- ``shaping``: which dense training reward the task adds (``KinetixTask``: ``SHAPINGS`` in
  ``rtc.kinetix.env``; "distance_penalty" is the paper code's); ``None`` keeps the task's own.
  Only PPO's rollouts see it: the benchmark, data collection and the solve rates never read a reward.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization
from jax.sharding import Mesh

from rtc.tasks.base import hold
from rtc.training.checkpoints import write_atomically
from rtc.utils.sharding import batch_mesh, check_divisible, put_leading, replicate, split_leading


class PPOTask(Protocol):
    """What PPO trains on (``rtc.kinetix.KinetixTask``; ``rtc.testing.Reach`` in tests): pure,
    unbatched, jittable functions. ``features`` is what the expert sees (it may read history the
    flow policy's observation lacks); ``transition`` also returns the (shaped) training reward.
    ``action_bounds`` (``(low, high)``, each ``[action_dim]``) is read only with ``squash``."""

    name: str
    feature_dim: int
    action_dim: int
    action_bounds: tuple[tuple[float, ...], tuple[float, ...]]

    def reset(self, key: jax.Array) -> tuple[Any, jax.Array]: ...

    def features(self, state: Any) -> jax.Array: ...

    def transition(
        self, key: jax.Array, state: Any, action: jax.Array
    ) -> tuple[Any, jax.Array, jax.Array, jax.Array, jax.Array]:
        """``(state, obs, reward, done, success)``."""
        ...


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    seeds: int = 1
    num_envs: int = 32
    rollout_steps: int = 128
    total_steps: int = 3_000_000  # per seed
    epochs: int = 4
    minibatches: int = 8
    learning_rate: float = 3e-4
    # The references' three extras, off by default: on hard_lunar_lander each of obs_norm and
    # reward_scaling alone kept PPO from learning where the run without them learned (module doc);
    # anneal_lr was not tried and stays off with them.
    anneal_lr: bool = False
    obs_norm: bool = False
    reward_scaling: bool = False
    gamma: float = 0.995
    gae_lambda: float = 0.9
    clip: float = 0.2
    rpo_alpha: float = 0.3
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5
    width: int = 256
    eval_window: int = 10  # updates over which the training solve rate is averaged
    success_threshold: float = 0.5  # seeds whose best solve rate is lower are discarded
    stop_solve_rate: float = 0.9  # early stop: every seed at or above this ...
    stop_window: int = 20  # ... for this many consecutive updates (0: never stop early)
    # instead: stop once this many seeds have a snapshot at or above ``stop_solve_rate`` (what the
    # paper's protocol draws its demonstrators among); a later switch
    stop_eligible: int | None = None
    seed: int = 0
    squash: bool = False  # bounded actions (module doc); a later switch, see LATER_SWITCHES
    shaping: str | None = None  # the task's training reward by name (module doc); None: its default

    @property
    def updates(self) -> int:
        return max(1, self.total_steps // (self.num_envs * self.rollout_steps))

    def __post_init__(self) -> None:
        if (self.num_envs * self.rollout_steps) % self.minibatches:
            raise ValueError(
                f"num_envs * rollout_steps ({self.num_envs * self.rollout_steps}) must divide into "
                f"{self.minibatches} minibatches"
            )
        if self.stop_window < 0:
            raise ValueError(f"stop_window must be >= 0 (0: no early stop), got {self.stop_window}")
        if self.stop_eligible is not None and not 1 <= self.stop_eligible <= self.seeds:
            raise ValueError(
                f"stop_eligible must be in [1, seeds = {self.seeds}] (None: the held rule), got {self.stop_eligible}"
            )


# Switches added after the first experts were shipped, with the value that is the behaviour from
# before they existed: a config's record leaves a switch out at that value, so the caches and the
# shipped experts of older configs keep their fingerprints.
LATER_SWITCHES: dict[str, Any] = {"squash": False, "shaping": None, "stop_eligible": None}


def config_record(cfg: PPOConfig) -> dict[str, Any]:
    """``dataclasses.asdict(cfg)`` without the ``LATER_SWITCHES`` at their old value: what the
    expert cache is keyed by and what a shipped expert records as its training config."""
    record = dataclasses.asdict(cfg)
    for name, old in LATER_SWITCHES.items():
        if record[name] == old:
            del record[name]
    return record


class RunningStats(NamedTuple):
    """Mean and variance of everything seen so far (Chan et al.'s parallel update)."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array

    @staticmethod
    def init(shape: tuple[int, ...]) -> RunningStats:
        # count 1e-4: the first batch sets the statistics almost alone (the references' choice)
        return RunningStats(jnp.zeros(shape), jnp.ones(shape), jnp.float32(1e-4))

    def update(self, batch: jax.Array) -> RunningStats:
        """Fold in ``batch`` ``[n, *shape]``."""
        n = batch.shape[0]
        b_mean, b_var = batch.mean(axis=0), batch.var(axis=0)
        total = self.count + n
        delta = b_mean - self.mean
        m2 = self.var * self.count + b_var * n + delta**2 * self.count * n / total
        return RunningStats(self.mean + delta * n / total, m2 / total, total)


OBS_CLIP = 10.0
OBS_MIN_VAR = 1e-8  # the references' epsilon; a larger floor keeps near-constant features from exploding


def normalize(stats: dict[str, jax.Array], features: jax.Array) -> jax.Array:
    """``features`` ``[..., F]`` standardised by ``params["obs_norm"]`` and clipped to +-10."""
    stats = jax.lax.stop_gradient(stats)
    z = (features - stats["mean"]) / jnp.sqrt(jnp.maximum(stats["var"], OBS_MIN_VAR))
    return jnp.clip(z, -OBS_CLIP, OBS_CLIP)


def _dense(key: jax.Array, n_in: int, n_out: int, scale: float) -> dict[str, jax.Array]:
    return {"w": jax.nn.initializers.orthogonal(scale)(key, (n_in, n_out)), "b": jnp.zeros(n_out)}


def init_params(
    key: jax.Array,
    feature_dim: int,
    action_dim: int,
    width: int,
    bounds: tuple[tuple[float, ...], tuple[float, ...]] | None = None,
) -> dict[str, Any]:
    """Separate actor and critic MLPs (two hidden layers of ``width``, tanh), orthogonal init, and
    the observation statistics (mean 0, variance 1: the identity until ``obs_norm`` updates them);
    with ``bounds`` (``(low, high)``) the actor's actions are squashed into them (``squash``)."""
    ks = jax.random.split(key, 6)
    sizes = [(feature_dim, width, np.sqrt(2)), (width, width, np.sqrt(2))]
    actor = [_dense(k, i, o, g) for k, (i, o, g) in zip(ks[:2], sizes, strict=True)]
    actor.append(_dense(ks[2], width, action_dim, 0.01))
    critic = [_dense(k, i, o, g) for k, (i, o, g) in zip(ks[3:5], sizes, strict=True)]
    critic.append(_dense(ks[5], width, 1, 1.0))
    stats = RunningStats.init((feature_dim,))._asdict()
    params = {"actor": actor, "critic": critic, "log_std": jnp.full(action_dim, -0.5, jnp.float32), "obs_norm": stats}
    if bounds is not None:
        low, high = (np.asarray(b, np.float32) for b in bounds)
        if low.shape != (action_dim,) or high.shape != (action_dim,) or not np.all(low < high):
            raise ValueError(f"bounds must be (low, high) of {action_dim} values each with low < high, got {bounds}")
        params["squash"] = {"low": jnp.asarray(low), "high": jnp.asarray(high)}
    return params


def _mlp(layers: list[dict[str, jax.Array]], x: jax.Array) -> jax.Array:
    for layer in layers[:-1]:
        x = jnp.tanh(x @ layer["w"] + layer["b"])
    return x @ layers[-1]["w"] + layers[-1]["b"]


def _actor_output(params: dict[str, Any], features: jax.Array) -> jax.Array:
    """The Gaussian's mean: the action itself, or its pre-squash value with ``squash``."""
    return _mlp(params["actor"], normalize(params["obs_norm"], features))


def squash(params: dict[str, Any], x: jax.Array) -> jax.Array:
    """``x`` ``[..., A]`` into the bounds stored in ``params`` (``low + (high - low) * sigmoid(2x)``:
    tanh for [-1, 1]); the identity for parameters trained without ``squash``."""
    if "squash" not in params:
        return x
    low, high = (jax.lax.stop_gradient(params["squash"][k]) for k in ("low", "high"))
    return low + (high - low) * jax.nn.sigmoid(2.0 * x)


def actor_mean(params: dict[str, Any], features: jax.Array) -> jax.Array:
    """The expert's action for raw ``features`` ``[..., F]`` (normalised and, for a squashed
    expert, squashed here: see the module doc)."""
    return squash(params, _actor_output(params, features))


def sample_action(params: dict[str, Any], features: jax.Array, key: jax.Array, std: float | None = None) -> jax.Array:
    """A draw of the expert's Gaussian for ``features`` ``[..., F]``, squashed like its mean:
    ``squash(mean + std * N(0, 1))`` with the learned ``exp(log_std)``, or ``std`` where given
    (the paper's ``action_sample_std``). What the paper's data script records as the action."""
    pre = _actor_output(params, features)
    if std is None:
        if "log_std" not in params:
            raise ValueError(
                "sampled actions with the learned std need the expert's log_std, which this expert lacks (experts "
                "shipped before it was kept): give a fixed action_sample_std"
            )
        scale = jnp.exp(params["log_std"])
    else:
        scale = jnp.float32(std)
    return squash(params, pre + scale * jax.random.normal(key, pre.shape))


def _value(params: dict[str, Any], features: jax.Array) -> jax.Array:
    return _mlp(params["critic"], normalize(params["obs_norm"], features))[..., 0]


def _log_prob(mean: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
    z = (action - mean) / jnp.exp(log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


class Rollout(NamedTuple):
    features: jax.Array  # [T, E, F], raw
    sample: jax.Array  # [T, E, A] the Gaussian's sample: the action, or its pre-squash value
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array
    success: jax.Array


class Carry(NamedTuple):
    """What one seed carries from update to update besides its parameters."""

    env: Any  # the task's state, [num_envs, ...]
    discounted: jax.Array  # [num_envs] running discounted return, for reward scaling
    reward_stats: RunningStats  # of ``discounted``
    episode_return: jax.Array  # [num_envs] unscaled return of the running episode


def _discounted_returns(cfg: PPOConfig, start: jax.Array, traj: Rollout) -> tuple[jax.Array, jax.Array]:
    """Per step the running discounted return (reset after an episode ends): ``(last, [T, E])``."""

    def step(acc: jax.Array, t: Rollout) -> tuple[jax.Array, jax.Array]:
        acc = acc * cfg.gamma + t.reward
        return acc * (1.0 - t.done), acc

    return jax.lax.scan(step, start, traj)


def squash_bounds(task: PPOTask, cfg: PPOConfig) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    """The bounds ``init_params`` squashes into: the task's with ``cfg.squash``, else ``None``."""
    if not cfg.squash:
        return None
    bounds = getattr(task, "action_bounds", None)
    if bounds is None:
        raise ValueError(f"squash=True needs the task's action_bounds (low, high); {task.name} has none")
    return bounds


def shaped(task: PPOTask, shaping: str | None) -> PPOTask:
    """``task`` with the training reward ``shaping`` (``None``: as it is). A task offers a choice of
    rewards through ``with_shaping(name)``; asking one without it is an error, not a no-op."""
    if shaping is None:
        return task
    with_shaping = getattr(task, "with_shaping", None)
    if with_shaping is None:
        raise ValueError(f"shaping={shaping!r}: task {task.name} has one reward of its own (use shaping=None)")
    return with_shaping(shaping)


def make_update(
    task: PPOTask, cfg: PPOConfig, env_mesh: Mesh | None = None
) -> tuple[Callable[..., Any], optax.GradientTransformation]:
    """``update(params, opt_state, carry, key) -> (params, opt_state, carry, metrics)`` for one seed.
    ``env_mesh``: keep the environments split over its devices through the rollout (``ppo_mesh``)."""
    task = shaped(task, cfg.shaping)
    n_batch = cfg.num_envs * cfg.rollout_steps
    lr: float | optax.Schedule = cfg.learning_rate
    if cfg.anneal_lr:
        lr = optax.linear_schedule(cfg.learning_rate, 0.0, cfg.updates * cfg.epochs * cfg.minibatches)
    tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr, eps=1e-5))

    def env_step(carry: tuple[Any, Any], key: jax.Array) -> tuple[tuple[Any, Any], Rollout]:
        params, state = carry
        k_act, k_step, k_reset = jax.random.split(key, 3)
        feats = jax.vmap(task.features)(state)
        mean, value = _actor_output(params, feats), _value(params, feats)
        sample = mean + jnp.exp(params["log_std"]) * jax.random.normal(k_act, mean.shape)
        action = squash(params, sample)
        new, _, reward, done, success = jax.vmap(task.transition)(jax.random.split(k_step, cfg.num_envs), state, action)
        fresh, _ = jax.vmap(task.reset)(jax.random.split(k_reset, cfg.num_envs))
        new = split_leading(hold(done, fresh, new), env_mesh)  # a fresh episode where one ended
        log_prob = _log_prob(mean, params["log_std"], sample)
        return (params, new), Rollout(feats, sample, log_prob, value, reward, done, success)

    def loss_fn(params: Any, batch: Rollout, advantages: jax.Array, returns: jax.Array, key: jax.Array) -> jax.Array:
        mean = _actor_output(params, batch.features)
        mean = mean + jax.random.uniform(key, mean.shape, minval=-cfg.rpo_alpha, maxval=cfg.rpo_alpha)  # RPO
        log_prob = _log_prob(mean, params["log_std"], batch.sample)
        ratio = jnp.exp(log_prob - batch.log_prob)
        adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8)  # per minibatch
        policy = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - cfg.clip, 1 + cfg.clip) * adv).mean()
        value = _value(params, batch.features)
        entropy = jnp.sum(params["log_std"] + 0.5 * jnp.log(2 * jnp.pi * jnp.e))
        return policy + cfg.vf_coef * jnp.mean((value - returns) ** 2) - cfg.ent_coef * entropy

    def update(
        params: Any, opt_state: Any, carry: Carry, key: jax.Array
    ) -> tuple[Any, Any, Carry, dict[str, jax.Array]]:
        k_roll, k_epochs = jax.random.split(key)
        (_, env), traj = jax.lax.scan(env_step, (params, carry.env), jax.random.split(k_roll, cfg.rollout_steps))
        last_value = _value(params, jax.vmap(task.features)(env))

        discounted, reward_stats, scaled = carry.discounted, carry.reward_stats, traj
        if cfg.reward_scaling:
            discounted, running = _discounted_returns(cfg, carry.discounted, traj)
            reward_stats = reward_stats.update(running.reshape(-1))
            scaled = traj._replace(reward=traj.reward / jnp.sqrt(reward_stats.var + 1e-8))

        def gae(acc: tuple[jax.Array, jax.Array], t: Rollout) -> tuple[tuple[jax.Array, jax.Array], jax.Array]:
            adv, next_value = acc
            not_done = 1.0 - t.done
            delta = t.reward + cfg.gamma * next_value * not_done - t.value
            adv = delta + cfg.gamma * cfg.gae_lambda * not_done * adv
            return (adv, t.value), adv

        _, advantages = jax.lax.scan(gae, (jnp.zeros_like(last_value), last_value), scaled, reverse=True)
        returns = advantages + traj.value
        flat = jax.tree.map(lambda x: x.reshape((n_batch, *x.shape[2:])), (scaled, advantages, returns))

        def epoch(c: Any, k: jax.Array) -> tuple[Any, None]:
            k_perm, k_rpo = jax.random.split(k)
            perm = jax.random.permutation(k_perm, n_batch).reshape(cfg.minibatches, -1)

            def minibatch(c: Any, xs: tuple[jax.Array, jax.Array]) -> tuple[Any, None]:
                p, o = c
                idx, kk = xs
                batch, adv, ret = jax.tree.map(lambda x: x[idx], flat)
                grads = jax.grad(loss_fn)(p, batch, adv, ret, kk)
                upd, o = tx.update(grads, o, p)
                return (optax.apply_updates(p, upd), o), None

            c, _ = jax.lax.scan(minibatch, c, (perm, jax.random.split(k_rpo, cfg.minibatches)))
            return c, None

        (params, opt_state), _ = jax.lax.scan(epoch, (params, opt_state), jax.random.split(k_epochs, cfg.epochs))
        if cfg.obs_norm:
            stats = RunningStats(**params["obs_norm"]).update(flat[0].features)
            params = {**params, "obs_norm": stats._asdict()}

        def ended_return(acc: jax.Array, t: Rollout) -> tuple[jax.Array, jax.Array]:
            acc = acc + t.reward
            return acc * (1.0 - t.done), jnp.where(t.done, acc, 0.0)

        episode_return, ended = jax.lax.scan(ended_return, carry.episode_return, traj)
        metrics = {
            "episodes": traj.done.sum(),
            "successes": traj.success.sum(),
            "returns": ended.sum(),  # of the episodes that ended in this rollout
        }
        return params, opt_state, Carry(env, discounted, reward_stats, episode_return), metrics

    return update, tx


class Snapshots(NamedTuple):
    """Checkpoints kept during training, for the paper's choice of demonstrators."""

    params: Any  # acting_params stacked [snapshots, seeds, ...] (None: none kept)
    solve_rate: np.ndarray  # [snapshots, seeds] training solve rate at the snapshot (NaN: no episode ended)
    update: np.ndarray  # [snapshots] updates done when it was taken

    @staticmethod
    def empty(seeds: int) -> Snapshots:
        return Snapshots(None, np.zeros((0, seeds)), np.zeros(0, dtype=np.int64))

    def add(self, params: Any, solve_rate: np.ndarray, update: int) -> Snapshots:
        """One more snapshot: ``params`` stacked over seeds (already ``acting_params``)."""
        grown = jax.tree.map(lambda p: np.asarray(p)[None], params)
        if self.params is not None:
            grown = jax.tree.map(lambda old, new: np.concatenate([old, new]), self.params, grown)
        return Snapshots(grown, np.concatenate([self.solve_rate, solve_rate[None]]), np.append(self.update, update))

    def to_state(self) -> dict[str, Any]:
        """What a checkpoint or ``snapshots.msgpack`` stores (``from_state`` reads it back)."""
        state: dict[str, Any] = {"solve_rate": self.solve_rate, "update": self.update}
        if self.params is not None:
            state["params"] = self.params
        return state

    @staticmethod
    def from_state(state: dict[str, Any], seeds: int) -> Snapshots:
        params = restore_tree(state["params"]) if "params" in state else None
        rates = np.asarray(state["solve_rate"], dtype=np.float64).reshape(-1, seeds)
        return Snapshots(params, rates, np.asarray(state["update"], dtype=np.int64).reshape(-1))


def restore_tree(raw: Any) -> Any:
    """msgpack's state dict back to a parameter tree (lists were stored as ``{"0": ..., "1": ...}``)."""
    if isinstance(raw, dict):
        if raw and all(k.isdigit() for k in raw):
            return [restore_tree(raw[str(i)]) for i in range(len(raw))]
        return {k: restore_tree(v) for k, v in raw.items()}
    return np.asarray(raw)


class ExpertResult(NamedTuple):
    best_params: Any  # stacked over seeds
    best_solve_rate: np.ndarray  # [seeds]
    history: np.ndarray  # [updates, seeds] training solve rate per update (NaN: no episode ended)
    returns: np.ndarray  # [updates, seeds] mean unscaled return of the episodes ended in the update (NaN: none)
    snapshots: Snapshots | None = None  # every ``snapshot_every`` updates (``train_experts``)
    # PPO's wall time over every segment of a resumed run (checkpoints written before it was kept
    # count from their resume on; ``seconds_from_update`` says from which update the count began)
    seconds: float = 0.0
    seconds_from_update: int = 0


def acting_params(params: dict[str, Any], dtype: Any = jnp.float16) -> dict[str, Any]:
    """What acting needs of PPO's parameters, the MLP cast to ``dtype``: the actor, its
    observation statistics, its action bounds (``squash``) and its exploration ``log_std`` (which
    sampled demonstrations draw with); the critic stays behind. Works on stacked parameters too."""
    actor = jax.tree.map(lambda p: np.asarray(p, dtype=dtype), params["actor"])
    kept = {"actor": actor, "obs_norm": jax.tree.map(lambda p: np.asarray(p, np.float32), params["obs_norm"])}
    for extra in ("squash", "log_std"):
        if extra in params:
            kept[extra] = jax.tree.map(lambda p: np.asarray(p, np.float32), params[extra])
    return kept


# PPO keeps every seed's acting parameters every this many updates (the official code: every 20
# of its updates); the paper's protocol draws demonstrators among them
SNAPSHOT_EVERY = 25


def held_above(history: np.ndarray, rate: float, window: int) -> np.ndarray:
    """Per seed: has the solve rate been ``>= rate`` in each of the last ``window`` updates?
    ``history`` ``[updates, seeds]`` (NaN never counts); ``window`` 0 is never."""
    if window == 0 or len(history) < window:
        return np.zeros(history.shape[1], dtype=bool)
    return np.all(np.nan_to_num(history[-window:], nan=-1.0) >= rate, axis=0)


def stops_early(history: np.ndarray, snapshot_rates: np.ndarray, cfg: PPOConfig) -> bool:
    """The early stop: every seed has held ``cfg.stop_solve_rate`` for the last ``cfg.stop_window``
    updates of ``history`` ``[updates, seeds]``, or, with ``cfg.stop_eligible``, that many seeds
    have a kept snapshot at or above it (``snapshot_rates`` ``[snapshots, seeds]``, NaN: none)."""
    if cfg.stop_eligible is None:
        return bool(held_above(history, cfg.stop_solve_rate, cfg.stop_window).all())
    eligible = (np.nan_to_num(snapshot_rates, nan=-1.0) >= cfg.stop_solve_rate).any(axis=0)
    return bool(eligible.sum() >= cfg.stop_eligible)


def ppo_mesh(cfg: PPOConfig, devices: int = 0, log: Any = None) -> Mesh | None:
    """The mesh ``train_experts`` splits over: the seeds (axis "seeds") when they fill the devices,
    else each seed's environments (axis "envs"), so that one seed (the cpu preset) still uses every
    core. Choice: seeds first, because independent seeds need no communication, while split
    environments all-reduce every minibatch's gradient (a few small matrices; the environment steps,
    which dominate, stay on their device)."""
    available = jax.local_device_count()
    wanted = devices or available
    if wanted <= available and math.gcd(wanted, cfg.seeds) == wanted:
        return batch_mesh("seeds", cfg.seeds, devices, log)
    return batch_mesh("envs", cfg.num_envs, devices, log)


def train_experts(
    task: PPOTask,
    cfg: PPOConfig,
    progress: bool = True,
    checkpoint: Path | None = None,
    checkpoint_every: int = 5,
    until: int | None = None,
    mesh: Mesh | None = None,
    snapshot_every: int = SNAPSHOT_EVERY,
) -> ExpertResult:
    """Train ``cfg.seeds`` experts at once (vmapped) and keep each one's best parameters.

    ``checkpoint``: a file to resume from (when it exists) and to save to every ``checkpoint_every``
    updates and at the end; it must belong to the same task and ``cfg`` (the pipeline keys its folder
    by both). ``until``: stop after this many updates in all (default ``cfg.updates``), for
    time-sliced runs that resume later. ``mesh`` (``ppo_mesh``): split the seeds (axis "seeds") or
    every seed's environments (axis "envs") over its devices; the numbers are those of one device up
    to float reassociation (a checkpoint resumes on any device count). The run ends
    early once every seed has held ``cfg.stop_solve_rate`` for ``cfg.stop_window`` updates; the
    result's ``history`` is then shorter than ``cfg.updates``. ``snapshot_every``: keep every
    seed's ``acting_params`` (float16 MLP) and training solve rate after each such number of
    updates and at the end (the paper's code keeps one every 20 of its updates); it does not
    change training.
    """
    from tqdm.auto import tqdm

    if checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    if snapshot_every < 1:
        raise ValueError(f"snapshot_every must be >= 1, got {snapshot_every}")
    split_envs = mesh is not None and mesh.axis_names[0] == "envs"
    check_divisible("num_envs" if split_envs else "seeds", cfg.num_envs if split_envs else cfg.seeds, mesh)
    last = cfg.updates if until is None else until
    if not 0 <= last <= cfg.updates:
        raise ValueError(f"until must be in [0, {cfg.updates}] (cfg.updates), got {until}")
    keys = jax.random.split(jax.random.key(cfg.seed), cfg.seeds)
    update, tx = make_update(task, cfg, mesh if split_envs else None)

    def init(key: jax.Array) -> tuple[Any, Any, Carry]:
        params = init_params(key, task.feature_dim, task.action_dim, cfg.width, squash_bounds(task, cfg))
        env, _ = jax.vmap(task.reset)(jax.random.split(key, cfg.num_envs))
        zeros = jnp.zeros(cfg.num_envs)
        return params, tx.init(params), Carry(env, zeros, RunningStats.init(()), zeros)

    params, opt_state, carry = jax.jit(jax.vmap(init))(keys)
    step = jax.jit(jax.vmap(update))
    best = params
    best_rate = np.full(cfg.seeds, -np.inf)  # the first update always sets a best (no episode ended: 0)
    window = np.zeros((0, 2, cfg.seeds))  # [<= eval_window, (episodes, successes), seeds]
    history = np.zeros((0, cfg.seeds))
    returns = np.zeros((0, cfg.seeds))
    snapshots = Snapshots.empty(cfg.seeds)
    start = counted_from = 0
    before = 0.0  # seconds of the segments before this one
    if checkpoint is not None and checkpoint.exists():
        raw = serialization.msgpack_restore(checkpoint.read_bytes())
        if "snapshots" in raw:  # checkpoints written before snapshots existed have none
            snapshots = Snapshots.from_state(raw["snapshots"], cfg.seeds)
        params, opt_state, carry, best = (
            serialization.from_state_dict(template, raw[name])
            for template, name in ((params, "params"), (opt_state, "opt_state"), (carry, "carry"), (best, "best"))
        )
        best_rate, start = np.asarray(raw["best_rate"]), int(raw["update"])
        before, counted_from = float(raw.get("seconds", 0.0)), int(raw.get("seconds_from_update", start))
        window = np.asarray(raw["window"]).reshape(-1, 2, cfg.seeds)
        history = np.asarray(raw["history"]).reshape(-1, cfg.seeds)
        returns = np.asarray(raw["returns"]).reshape(-1, cfg.seeds)
    if split_envs:  # [seeds, envs, ...]: the environments' axis is 1
        params, opt_state, best = replicate((params, opt_state, best), mesh)
        env, discounted, episode_return = put_leading((carry.env, carry.discounted, carry.episode_return), mesh, dim=1)
        carry = Carry(env, discounted, replicate(carry.reward_stats, mesh), episode_return)
    else:
        params, opt_state, carry, best = put_leading((params, opt_state, carry, best), mesh)

    t0 = time.perf_counter()

    def save(u: int) -> None:
        if checkpoint is not None:
            tree = {
                "update": u,
                "seconds": before + time.perf_counter() - t0,
                "seconds_from_update": counted_from,
                "params": params,
                "opt_state": opt_state,
                "carry": carry,
                "best": best,
                "best_rate": best_rate,
                "window": window,
                "history": history,
                "returns": returns,
                "snapshots": snapshots.to_state(),
            }
            # atomically: a run killed while writing keeps its previous checkpoint
            write_atomically(checkpoint, serialization.to_bytes(jax.device_get(tree)))

    bar = tqdm(
        range(start, last),
        desc=f"PPO {task.name}",
        disable=not progress,
        dynamic_ncols=True,
        initial=start,
        total=cfg.updates,
    )
    for u in bar:
        if stops_early(history, snapshots.solve_rate, cfg):
            break
        params, opt_state, carry, m = step(
            params, opt_state, carry, jax.random.split(jax.random.fold_in(keys[0], u + 1), cfg.seeds)
        )
        episodes = np.asarray(m["episodes"])
        window = np.concatenate([window, np.stack([episodes, np.asarray(m["successes"])])[None]])
        window = window[-cfg.eval_window :]
        ep_sum, ok_sum = window.sum(axis=0)
        rate = np.where(ep_sum > 0, ok_sum / np.maximum(ep_sum, 1), np.nan)
        history = np.concatenate([history, rate[None]])
        mean_return = np.where(episodes > 0, np.asarray(m["returns"]) / np.maximum(episodes, 1), np.nan)
        returns = np.concatenate([returns, mean_return[None]])
        improved = np.nan_to_num(rate, nan=0.0) > best_rate
        if improved.any():
            best = hold(jnp.asarray(improved), params, best)
            best_rate = np.where(improved, np.nan_to_num(rate, nan=0.0), best_rate)
        if (u + 1) % snapshot_every == 0:
            snapshots = snapshots.add(acting_params(jax.device_get(params)), rate, u + 1)
        bar.set_postfix(solve=" ".join(f"{r:.2f}" for r in np.nan_to_num(rate)), best=f"{best_rate.max():.2f}")
        if (u + 1) % checkpoint_every == 0 and u + 1 < last:
            save(u + 1)
    bar.close()
    done = len(history)
    ended = done == cfg.updates or stops_early(history, snapshots.solve_rate, cfg)
    if ended and (not len(snapshots.update) or snapshots.update[-1] != done):  # a run's last parameters are one too
        snapshots = snapshots.add(acting_params(jax.device_get(params)), history[-1], done)
    save(done)
    seconds = before + time.perf_counter() - t0
    return ExpertResult(best, best_rate, history, returns, snapshots, seconds, counted_from)


def survivors(result: ExpertResult, threshold: float) -> tuple[Any, np.ndarray]:
    """The best parameters of the seeds that reached ``threshold`` (stacked) and their indices."""
    keep = np.flatnonzero(result.best_solve_rate >= threshold)
    return jax.tree.map(lambda p: p[keep], result.best_params), keep
