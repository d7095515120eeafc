"""Expert data and behaviour cloning of the flow policy (conditional flow matching).

``collect`` rolls the task's scripted expert closed-loop with the task's action noise and keeps,
for every visited step, the observation and the next H *commanded* expert actions (padded with the
last one after the episode ends), until it has the requested number of transitions.

``train`` is one recipe for every task (nothing in it is tuned per task), the standard one for
flow and diffusion policies:

- **observation normalisation** from the training data (mean and standard deviation per
  dimension, the standard deviation floored so that a constant feature is not blown up), stored
  inside the model and its checkpoint (``rtc.models.ObsNorm``): no consumer can forget it;
- **a budget in gradient steps**, not epochs, so that every task gets the same compute whatever
  its episode length; an "epoch" below is one pass over the training transitions;
- **AdamW with linear warm-up and cosine decay** of the learning rate (warm-up keeps the first
  steps stable at a high peak rate; the decay lets the last steps settle);
- **an exponential moving average of the weights** (decay ramped up as ``(1 + k) / (10 + k)``
  early on, then capped): the EMA is the policy that is evaluated and saved, as in Diffusion
  Policy and pi0, because raw late-training weights jitter from batch to batch;
- **a held-out validation loss**: whole episodes are held out (neighbouring transitions of one
  episode are near-copies, so a split by transition would leak); the loss is computed with fixed
  noise and flow times on the EMA weights after every epoch;
- **the weak BID policy** is the EMA after a fixed fraction of the steps (the paper's weak policy
  is an early checkpoint: epoch 8 of 32, a quarter).

Checkpoints are Flax msgpack files of the whole model state (parameters and observation
statistics) plus a JSON sidecar.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization

from rtc.diffusion import NoiseSchedule
from rtc.jax.training_time import training_time_loss
from rtc.models import FlowMixer, MixerConfig, diffusion_time
from rtc.tasks.base import Task, episode_keys, hold


@dataclasses.dataclass(frozen=True)
class Dataset:
    obs: np.ndarray  # [N, obs_dim]
    chunks: np.ndarray  # [N, H, action_dim]
    expert_success: float  # the expert's solve rate while collecting
    episode: np.ndarray | None = None  # [N] the expert episode each transition came from (None: each its own)
    episodes: int = 0  # expert episodes collected


def _expert_episodes(task: Task) -> Callable[[jax.Array], tuple[jax.Array, ...]]:
    """``keys [E] -> (obs [E, T, O], actions [E, T, A], valid [E, T], success [E])``, jitted.

    The episodes step together (``lax.scan`` over time, the task ``vmap``ped over episodes), so
    once every one of them has ended the rest of the time limit is skipped behind a ``lax.cond``
    (Kinetix episodes end after ~55 of 256 steps); a ``vmap`` over whole episodes would run every
    step of every episode."""

    def run(keys: jax.Array) -> tuple[jax.Array, ...]:
        reset_keys, step_keys = episode_keys(keys, task.max_steps)
        state, obs = jax.vmap(task.reset)(reset_keys)
        n = keys.shape[0]

        def act(carry: Any, kk: jax.Array) -> tuple[Any, tuple[jax.Array, jax.Array, jax.Array]]:
            state, obs, done, success = carry
            action = jax.vmap(task.expert)(kk, state)
            new_state, new_obs, new_done, new_success = jax.vmap(task.step)(kk, state, action)
            carry = (
                hold(done, state, new_state),
                hold(done, obs, new_obs),
                done | new_done,
                success | (new_success & ~done),
            )
            return carry, (obs, action, ~done)

        def idle(carry: Any, kk: jax.Array) -> tuple[Any, tuple[jax.Array, jax.Array, jax.Array]]:
            _, obs, done, _ = carry
            return carry, (obs, jnp.zeros((n, task.action_dim)), ~done)

        def body(carry: Any, kk: jax.Array) -> tuple[Any, tuple[jax.Array, jax.Array, jax.Array]]:
            return jax.lax.cond(jnp.all(carry[2]), idle, act, carry, kk)

        init = (state, obs, jnp.zeros(n, bool), jnp.zeros(n, bool))
        (_, _, _, success), trace = jax.lax.scan(body, init, step_keys)
        obs_seq, act_seq, valid = (jnp.swapaxes(x, 0, 1) for x in trace)  # [T, E, ...] -> [E, T, ...]
        return obs_seq, act_seq, valid, success

    return jax.jit(run)


def collect(task: Task, key: jax.Array, horizon: int, transitions: int, round_episodes: int | None = None) -> Dataset:
    """Expert episodes, ``round_episodes`` at a time (one compilation; default: enough full-length
    episodes for the target, at most 256), until at least ``transitions`` (obs, next-H-actions)
    pairs; every transition of the last round is kept."""
    if round_episodes is None:
        round_episodes = min(256, -(-transitions // task.max_steps))
    if transitions < 1 or round_episodes < 1:
        raise ValueError(f"transitions and round_episodes must be >= 1, got {transitions} and {round_episodes}")
    run = _expert_episodes(task)
    t = np.arange(task.max_steps)
    parts: list[tuple[np.ndarray, ...]] = []
    total, rounds = 0, 0
    while total < transitions:
        obs, act, valid, success = (
            np.asarray(x) for x in run(jax.random.split(jax.random.fold_in(key, rounds), round_episodes))
        )
        # chunk[t] = actions t .. t+H-1 of the same episode, the last valid action repeated past the end
        n_valid = valid.sum(axis=1)  # [E]
        idx = np.minimum(t[:, None] + np.arange(horizon)[None], task.max_steps - 1)  # [T, H]
        idx = np.minimum(idx[None], (n_valid - 1)[:, None, None])  # [E, T, H]
        chunks = np.take_along_axis(act[:, :, None, :], idx[..., None], axis=1)  # [E, T, H, A]
        episode = np.broadcast_to((rounds * round_episodes + np.arange(round_episodes))[:, None], valid.shape)
        parts.append((obs[valid], chunks[valid], episode[valid], success))
        total += int(valid.sum())
        rounds += 1
    obs, chunks, episode, success = (np.concatenate(p) for p in zip(*parts, strict=True))
    return Dataset(obs, chunks, float(success.mean()), episode, rounds * round_episodes)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    steps: int = 20_000  # gradient steps (the paper: 32 epochs of its data)
    batch_size: int = 256
    learning_rate: float = 1e-3  # peak, after warm-up
    warmup_fraction: float = 0.05  # of the steps, linear from 0
    final_lr_fraction: float = 0.05  # the cosine decays to this fraction of the peak
    weight_decay: float = 1e-4
    ema_decay: float = 0.999  # cap of the EMA decay
    validation_fraction: float = 0.05  # of the episodes, held out
    weak_fraction: float = 0.25  # the weak BID policy: the EMA after this fraction of the steps
    seed: int = 0
    training_time_max_delay: int = 0  # > 0: training-time RTC with d ~ {0 .. this}; 0: plain flow matching
    delay_weighting: str = "exp"  # training-time RTC's P(d): "exp" (decreasing) or "uniform"
    # "flow": flow matching; "diffusion": a DDPM noise-prediction policy on this schedule (Diffusion
    # Policy's: squared cosine, 100 steps), sampled through the exact conversion of rtc.diffusion
    objective: str = "flow"
    diffusion_schedule: str = "squaredcos_cap_v2"
    diffusion_timesteps: int = 100

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError(f"steps and batch_size must be >= 1, got {self.steps} and {self.batch_size}")
        for name in ("warmup_fraction", "final_lr_fraction", "validation_fraction", "weak_fraction"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {self.ema_decay}")
        if self.objective not in ("flow", "diffusion"):
            raise ValueError(f"objective must be 'flow' or 'diffusion', got {self.objective!r}")
        if self.objective == "diffusion" and self.training_time_max_delay > 0:
            raise ValueError("training-time RTC (training_time_max_delay > 0) needs objective='flow'")
        self.noise_schedule()  # a bad schedule name or step count fails here, not after data collection

    def noise_schedule(self) -> NoiseSchedule | None:
        """The diffusion objective's schedule (None for flow matching)."""
        if self.objective == "flow":
            return None
        return NoiseSchedule.from_betas(self.diffusion_schedule, self.diffusion_timesteps)  # type: ignore[arg-type]

    def schedule(self) -> optax.Schedule:
        warmup = max(1, int(self.warmup_fraction * self.steps))
        return optax.warmup_cosine_decay_schedule(
            0.0, self.learning_rate, warmup, max(self.steps, warmup + 1), self.learning_rate * self.final_lr_fraction
        )


