"""The training loop: AdamW with warm-up and cosine decay, an EMA of the weights, a held-out
validation loss over whole episodes, and the weak BID policy as an early EMA snapshot.

With ``resume`` the loop saves its whole state after every epoch (model, optimizer, EMA, weak
snapshot, both random streams, losses) and a run started again with the same file goes on from
the last saved epoch to the very numbers of an uninterrupted run: training at the paper's sizes
(~63k steps) outlasts a CPU session, and a run killed mid-way should lose an epoch, not the run."""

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

from rtc.models import FlowMixer, MixerConfig
from rtc.training.checkpoints import restore_state, with_params, write_atomically
from rtc.training.config import TrainConfig
from rtc.training.data import Dataset
from rtc.training.objectives import objective_loss
from rtc.training.offsets import episode_last_index, offset_examples
from rtc.utils.progress import progress_bar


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
    loss, grads = nnx.value_and_grad(lambda m: objective_loss(m, obs, actions, key, cfg))(model)
    opt.update(model, grads)
    params = nnx.state(model, nnx.Param)
    ema = jax.tree.map(lambda e, p: ema_decay * e + (1 - ema_decay) * p, ema, params)
    return loss, ema


@nnx.jit(static_argnames=("cfg",))
def _eval_loss(model: FlowMixer, obs: jax.Array, actions: jax.Array, key: jax.Array, cfg: TrainConfig) -> jax.Array:
    return objective_loss(model, obs, actions, key, cfg)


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
    resume: Path | None = None,
    robot_obs: tuple[int, ...] | None = None,
) -> TrainResult:
    """Fit ``FlowMixer`` to ``data`` with the recipe of the module docstring; deterministic under
    ``cfg.seed``. ``log`` gets one line per epoch (train and validation loss), at most ~12 lines.
    ``resume``: a file to go on from (when it exists) and to save the loop's state to after every
    epoch; it must belong to the same data and configs (the caller keys its folder by them).
    ``robot_obs``: the task's robot entries of the observation (``rtc.tasks.base``), which VLASH's
    offset-aware training (``cfg.vlash_max_offset > 0``, ``rtc.training.offsets``) needs."""
    if cfg.vlash_max_offset > 0 and not robot_obs:
        raise ValueError("vlash_max_offset > 0 needs robot_obs: the task's robot model (rtc.tasks.base)")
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
    last = episode_last_index(data.episode, len(data.obs)) if cfg.vlash_max_offset > 0 else None

    def examples(idx: np.ndarray, draw: np.random.Generator) -> tuple[jax.Array, jax.Array]:
        """The examples at ``idx``: as recorded, or at VLASH's random offsets drawn from ``draw``."""
        if last is None:
            return obs[idx], chunks[idx]
        offsets = draw.integers(0, cfg.vlash_max_offset + 1, len(idx))
        x, y = offset_examples(data.obs, data.chunks, last, idx, offsets, tuple(robot_obs or ()))
        return jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)

    val_obs, val_chunks = examples(val, np.random.default_rng(cfg.seed + 3))
    rng, key = np.random.default_rng(cfg.seed), jax.random.key(cfg.seed + 1)
    steps_per_epoch = len(train_idx) // cfg.batch_size
    epochs = -(-cfg.steps // steps_per_epoch)
    weak_step = max(1, int(cfg.weak_fraction * cfg.steps))
    log_every = max(1, epochs // 12)
    losses: list[float] = []
    val_losses: list[float] = []
    weak = ema
    step = done = 0
    if resume is not None and resume.exists():
        saved = serialization.msgpack_restore(resume.read_bytes())
        nnx.update(model, restore_state(nnx.state(model), saved["model"]))
        nnx.update(opt, restore_state(nnx.state(opt), saved["opt"]))
        ema, weak = restore_state(ema, saved["ema"]), restore_state(jax.tree.map(jnp.copy, ema), saved["weak"])
        rng.bit_generator.state = json.loads(saved["rng"])
        key = jax.random.wrap_key_data(jnp.asarray(saved["key"]))
        step, done = int(saved["step"]), int(saved["epoch"])
        losses, val_losses = [float(v) for v in saved["losses"]], [float(v) for v in saved["val_losses"]]
        if log is not None:
            log(f"  resuming from {resume} after epoch {done}/{epochs} (step {step})")

    def save(epoch: int) -> None:
        state = {
            "epoch": epoch,
            "step": step,
            "model": nnx.to_pure_dict(nnx.state(model)),
            "opt": nnx.to_pure_dict(nnx.state(opt)),
            "ema": nnx.to_pure_dict(ema),
            "weak": nnx.to_pure_dict(weak),
            "rng": json.dumps(rng.bit_generator.state),  # PCG64's 128-bit integers do not fit msgpack
            "key": np.asarray(jax.random.key_data(key)),
            "losses": np.asarray(losses),
            "val_losses": np.asarray(val_losses),
        }
        write_atomically(resume, serialization.to_bytes(jax.device_get(state)))

    bar = progress_bar(cfg.steps, "train", progress)
    bar.update(step)
    for epoch in range(done + 1, epochs + 1):
        perm = train_idx[rng.permutation(len(train_idx))[: steps_per_epoch * cfg.batch_size]]
        epoch_loss = []
        for batch in perm.reshape(steps_per_epoch, cfg.batch_size)[: cfg.steps - step]:
            key, sub = jax.random.split(key)
            decay = jnp.float32(min(cfg.ema_decay, (1 + step) / (10 + step)))
            loss, ema = _train_step(model, opt, ema, decay, *examples(batch, rng), sub, cfg)
            epoch_loss.append(loss)
            step += 1
            if step == weak_step:
                weak = jax.tree.map(jnp.copy, ema)
            bar.update(1)
        losses.append(float(np.mean(jax.device_get(epoch_loss))))
        if len(val):
            evaluated = with_params(model, ema)
            val_loss = _eval_loss(evaluated, val_obs, val_chunks, val_key, cfg)
            val_losses.append(float(val_loss))
        bar.set_postfix(epoch=epoch, loss=f"{losses[-1]:.4f}", val=f"{val_losses[-1]:.4f}" if val_losses else "-")
        if resume is not None:
            save(epoch)
        if log is not None and (epoch % log_every == 0 or epoch == epochs):
            val_text = f", validation {val_losses[-1]:.4f}" if val_losses else ""
            log(f"  epoch {epoch}/{epochs} (step {step}): train loss {losses[-1]:.4f}{val_text}")
    bar.close()
    return TrainResult(with_params(model, ema), losses, val_losses, weak, weak_step, steps_per_epoch)
