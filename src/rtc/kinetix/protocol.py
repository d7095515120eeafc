"""How Kinetix demonstrations are made: which PPO parameters act, and how their actions are drawn.

The choices side by side with the paper's pipeline (``src/generate_data.py`` and
``src/train_expert.py`` of Physical-Intelligence/real-time-chunking-kinetix, read, not copied):

| | ``DataProtocol()`` (the ``cpu`` preset; what every shipped result used) | ``DataProtocol.paper()`` (the official code) |
| --- | --- | --- |
| parameters per seed | its best-training-solve-rate parameters (``checkpoints="best"``) | one snapshot drawn at random among those whose training solve rate is >= 0.65 (``"eligible"``) |
| a seed with no such snapshot | kept if its best reaches the PPO preset's ``success_threshold`` | its argmax snapshot is chosen but masked out: it never acts |
| actions in the data | the Gaussian's mean, squashed (``actions="mean"``) | a draw of the Gaussian with the learned std, squashed (``"sampled"``); ``action_sample_std`` replaces the std |
| which seed drives an episode | drawn uniformly at every reset, among the kept seeds | the same, among the unmasked seeds |
| execution noise | N(0, 0.1) on the executed action | the same |
| actions outside the engine's bounds | recorded as the expert gives them: the shipped experts were trained without PPO's ``squash``, so their means are unbounded and the engine clips what it executes; ``clip_actions=True`` records the clipped action | none: the official experts are squashed into the bounds |

Where the official README and code disagree, the code is followed: its README speaks of the
"best" checkpoints, its data script draws at random among the eligible ones.

Three differences that remain by construction: the official code keeps a checkpoint every 20 of
its updates (65k steps each), ours every ``snapshot_every`` = 25 updates of 4096 steps (so
"random among the eligible" draws from a finer grid of a shorter run); the ``cpu-paper-data``
preset stops PPO once two of its three seeds have a snapshot at the eligibility rate, so a
kept seed draws among the few snapshots since it first reached the rate, where the official
65M-step runs draw among every snapshot that reached the rate, most of them from later,
better-trained phases (a seed still under the rate is masked out, by the official rule);
and our squash for the
thrusters is ``sigmoid(2x)`` (the official: ``sigmoid(x)``), so a fixed ``action_sample_std``
means twice the spread on a thruster that it does in the official code. A learned std is
consistent either way: it was learned under the squash it is used with.

Two more, in how transitions are cut from the episodes (``rtc.training.data``, the same for both
protocols): the official code steps 128 environments for 7,936 steps each with automatic resets
and keeps every step (so the episodes cut off at the end count, and the last H - 1 steps of each
environment start no chunk), ours steps rounds of whole episodes and keeps every step of each; and
a chunk that runs past its episode's end holds zeros from the action that ended the episode on
in the official code (that action included), the episode's last action repeated in ours.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import jax
import numpy as np

from rtc.kinetix.ppo import Snapshots
from rtc.training.config import cache_key

Actions = Literal["mean", "sampled"]
Checkpoints = Literal["best", "eligible"]

PAPER_ELIGIBLE_SOLVE_RATE = 0.65  # the official code's ``solve_rate_threshold``


@dataclasses.dataclass(frozen=True)
class DataProtocol:
    """The switches of ``rtc kinetix`` that decide how demonstrations are made (``--data-*``)."""

    actions: Actions = "mean"  # "mean": the expert's mean action; "sampled": a draw of its Gaussian
    action_sample_std: float | None = None  # with "sampled": this std instead of the learned one
    checkpoints: Checkpoints = "best"  # "best": each seed's best; "eligible": random among snapshots >= the rate
    eligible_solve_rate: float = PAPER_ELIGIBLE_SOLVE_RATE  # with "eligible": the training solve rate needed
    seed: int = 0  # draws the eligible snapshots
    # the recorded action clipped into the task's action bounds (what the engine executes of it): an
    # expert trained without PPO's ``squash`` (every shipped one) has an unbounded mean, e.g. 8 on a
    # motor whose engine limit is 1, and the flow policy would learn (and RTC guide) those excess units;
    # the official experts are squashed, so their data is inside the bounds by construction
    clip_actions: bool = False

    def __post_init__(self) -> None:
        if self.actions not in ("mean", "sampled"):
            raise ValueError(f"actions must be 'mean' or 'sampled', got {self.actions!r}")
        if self.checkpoints not in ("best", "eligible"):
            raise ValueError(f"checkpoints must be 'best' or 'eligible', got {self.checkpoints!r}")
        if self.action_sample_std is not None:
            if self.actions != "sampled":
                raise ValueError("action_sample_std needs actions='sampled' (a mean action draws nothing)")
            if not self.action_sample_std > 0:
                raise ValueError(f"action_sample_std must be > 0, got {self.action_sample_std}")
        if not 0.0 <= self.eligible_solve_rate <= 1.0:
            raise ValueError(f"eligible_solve_rate must be in [0, 1], got {self.eligible_solve_rate}")

    @staticmethod
    def paper(action_sample_std: float | None = None) -> DataProtocol:
        """The official pipeline's protocol (module doc)."""
        return DataProtocol("sampled", action_sample_std, "eligible", PAPER_ELIGIBLE_SOLVE_RATE)

    @property
    def is_default(self) -> bool:
        return self == DataProtocol()

    def tag(self) -> str:
        """A short fingerprint for cache keys: empty for the default, so older caches keep theirs."""
        if self.is_default:
            return ""
        record = dataclasses.asdict(self)
        if not self.clip_actions:  # a later switch: protocols from before it keep their tags
            del record["clip_actions"]
        return cache_key(record, length=8)