def flow_matching_loss(model: FlowMixer, obs: jax.Array, actions: jax.Array, key: jax.Array) -> jax.Array:
    """Conditional flow matching on the linear path, one flow time per example."""
    k_t, k_n = jax.random.split(key)
    t = jax.random.uniform(k_t, (obs.shape[0],))
    noise = jax.random.normal(k_n, actions.shape)
    x_t = (1 - t[:, None, None]) * noise + t[:, None, None] * actions
    return jnp.mean((model(obs, x_t, t) - (actions - noise)) ** 2)


def diffusion_loss(
    model: FlowMixer, obs: jax.Array, actions: jax.Array, key: jax.Array, schedule: NoiseSchedule
) -> jax.Array:
    """DDPM's noise-prediction objective: ``k`` uniform over the training timesteps,
    ``x_k = sqrt(abar_k) x1 + sqrt(1 - abar_k) eps``, regress ``eps``."""
    k_t, k_n = jax.random.split(key)
    k = jax.random.randint(k_t, (obs.shape[0],), 0, schedule.num_train_timesteps)
    abar = jnp.asarray(schedule.alphas_cumprod, jnp.float32)[k][:, None, None]
    noise = jax.random.normal(k_n, actions.shape)
    x_k = jnp.sqrt(abar) * actions + jnp.sqrt(1.0 - abar) * noise
    return jnp.mean((model(obs, x_k, diffusion_time(k, schedule)) - noise) ** 2)


