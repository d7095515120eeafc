"""Training A2C2's correction head (``rtc.models.correction``) after the base policy, which stays frozen.

The data is the base policy's delayed chunks paired with the expert's action at execution time:
for an expert transition ``i`` (observation at step ``t``), a chunk is sampled from the base
policy at that observation; for a delay ``d`` and a position ``k`` with ``d <= k < H`` (the indices
a chunk started at ``t`` executes under delay ``d``), one example is

- inputs: the latest observation (step ``t + k`` of the same episode), the base chunk's action
  ``k``, ``k`` and ``d``;
- target: the expert's commanded action at step ``t + k`` (``chunks[i, k]``);

and the head minimises ``|| base_k + head(...) - target ||^2``, so it learns what the old chunk
gets wrong given what has been observed since. Choices where the paper is silent or does not fit
a flow policy:

- one base chunk per transition, sampled with plain flow sampling (naive's chunks) before
  training: the head is a per-step MLP, so training costs far less than re-sampling chunks at
  every step would; the same head corrects RTC's chunks (``rtc_a2c2``), whose executed indices
  are the same and whose content is closer to the previous plan;
- the base chunk is the nearest (squared L2) to the recorded expert chunk of ``base_samples``
  policy samples at the transition's observation: the pair then agrees on the mode. The
  reference implementation pairs one independent sample with the expert's actions; on a task
  whose expert picks a mode per episode the sample takes the other mode about half the time
  before the choice is visible, the regression target is the mean of the modes, and the head
  learns to pull every chunk towards the middle (on obstacle: 0.49 solved at d = 0 against
  naive's 0.95; ``benchmarks/a2c2_pairing.py`` measures both pairings, ``base_samples = 1`` is the
  reference's);
- delays drawn uniformly from ``0..max_delay`` and positions uniformly from ``d..H-1``;
- the trajectory is the expert's (offline), as the flow policy's own data is;
- AdamW with cosine decay, a budget in steps, a validation loss on held-out whole episodes after
  every epoch, and the head kept at its best validation loss (a small network on ~10^5 examples
  can overfit; the zero-initialised head is the first candidate, so training never returns a
  head worse on held-out data than no correction at all);
- or (``selection="closed_loop"``) the head kept by what it does in closed loop: the zero head and
  ``selection_candidates`` evenly spaced epochs are each rolled out (``score``: the caller's
  closed-loop success per delay, on episodes the sweep does not use) and ``pick_closed_loop``
  keeps the best mean success over the delays among the candidates not behind the zero head (no
  correction: the base method) at any delay by more than ``selection_margin``. A one-step error
  says nothing of what a correction does to the states it leads to.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Literal

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from rtc.models.correction import CorrectionConfig, CorrectionHead
from rtc.training.data import Dataset
from rtc.training.loop import obs_statistics, split_episodes
from rtc.utils.progress import progress_bar

Selection = Literal["validation", "closed_loop"]
# a head -> its closed-loop success per delay (d -> solve rate), on episodes the sweep does not use
Score = Callable[[CorrectionHead], dict[int, float]]
# added later: at these values not part of a head's cache key (``correction_record``)
LATER_SWITCHES = {
    "selection": "validation",
    "selection_candidates": 4,
    "selection_rollouts": 128,
    "selection_margin": 0.05,
}


@dataclasses.dataclass(frozen=True)
class CorrectionTrainConfig:
    """How the head is trained (module doc)."""

    head: CorrectionConfig = dataclasses.field(default_factory=CorrectionConfig)
    steps: int = 2000
    batch_size: int = 512
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    validation_fraction: float = 0.1
    seed: int = 0
    base_samples: int = 8  # policy samples per transition, the nearest to the expert's chunk kept (module doc)
    selection: Selection = "validation"  # which epoch's head is kept (module doc)
    selection_candidates: int = 4  # closed loop: epochs rolled out, besides the zero head
    selection_rollouts: int = 128  # closed loop: episodes per delay and candidate
    selection_margin: float = 0.05  # closed loop: how far a candidate may fall behind no correction at one delay

    def __post_init__(self) -> None:
        if self.selection not in ("validation", "closed_loop"):
            raise ValueError(f"selection must be 'validation' or 'closed_loop', got {self.selection!r}")
        if self.selection_candidates < 1 or self.selection_rollouts < 1 or self.selection_margin < 0:
            raise ValueError(
                "selection_candidates and selection_rollouts must be >= 1 and selection_margin >= 0, got "
                f"{self.selection_candidates}, {self.selection_rollouts} and {self.selection_margin}"
            )
        if self.steps < 1 or self.batch_size < 1 or self.base_samples < 1:
            raise ValueError(
                f"steps, batch_size and base_samples must be >= 1, got {self.steps}, {self.batch_size} and {self.base_samples}"
            )
        if not 0.0 < self.validation_fraction < 1.0:
            raise ValueError(f"validation_fraction must be in (0, 1), got {self.validation_fraction}")


def correction_record(cfg: CorrectionTrainConfig) -> dict[str, Any]:
    """``dataclasses.asdict(cfg)`` without the ``LATER_SWITCHES`` at their old value: what a head's
    cache is keyed by, so heads trained before the switches existed are found again."""
    record = dataclasses.asdict(cfg)
    for name, old in LATER_SWITCHES.items():
        if record[name] == old:
            del record[name]
    return record


def pick_closed_loop(scores: list[dict[int, float]], margin: float) -> int:
    """The index of the candidate to keep: ``scores[0]`` is the zero head's (no correction), each
    ``d -> closed-loop success``. The best mean success over the delays among the candidates
    whose success is at least the zero head's minus ``margin`` at every delay; the earlier one on
    a tie (the zero head first)."""
    base = scores[0]
    if any(set(s) != set(base) for s in scores):
        raise ValueError(f"every candidate must be scored at the same delays, got {[sorted(s) for s in scores]}")
    allowed = [i for i, s in enumerate(scores) if all(s[d] >= base[d] - margin for d in base)]
    return max(allowed, key=lambda i: (float(np.mean(list(scores[i].values()))), -i))


@dataclasses.dataclass(frozen=True)
class CorrectionExamples:
    """Examples ``[M]`` (module doc): a transition, a position in its chunk and a delay."""

    transition: np.ndarray  # [M] index into the dataset: the chunk's observation
    index: np.ndarray  # [M] position k in the chunk, d <= k < H
    delay: np.ndarray  # [M] d


def delayed_examples(data: Dataset, rows: np.ndarray, horizon: int, max_delay: int, seed: int) -> CorrectionExamples:
    """One example per transition in ``rows``: a delay ``d`` in ``0..min(max_delay, H - 1)`` and a
    position ``d <= k < H`` whose step ``t + k`` is still in the transition's episode (transitions
    are stored in episode order, so that step is transition ``i + k``)."""
    rng = np.random.default_rng(seed)
    episode = data.episode if data.episode is not None else np.arange(len(data.obs))
    d = rng.integers(0, min(max_delay, horizon - 1) + 1, len(rows))
    k = d + np.floor(rng.random(len(rows)) * (horizon - d)).astype(int)
    later = np.minimum(rows + k, len(episode) - 1)
    inside = (rows + k < len(episode)) & (episode[later] == episode[rows])
    return CorrectionExamples(rows[inside], k[inside], d[inside])


def base_chunks(sample: Any, obs: np.ndarray, batch: int = 2048, draw: int = 0, bar: Any = None) -> np.ndarray:
    """``sample(obs [B, O], key) -> [B, H, A]`` (the base policy) over every row of ``obs``, in batches
    (the last one padded, so one program compiles); ``draw`` picks an independent set of keys;
    ``bar`` (a progress bar) advances by one per batch."""
    out = []
    for start in range(0, len(obs), batch):
        part = obs[start : start + batch]
        padded = np.concatenate([part, np.repeat(part[-1:], batch - len(part), axis=0)]) if len(part) < batch else part
        key = jax.random.fold_in(jax.random.key(start), draw)
        out.append(np.asarray(sample(jnp.asarray(padded), key))[: len(part)])
        if bar is not None:
            bar.update(1)
    return np.concatenate(out)


@dataclasses.dataclass
class Matched:
    """The nearest base chunk per transition over the first ``draws`` draws: what
    ``matched_base_chunks`` has done so far, so that a caller can save it and resume."""

    draws: int
    chunks: np.ndarray  # [N, H, A]
    dist: np.ndarray  # [N] squared L2 to the expert's chunk

    def resumes(self, samples: int, data: Dataset) -> bool:
        """Whether this state is a prefix of ``samples`` draws over ``data``'s transitions."""
        return self.draws <= samples and self.chunks.shape == data.chunks.shape


