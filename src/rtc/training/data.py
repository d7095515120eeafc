"""Expert demonstrations: ``collect`` rolls the task's scripted expert closed loop with the task's
action noise and keeps, for every visited step, the observation and the next H *commanded* expert
actions (padded with the last one after the episode ends), until it has the requested number of
transitions."""

from __future__ import annotations

import dataclasses
import io
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from rtc.tasks.base import COMPACT_EVERY, Task, compacts, episode_keys, hold, kept_rows, take_rows
from rtc.utils.progress import progress_bar


@dataclasses.dataclass(frozen=True)
class Dataset:
    obs: np.ndarray  # [N, obs_dim]
    chunks: np.ndarray  # [N, H, action_dim]
    expert_success: float  # the expert's solve rate while collecting
    episode: np.ndarray | None = None  # [N] the expert episode each transition came from (None: each its own)
    episodes: int = 0  # expert episodes collected

    def save(self, path: Path) -> None:
        """One compressed ``.npz`` file, written whole or not at all (``load`` reads it back);
        compressed because a Kinetix observation is mostly zero padding (about 20x smaller)."""
        arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}
        _save_arrays(path, arrays)

    @classmethod
    def load(cls, path: Path) -> Dataset:
        with np.load(path) as saved:
            arrays = {k: saved[k] for k in saved.files}
        return cls(
            obs=arrays["obs"],
            chunks=arrays["chunks"],
            expert_success=float(arrays["expert_success"]),
            episode=arrays.get("episode"),
            episodes=int(arrays["episodes"]),
        )


def expert_episodes(
    task: Task, record: Callable[[Any], jax.Array] | None = None, compact: bool | None = None
) -> Callable[[jax.Array], tuple[Any, ...]]:
    """``keys [E] -> (obs [E, T, O], actions [E, T, A], valid [E, T], success [E])``; with
    ``record`` (a task state -> array), ``record(state) [E, T, ...]`` at every step as a fifth.
    Entries where ``valid`` is False are not data (whatever the batch held there).

    The episodes step together (``lax.scan`` over time, the task ``vmap``ped over episodes), so
    once every one of them has ended the rest of the time limit is skipped behind a ``lax.cond``
    (Kinetix episodes end after ~55 of 256 steps); a ``vmap`` over whole episodes would run every
    step of every episode. ``compact`` (None: the task's ``compact_batches``,
    ``rtc.tasks.base.compacts``): also drop finished episodes from the batch as they end, in
    segments of ``COMPACT_EVERY`` steps driven from Python (the same episodes: each keeps its own
    keys), returning NumPy arrays."""
    n_actions = task.action_dim

    def recorded(state: Any) -> tuple[jax.Array, ...]:
        return () if record is None else (jax.vmap(record)(state),)

    def act(carry: Any, kk: jax.Array) -> tuple[Any, tuple[jax.Array, ...]]:
        state, obs, done, success = carry
        action = jax.vmap(task.expert)(kk, state)
        new_state, new_obs, new_done, new_success = jax.vmap(task.step)(kk, state, action)
        carry = (
            hold(done, state, new_state),
            hold(done, obs, new_obs),
            done | new_done,
            success | (new_success & ~done),
        )
        return carry, (obs, action, ~done, *recorded(state))

    def idle(carry: Any, kk: jax.Array) -> tuple[Any, tuple[jax.Array, ...]]:
        state, obs, done, _ = carry
        return carry, (obs, jnp.zeros((done.shape[0], n_actions)), ~done, *recorded(state))

    def body(carry: Any, kk: jax.Array) -> tuple[Any, tuple[jax.Array, ...]]:
        return jax.lax.cond(jnp.all(carry[2]), idle, act, carry, kk)

    def start(keys: jax.Array) -> tuple[Any, jax.Array]:
        reset_keys, step_keys = episode_keys(keys, task.max_steps)
        state, obs = jax.vmap(task.reset)(reset_keys)
        n = keys.shape[0]
        return (state, obs, jnp.zeros(n, bool), jnp.zeros(n, bool)), step_keys

    def run(keys: jax.Array) -> tuple[jax.Array, ...]:
        init, step_keys = start(keys)
        (_, _, _, success), trace = jax.lax.scan(body, init, step_keys)
        obs_seq, act_seq, valid, *extra = (jnp.swapaxes(x, 0, 1) for x in trace)  # [T, E, ...] -> [E, T, ...]
        return obs_seq, act_seq, valid, success, *extra

    if not (compacts(task) if compact is None else compact):
        return jax.jit(run)
    start_jit = jax.jit(start)
    segment = jax.jit(lambda carry, keys: jax.lax.scan(body, carry, keys))

    def run_compacted(keys: jax.Array) -> tuple[np.ndarray, ...]:
        carry, step_keys = start_jit(keys)
        rows = np.arange(keys.shape[0])  # which episode each row of the batch is
        success = np.zeros(keys.shape[0], bool)
        out: list[np.ndarray] = []  # [E, T, ...] per traced value, made at the first segment
        for t0 in range(0, task.max_steps, COMPACT_EVERY):
            carry, trace = segment(carry, step_keys[t0 : t0 + COMPACT_EVERY, rows])
            trace = [np.swapaxes(np.asarray(x), 0, 1) for x in trace]  # [rows, steps, ...]
            if not out:
                out = [np.zeros((len(rows), task.max_steps, *x.shape[2:]), x.dtype) for x in trace]
            for full, part in zip(out, trace, strict=True):
                full[rows, t0 : t0 + part.shape[1]] = part
            done = np.asarray(carry[2])
            if done.all():
                break
            keep = kept_rows(done)
            if keep is not None:
                success[rows] = np.asarray(carry[3])  # final for the rows that ended
                carry = take_rows(carry, keep)
                rows = rows[keep]
        success[rows] = np.asarray(carry[3])
        obs_seq, act_seq, valid, *extra = out
        return obs_seq, act_seq, valid, success, *extra

    return run_compacted