def choose_checkpoints(
    solve_rate: np.ndarray, threshold: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Per seed, which snapshot acts: ``(index [seeds], eligible [seeds])``.

    ``solve_rate`` ``[snapshots, seeds]`` (NaN: no episode ended, read as 0, as PPO's best does). A seed with
    snapshots at or above ``threshold`` gets one of them uniformly at random; a seed with none
    gets its argmax and ``eligible`` False, so that the caller masks it out (the official rule).
    Seeds are drawn in order from ``rng``, so the choice is reproducible from its seed."""
    rates = np.asarray(solve_rate, dtype=np.float64)
    if rates.ndim != 2 or rates.shape[0] == 0:
        raise ValueError(f"solve_rate must be [snapshots >= 1, seeds], got shape {rates.shape}")
    filled = np.nan_to_num(rates, nan=0.0)
    index = np.argmax(filled, axis=0)
    eligible = np.zeros(rates.shape[1], dtype=bool)
    for seed in range(rates.shape[1]):
        good = np.flatnonzero(filled[:, seed] >= threshold)
        if len(good):
            index[seed], eligible[seed] = rng.choice(good), True
    return index, eligible


def demonstrators(snapshots: Snapshots, protocol: DataProtocol) -> tuple[Any, dict[str, Any]]:
    """The acting parameters of the unmasked seeds, stacked ``[kept, ...]`` (``None`` when every
    seed is masked), and a record of the choice (per seed: the snapshot's update and solve rate,
    whether it was eligible), for the experts' metadata."""
    if snapshots.params is None or len(snapshots.update) == 0:
        raise ValueError(
            "checkpoints='eligible' needs PPO's snapshots (snapshots.msgpack beside the experts), and this run "
            "kept none: train anew (rtc kinetix train-expert), or use checkpoints='best'"
        )
    rng = np.random.default_rng(protocol.seed)
    index, eligible = choose_checkpoints(snapshots.solve_rate, protocol.eligible_solve_rate, rng)
    seeds = np.arange(len(index))
    record = {
        "checkpoints": "eligible",
        "eligible_solve_rate": protocol.eligible_solve_rate,
        "chosen_update": snapshots.update[index].tolist(),
        "chosen_solve_rate": np.nan_to_num(snapshots.solve_rate[index, seeds], nan=-1.0).tolist(),
        "eligible": eligible.tolist(),
        "kept": seeds[eligible].tolist(),
    }
    if not eligible.any():
        return None, record
    # float32 for acting, as the shipped experts are loaded (the snapshots keep the MLP in float16)
    params = jax.tree.map(lambda p: np.asarray(p, np.float32)[index[eligible], seeds[eligible]], snapshots.params)
    return params, record