def matched_base_chunks(
    sample: Any,
    data: Dataset,
    samples: int,
    batch: int = 2048,
    start: Matched | None = None,
    after_draw: Callable[[Matched], None] | None = None,
    progress: bool = False,
) -> np.ndarray:
    """Per transition, of ``samples`` base chunks (``base_chunks`` draws), the one nearest the
    recorded expert chunk ``data.chunks`` (squared L2): a pair that agrees on the mode (module doc).

    ``start`` resumes from a saved ``Matched`` (the same draws in the same order, so the result
    equals an uninterrupted run's); ``after_draw`` receives the state after every draw."""
    if start is not None and not start.resumes(samples, data):
        raise ValueError(
            f"start: {start.draws} draws of chunks {start.chunks.shape} cannot resume {samples} draws of {data.chunks.shape}"
        )
    state = start
    first = 0 if state is None else state.draws
    bar = progress_bar((samples - first) * -(-len(data.obs) // batch), "base chunks", progress)
    for draw in range(first, samples):
        chunks = base_chunks(sample, data.obs, batch, draw, bar)
        dist = np.sum((chunks - data.chunks) ** 2, axis=(1, 2))
        if state is None:
            state = Matched(1, chunks, dist)
        else:
            closer = dist < state.dist
            state.chunks[closer], state.dist[closer] = chunks[closer], dist[closer]
            state.draws = draw + 1
        if after_draw is not None:
            after_draw(state)
    bar.close()
    assert state is not None  # samples >= 1 (CorrectionTrainConfig checks it)
    return state.chunks


def _inputs(data: Dataset, base: np.ndarray, ex: CorrectionExamples) -> tuple[jax.Array, ...]:
    """``(latest obs, base action, index, delay, target)`` of every example."""
    latest = data.obs[ex.transition + ex.index]
    return tuple(
        jnp.asarray(x)
        for x in (
            latest.astype(np.float32),
            base[ex.transition, ex.index].astype(np.float32),
            ex.index.astype(np.int32),
            ex.delay.astype(np.int32),
            data.chunks[ex.transition, ex.index].astype(np.float32),
        )
    )


def _loss(
    head: CorrectionHead, obs: jax.Array, base: jax.Array, index: jax.Array, delay: jax.Array, target: jax.Array
) -> jax.Array:
    corrected = base + head(obs, base, index, delay)
    return jnp.mean(jnp.sum((corrected - target) ** 2, axis=-1))


@nnx.jit
def _step(head: CorrectionHead, opt: nnx.Optimizer, *batch: jax.Array) -> jax.Array:
    loss, grads = nnx.value_and_grad(_loss)(head, *batch)
    opt.update(head, grads)
    return loss


_eval = nnx.jit(_loss)


@dataclasses.dataclass
class CorrectionResult:
    head: CorrectionHead  # at its best validation loss
    val_losses: list[float]  # held-out loss before training (the base alone) and after every epoch
    best_epoch: int  # the kept head's epoch; 0: the zero head (no correction) was kept
    base_val_loss: float  # the uncorrected base's held-out loss (the head's starting point)
    scores: dict[int, dict[int, float]] = dataclasses.field(default_factory=dict)  # closed loop: epoch -> d -> success


def train_correction(
    data: Dataset,
    base: np.ndarray,
    horizon: int,
    max_delay: int,
    cfg: CorrectionTrainConfig,
    obs_stats: tuple[np.ndarray, np.ndarray] | None = None,
    progress: bool = True,
    score: Score | None = None,
) -> CorrectionResult:
    """Fit a head to ``data`` given the base policy's chunks ``base [N, H, A]`` (one per
    transition, ``base_chunks``), for delays ``0..max_delay`` (the sweep's); ``obs_stats``: the base policy's observation statistics (the
    training rows' own when ``None``); ``score``: what ``selection="closed_loop"`` ranks the
    candidate heads by (module doc). Deterministic under ``cfg.seed``."""
    if max_delay < 0:
        raise ValueError(f"max_delay must be >= 0, got {max_delay}")
    if base.shape[:2] != (len(data.obs), horizon):
        raise ValueError(f"base must be [N={len(data.obs)}, H={horizon}, A], got {base.shape}")
    train_rows, val_rows = split_episodes(data, cfg.validation_fraction, cfg.seed)
    train = _inputs(data, base, delayed_examples(data, train_rows, horizon, max_delay, cfg.seed))
    val = _inputs(data, base, delayed_examples(data, val_rows, horizon, max_delay, cfg.seed + 1))
    n = len(train[0])
    if n < cfg.batch_size:
        raise ValueError(f"{n} training examples, fewer than batch_size={cfg.batch_size}")
    head = CorrectionHead(data.obs.shape[1], base.shape[2], horizon, cfg.head, rngs=nnx.Rngs(cfg.seed))
    mean, std = obs_stats if obs_stats is not None else obs_statistics(data.obs[train_rows])
    head.obs_mean.set_value(jnp.asarray(mean, jnp.float32))
    head.obs_std.set_value(jnp.asarray(std, jnp.float32))
    schedule = optax.cosine_decay_schedule(cfg.learning_rate, cfg.steps, alpha=0.05)
    opt = nnx.Optimizer(head, optax.adamw(schedule, weight_decay=cfg.weight_decay), wrt=nnx.Param)
    steps_per_epoch = n // cfg.batch_size
    epochs = -(-cfg.steps // steps_per_epoch)
    val_losses = [float(_eval(head, *val))]
    best, best_epoch = jax.tree.map(jnp.copy, nnx.state(head)), 0
    closed_loop = cfg.selection == "closed_loop"
    if closed_loop and score is None:
        raise ValueError("selection='closed_loop' needs score (a head -> its closed-loop success per delay)")
    candidates = {0: best} if closed_loop else {}
    keep_at = set(np.linspace(1, epochs, min(cfg.selection_candidates, epochs)).round().astype(int).tolist())
    rng, step = np.random.default_rng(cfg.seed), 0
    bar = progress_bar(cfg.steps, "correction head", progress)
    for epoch in range(1, epochs + 1):
        perm = rng.permutation(n)[: steps_per_epoch * cfg.batch_size].reshape(steps_per_epoch, cfg.batch_size)
        for batch in perm[: cfg.steps - step]:
            _step(head, opt, *(x[batch] for x in train))
            step += 1
            bar.update(1)
        val_losses.append(float(_eval(head, *val)))
        if closed_loop and epoch in keep_at:
            candidates[epoch] = jax.tree.map(jnp.copy, nnx.state(head))
        if not closed_loop and val_losses[-1] < min(val_losses[:-1]):
            best, best_epoch = jax.tree.map(jnp.copy, nnx.state(head)), epoch
        bar.set_postfix(epoch=epoch, val=f"{val_losses[-1]:.4f}")
    bar.close()
    scores: dict[int, dict[int, float]] = {}
    if closed_loop:
        for epoch, state in candidates.items():
            nnx.update(head, state)
            scores[epoch] = score(head)
        epochs_scored = list(scores)
        best_epoch = epochs_scored[pick_closed_loop([scores[e] for e in epochs_scored], cfg.selection_margin)]
        best = candidates[best_epoch]
    nnx.update(head, best)
    return CorrectionResult(head, val_losses, best_epoch, val_losses[0], scores)