def collect(
    task: Task,
    key: jax.Array,
    horizon: int,
    transitions: int,
    round_episodes: int | None = None,
    rounds_dir: Path | None = None,
    progress: bool = False,
) -> Dataset:
    """Expert episodes, ``round_episodes`` at a time (one compilation; default: enough full-length
    episodes for the target, at most 256), until at least ``transitions`` (obs, next-H-actions)
    pairs; every transition of the last round is kept.

    With ``rounds_dir`` every finished round is written there and a rerun starts after the last
    one on disk: round ``k`` draws its episodes from ``fold_in(key, k)``, so an interrupted and
    resumed collection returns the same dataset as one that ran through (a million Kinetix
    transitions take hours of a CPU core). The caller removes the folder once it has the result."""
    if round_episodes is None:
        round_episodes = min(256, -(-transitions // task.max_steps))
    if transitions < 1 or round_episodes < 1:
        raise ValueError(f"transitions and round_episodes must be >= 1, got {transitions} and {round_episodes}")
    run = expert_episodes(task)
    parts: list[tuple[np.ndarray, ...]] = []
    total, rounds = 0, 0
    bar = progress_bar(transitions, f"collect {task.name}", progress)
    while total < transitions:
        saved = None if rounds_dir is None else rounds_dir / f"round-{rounds:05d}-of-{round_episodes}.npz"
        if saved is not None and saved.exists():
            with np.load(saved) as f:
                part = (f["obs"], f["chunks"], f["episode"], f["success"])
        else:
            part = _round(run, jax.random.fold_in(key, rounds), round_episodes, horizon, task.max_steps, rounds)
            if saved is not None:
                _save_arrays(saved, dict(zip(("obs", "chunks", "episode", "success"), part, strict=True)))
        parts.append(part)
        total += len(part[0])
        rounds += 1
        bar.update(min(len(part[0]), transitions - bar.n))
    bar.close()
    obs, chunks, episode, success = (np.concatenate(p) for p in zip(*parts, strict=True))
    return Dataset(obs, chunks, float(success.mean()), episode, rounds * round_episodes)


def _round(
    run: Callable[[jax.Array], tuple[jax.Array, ...]],
    key: jax.Array,
    episodes: int,
    horizon: int,
    max_steps: int,
    index: int,
) -> tuple[np.ndarray, ...]:
    """One round of ``collect``: ``(obs [N, O], chunks [N, H, A], episode [N], success [E])`` of
    the valid steps of ``episodes`` expert episodes, numbered from ``index * episodes``."""
    obs, act, valid, success = (np.asarray(x) for x in run(jax.random.split(key, episodes)))
    t = np.arange(max_steps)
    # chunk[t] = actions t .. t+H-1 of the same episode, the last valid action repeated past the end
    n_valid = valid.sum(axis=1)  # [E]
    idx = np.minimum(t[:, None] + np.arange(horizon)[None], max_steps - 1)  # [T, H]
    idx = np.minimum(idx[None], (n_valid - 1)[:, None, None])  # [E, T, H]
    chunks = np.take_along_axis(act[:, :, None, :], idx[..., None], axis=1)  # [E, T, H, A]
    episode = np.broadcast_to((index * episodes + np.arange(episodes))[:, None], valid.shape)
    return obs[valid], chunks[valid], episode[valid], success


def _save_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """A compressed ``.npz``, written whole or not at all."""
    from rtc.training.checkpoints import write_atomically

    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(path, buffer.getvalue())


def expert_visits(
    task: Task, key: jax.Array, episodes: int, record: Callable[[Any], jax.Array]
) -> tuple[np.ndarray, np.ndarray]:
    """``(obs [N, obs_dim], record(state) [N, ...])`` at every step of ``episodes`` closed-loop
    expert episodes (the states the demonstrations come from; ``collect`` keeps the same ones)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    obs, _, valid, _, extra = (np.asarray(x) for x in expert_episodes(task, record)(jax.random.split(key, episodes)))
    return obs[valid], extra[valid]