def _loss(model: FlowMixer, obs: jax.Array, actions: jax.Array, key: jax.Array, cfg: TrainConfig) -> jax.Array:
    if cfg.training_time_max_delay > 0:
        return training_time_loss(model, obs, actions, key, cfg.training_time_max_delay, cfg.delay_weighting)  # type: ignore[arg-type]
    schedule = cfg.noise_schedule()
    if schedule is not None:
        return diffusion_loss(model, obs, actions, key, schedule)
    return flow_matching_loss(model, obs, actions, key)


@nnx.jit(static_argnames=("cfg",))
def _train_step(
    model: FlowMixer,
    opt: nnx.Optimizer,
    ema: Any,
    ema_decay: jax.Array,
    obs: jax.Array,
    actions: jax.Array,
    key: jax.Array,
    cfg: TrainConfig,
) -> tuple[jax.Array, Any]:
    """One AdamW step; returns the loss and the updated EMA of the parameters."""
    loss, grads = nnx.value_and_grad(lambda m: _loss(m, obs, actions, key, cfg))(model)
    opt.update(model, grads)
    params = nnx.state(model, nnx.Param)
    ema = jax.tree.map(lambda e, p: ema_decay * e + (1 - ema_decay) * p, ema, params)
    return loss, ema


@nnx.jit(static_argnames=("cfg",))
def _eval_loss(model: FlowMixer, obs: jax.Array, actions: jax.Array, key: jax.Array, cfg: TrainConfig) -> jax.Array:
    return _loss(model, obs, actions, key, cfg)


@dataclasses.dataclass
class TrainResult:
    model: FlowMixer  # carries the EMA weights
    losses: list[float]  # mean training loss per epoch (raw weights, as trained)
    val_losses: list[float]  # held-out loss after each epoch (EMA weights; empty when nothing is held out)
    weak: Any  # nnx.State of the weak policy's parameters (the EMA at weak_fraction of the steps)
    weak_step: int  # the step at which ``weak`` was taken
    steps_per_epoch: int


