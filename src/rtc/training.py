"""Expert data and behaviour cloning of the flow policy (conditional flow matching).

``collect`` rolls the task's scripted expert closed-loop with the task's action noise and keeps,
for every visited step, the observation and the next H *commanded* expert actions (padded with the
last one after the episode ends). ``train`` fits ``FlowMixer`` with
``x_t = (1 - t) noise + t action`` and target ``action - noise``, AdamW, a progress bar, a
snapshot of the weights after chosen epochs (the weak BID policy is an early one), deterministic
under its seed. Checkpoints are Flax msgpack files of the parameters plus a JSON sidecar.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization

from rtc.jax.training_time import training_time_loss
from rtc.models import FlowMixer, MixerConfig
from rtc.tasks.base import Task


@dataclasses.dataclass(frozen=True)
class Dataset:
    obs: np.ndarray  # [N, obs_dim]
    chunks: np.ndarray  # [N, H, action_dim]
    expert_success: float  # the expert's solve rate while collecting


def collect(task: Task, key: jax.Array, episodes: int, horizon: int) -> Dataset:
    """Run ``episodes`` expert episodes (vmapped) and cut them into (obs, next-H-actions) pairs."""

    def episode(k: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        k_reset, k_run = jax.random.split(k)
        state, obs = task.reset(k_reset)

        def body(carry: Any, kk: jax.Array) -> tuple[Any, tuple[jax.Array, jax.Array, jax.Array]]:
            state, obs, done, success = carry
            action = task.expert(kk, state)
            new_state, new_obs, new_done, new_success = task.step(kk, state, action)
            keep = lambda old, new: jnp.where(done, old, new)  # noqa: E731
            carry = (
                jax.tree.map(keep, state, new_state),
                keep(obs, new_obs),
                done | new_done,
                success | (new_success & ~done),
            )
            return carry, (obs, action, ~done)

        init = (state, obs, jnp.bool_(False), jnp.bool_(False))
        (_, _, _, success), (obs_seq, act_seq, valid) = jax.lax.scan(
            body, init, jax.random.split(k_run, task.max_steps)
        )
        return obs_seq, act_seq, valid, success

    obs, act, valid, success = jax.jit(jax.vmap(episode))(jax.random.split(key, episodes))
    t = np.arange(task.max_steps)
    # chunk[t] = actions t .. t+H-1 of the same episode, the last valid action repeated past the end
    n_valid = np.asarray(valid).sum(axis=1)  # [E]
    idx = np.minimum(t[:, None] + np.arange(horizon)[None], task.max_steps - 1)  # [T, H]
    idx = np.minimum(idx[None], (n_valid - 1)[:, None, None])  # [E, T, H]
    act = np.asarray(act)
    chunks = np.take_along_axis(act[:, :, None, :], idx[..., None], axis=1)  # [E, T, H, A]
    mask = np.asarray(valid)
    return Dataset(np.asarray(obs)[mask], chunks[mask], float(np.mean(np.asarray(success))))


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    epochs: int = 32  # paper: 32
    batch_size: int = 256
    learning_rate: float = 3e-4
    weight_decay: float = 1e-2
    seed: int = 0
    snapshot_epochs: tuple[int, ...] = (8,)  # weights kept after these epochs (paper's weak BID policy: 8)
    training_time_max_delay: int = 0  # > 0: training-time RTC with d ~ {0 .. this}; 0: plain flow matching
    delay_weighting: str = "exp"  # training-time RTC's P(d): "exp" (decreasing) or "uniform"


def flow_matching_loss(model: FlowMixer, obs: jax.Array, actions: jax.Array, key: jax.Array) -> jax.Array:
    """Conditional flow matching on the linear path, one flow time per example."""
    k_t, k_n = jax.random.split(key)
    t = jax.random.uniform(k_t, (obs.shape[0],))
    noise = jax.random.normal(k_n, actions.shape)
    x_t = (1 - t[:, None, None]) * noise + t[:, None, None] * actions
    return jnp.mean((model(obs, x_t, t) - (actions - noise)) ** 2)


@nnx.jit(static_argnames=("max_delay", "weighting"))
def _train_step(
    model: FlowMixer,
    opt: nnx.Optimizer,
    obs: jax.Array,
    actions: jax.Array,
    key: jax.Array,
    max_delay: int,
    weighting: str,
) -> jax.Array:
    def loss_fn(m: FlowMixer) -> jax.Array:
        if max_delay > 0:
            return training_time_loss(m, obs, actions, key, max_delay, weighting)  # type: ignore[arg-type]
        return flow_matching_loss(m, obs, actions, key)

    loss, grads = nnx.value_and_grad(loss_fn)(model)
    opt.update(model, grads)
    return loss


@dataclasses.dataclass
class TrainResult:
    model: FlowMixer
    losses: list[float]  # mean loss per epoch
    snapshots: dict[int, Any]  # epoch -> nnx.State of the parameters


def train(
    data: Dataset, obs_dim: int, action_dim: int, model_cfg: MixerConfig, cfg: TrainConfig, progress: bool = True
) -> TrainResult:
    if len(data.obs) < cfg.batch_size:
        raise ValueError(f"dataset has {len(data.obs)} examples, fewer than batch_size={cfg.batch_size}")
    model = FlowMixer(obs_dim, action_dim, model_cfg, rngs=nnx.Rngs(cfg.seed))
    opt = nnx.Optimizer(model, optax.adamw(cfg.learning_rate, weight_decay=cfg.weight_decay), wrt=nnx.Param)
    rng = np.random.default_rng(cfg.seed)
    key = jax.random.key(cfg.seed + 1)
    steps_per_epoch = len(data.obs) // cfg.batch_size
    obs, chunks = jnp.asarray(data.obs, jnp.float32), jnp.asarray(data.chunks, jnp.float32)
    losses: list[float] = []
    snapshots: dict[int, Any] = {}
    bar = _progress(cfg.epochs * steps_per_epoch, "train", progress)
    for epoch in range(1, cfg.epochs + 1):
        perm = rng.permutation(len(data.obs))[: steps_per_epoch * cfg.batch_size].reshape(steps_per_epoch, -1)
        epoch_loss = []
        for batch in perm:
            key, sub = jax.random.split(key)
            epoch_loss.append(
                _train_step(
                    model, opt, obs[batch], chunks[batch], sub, cfg.training_time_max_delay, cfg.delay_weighting
                )
            )
            bar.update(1)
        losses.append(float(np.mean(jax.device_get(epoch_loss))))
        bar.set_postfix(epoch=epoch, loss=f"{losses[-1]:.4f}")
        if epoch in cfg.snapshot_epochs:
            snapshots[epoch] = jax.tree.map(jnp.copy, nnx.state(model, nnx.Param))
    bar.close()
    return TrainResult(model, losses, snapshots)


def _progress(total: int, desc: str, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, leave=False, dynamic_ncols=True)


def save_checkpoint(path: Path, model: FlowMixer, meta: dict[str, Any]) -> None:
    """Parameters as Flax msgpack (``path``) and ``meta`` (configs, dims, losses) as JSON beside it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(serialization.to_bytes(nnx.to_pure_dict(nnx.state(model, nnx.Param))))
    path.with_suffix(".json").write_text(json.dumps(meta, indent=2, sort_keys=True))


def load_checkpoint(path: Path, obs_dim: int, action_dim: int, model_cfg: MixerConfig) -> FlowMixer:
    model = FlowMixer(obs_dim, action_dim, model_cfg, rngs=nnx.Rngs(0))
    state = nnx.state(model, nnx.Param)
    restored = serialization.from_bytes(nnx.to_pure_dict(state), path.read_bytes())
    nnx.replace_by_pure_dict(state, restored)
    nnx.update(model, state)
    return model


def with_params(model: FlowMixer, params: Any) -> FlowMixer:
    """A copy of ``model`` carrying ``params`` (e.g. an early-epoch snapshot)."""
    graphdef, state = nnx.split(model)
    new = nnx.merge(graphdef, state)
    nnx.update(new, params)
    return new