def split_episodes(data: Dataset, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(train, validation)`` holding out ``fraction`` of the episodes, whole."""
    episode = data.episode if data.episode is not None else np.arange(len(data.obs))
    ids = np.unique(episode)
    held = np.random.default_rng(seed).permutation(ids)[: round(fraction * len(ids))]
    is_val = np.isin(episode, held)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def obs_statistics(obs: np.ndarray, floor: float = 1e-2) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension mean and standard deviation (floored at ``floor``) of ``obs [N, obs_dim]``."""
    return obs.mean(axis=0), np.maximum(obs.std(axis=0), floor)


def train(
    data: Dataset,
    obs_dim: int,
    action_dim: int,
    model_cfg: MixerConfig,
    cfg: TrainConfig,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> TrainResult:
    """Fit ``FlowMixer`` to ``data`` with the recipe of the module docstring; deterministic under
    ``cfg.seed``. ``log`` gets one line per epoch (train and validation loss), at most ~12 lines."""
    train_idx, val_idx = split_episodes(data, cfg.validation_fraction, cfg.seed)
    if len(train_idx) < cfg.batch_size:
        raise ValueError(f"dataset has {len(train_idx)} training examples, fewer than batch_size={cfg.batch_size}")
    model = FlowMixer(obs_dim, action_dim, model_cfg, rngs=nnx.Rngs(cfg.seed))
    model.set_obs_norm(*obs_statistics(data.obs[train_idx]))
    tx = optax.adamw(cfg.schedule(), weight_decay=cfg.weight_decay)
    opt = nnx.Optimizer(model, tx, wrt=nnx.Param)
    ema = jax.tree.map(jnp.copy, nnx.state(model, nnx.Param))
    obs, chunks = jnp.asarray(data.obs, jnp.float32), jnp.asarray(data.chunks, jnp.float32)
    val = val_idx[np.random.default_rng(cfg.seed).permutation(len(val_idx))[:2048]]
    val_key = jax.random.key(cfg.seed + 2)
    rng, key = np.random.default_rng(cfg.seed), jax.random.key(cfg.seed + 1)
    steps_per_epoch = len(train_idx) // cfg.batch_size
    epochs = -(-cfg.steps // steps_per_epoch)
    weak_step = max(1, int(cfg.weak_fraction * cfg.steps))
    log_every = max(1, epochs // 12)
    losses: list[float] = []
    val_losses: list[float] = []
    weak = ema
    bar = _progress(cfg.steps, "train", progress)
    step = 0
    for epoch in range(1, epochs + 1):
        perm = train_idx[rng.permutation(len(train_idx))[: steps_per_epoch * cfg.batch_size]]
        epoch_loss = []
        for batch in perm.reshape(steps_per_epoch, cfg.batch_size)[: cfg.steps - step]:
            key, sub = jax.random.split(key)
            decay = jnp.float32(min(cfg.ema_decay, (1 + step) / (10 + step)))
            loss, ema = _train_step(model, opt, ema, decay, obs[batch], chunks[batch], sub, cfg)
            epoch_loss.append(loss)
            step += 1
            if step == weak_step:
                weak = jax.tree.map(jnp.copy, ema)
            bar.update(1)
        losses.append(float(np.mean(jax.device_get(epoch_loss))))
        if len(val):
            evaluated = with_params(model, ema)
            val_loss = _eval_loss(evaluated, obs[val], chunks[val], val_key, cfg)
            val_losses.append(float(val_loss))
        bar.set_postfix(epoch=epoch, loss=f"{losses[-1]:.4f}", val=f"{val_losses[-1]:.4f}" if val_losses else "-")
        if log is not None and (epoch % log_every == 0 or epoch == epochs):
            val_text = f", validation {val_losses[-1]:.4f}" if val_losses else ""
            log(f"  epoch {epoch}/{epochs} (step {step}): train loss {losses[-1]:.4f}{val_text}")
    bar.close()
    return TrainResult(with_params(model, ema), losses, val_losses, weak, weak_step, steps_per_epoch)


def _progress(total: int, desc: str, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, leave=False, dynamic_ncols=True)


def save_checkpoint(path: Path, model: FlowMixer, meta: dict[str, Any]) -> None:
    """The whole model state (parameters and observation statistics) as Flax msgpack (``path``),
    ``meta`` (configs, dims, losses) as JSON beside it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(serialization.to_bytes(nnx.to_pure_dict(nnx.state(model))))
    path.with_suffix(".json").write_text(json.dumps(meta, indent=2, sort_keys=True))


def load_checkpoint(path: Path, obs_dim: int, action_dim: int, model_cfg: MixerConfig) -> FlowMixer:
    model = FlowMixer(obs_dim, action_dim, model_cfg, rngs=nnx.Rngs(0))
    state = nnx.state(model)
    restored = serialization.from_bytes(nnx.to_pure_dict(state), path.read_bytes())
    nnx.replace_by_pure_dict(state, restored)
    nnx.update(model, state)
    return model


def with_params(model: FlowMixer, params: Any) -> FlowMixer:
    """A copy of ``model`` carrying ``params`` (e.g. the EMA or an early snapshot); the observation
    statistics are kept."""
    graphdef, state = nnx.split(model)
    new = nnx.merge(graphdef, jax.tree.map(jnp.copy, state))
    nnx.update(new, params)
    return new
