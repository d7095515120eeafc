"""A policy's action space against the robot's: normalisation and relative (delta) actions.

Real policies do not act in the robot's raw units. openpi's pi0 / pi0.5 and LeRobot's policies
normalise actions with dataset statistics, and some predict joint actions as deltas from the
state the chunk was planned from while the gripper stays absolute. The robot, the runtime and the
server's wire speak *robot units* (absolute targets); the model samples and is guided in *model
space*:

    model = (robot - offset(state) - shift) / scale      robot = model * scale + shift + offset(state)

where ``offset(state)[j]`` is ``state[state_index[j]]`` for a relative dimension and 0 for an
absolute one, and ``shift``, ``scale`` come from the normalisation: ``mean_std`` gives
``(x - mean) / (std + eps)`` and ``quantile`` gives ``2 (x - q01) / (q99 - q01 + eps) - 1``, the
formulas openpi's ``Normalize`` uses (deltas first, then normalisation, as its transforms run).

RTC's frozen prefix is the rest of the previous chunk, which the robot holds in robot units. It
must enter the model's space relative to the state of the *new* observation, the one the new
chunk is planned from: converted with the old state, a relative prefix is off by how far the
robot moved, and the guidance pulls the new chunk towards actions the robot will not execute
(LeRobot's ``reanchor_relative_rtc_prefix`` exists for this). ``ActionSpacePolicy`` does the
conversion once, with the new observation's state, on whichever side runs the model.

Pure and array-library agnostic: the conversions take NumPy, JAX or torch arrays (``xp``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, Literal

import numpy as np

EPS = 1e-6  # openpi's, in both normalisations


@dataclasses.dataclass(frozen=True)
class ActionSpace:
    """The model's action space (module doc). ``shift``, ``scale``: ``[action_dim]``;
    ``state_index``: per action dimension, the state entry it is relative to, or None (absolute)."""

    shift: tuple[float, ...]
    scale: tuple[float, ...]
    state_index: tuple[int | None, ...] = ()  # () : every dimension absolute

    def __post_init__(self) -> None:
        a = len(self.shift)
        if len(self.scale) != a or (self.state_index and len(self.state_index) != a):
            raise ValueError(
                f"shift, scale and state_index must each have action_dim = {a} entries, "
                f"got {len(self.shift)}, {len(self.scale)} and {len(self.state_index)}"
            )
        if not all(np.isfinite(self.shift)) or not all(np.isfinite(s) and s > 0 for s in self.scale):
            raise ValueError(f"shift must be finite and scale finite and > 0, got {self.shift} and {self.scale}")
        if any(i is not None and i < 0 for i in self.state_index):
            raise ValueError(f"state_index entries must be >= 0 or None, got {self.state_index}")

    @classmethod
    def mean_std(
        cls, mean: Sequence[float], std: Sequence[float], state_index: Sequence[int | None] = ()
    ) -> ActionSpace:
        return cls(tuple(map(float, mean)), tuple(float(s) + EPS for s in std), tuple(state_index))

    @classmethod
    def quantile(
        cls, q01: Sequence[float], q99: Sequence[float], state_index: Sequence[int | None] = ()
    ) -> ActionSpace:
        half = [(float(hi) - float(lo) + EPS) / 2 for lo, hi in zip(q01, q99, strict=True)]
        return cls(tuple(float(lo) + h for lo, h in zip(q01, half, strict=True)), tuple(half), tuple(state_index))

    @classmethod
    def fit(cls, chunks: Any, states: Any = None, state_index: Sequence[int | None] = ()) -> ActionSpace:
        """``mean_std`` of demonstrations: ``chunks [N, H, A]`` in robot units (made relative first,
        to ``states [N, S]``, the state each chunk was planned from, where ``state_index`` says
        so), statistics over every action of every chunk, as a dataset's are."""
        chunks = np.asarray(chunks)  # statistics in the data's own precision, as a dataset's are computed
        a = chunks.shape[-1]
        index = tuple(state_index)
        if any(i is not None for i in index) and states is None:
            raise ValueError("a relative action space is fitted from the states its chunks were planned from")
        offsets = [np.zeros(chunks.shape[0], chunks.dtype) if i is None else np.asarray(states)[:, i] for i in index]
        rel = chunks - np.stack(offsets, axis=-1)[:, None, :] if index else chunks
        if rel.shape[-1] != a:
            raise ValueError(f"state_index must have action_dim = {a} entries, got {len(index)}")
        return cls.mean_std(rel.mean(axis=(0, 1)), rel.std(axis=(0, 1)), index)

    def check_use(self, action_dim: int, state_of: Any) -> None:
        """What every user of the space needs: its dimensions are the policy's, and a relative
        space has ``state_of`` (an observation -> the state its dimensions are relative to)."""
        if self.action_dim != action_dim:
            raise ValueError(f"action_space has {self.action_dim} dimensions, the policy {action_dim}")
        if self.relative and state_of is None:
            raise ValueError("a relative action_space needs state_of (an observation -> the robot state)")

    @property
    def action_dim(self) -> int:
        return len(self.shift)

    @property
    def relative(self) -> bool:
        return any(i is not None for i in self.state_index)

    def offset(self, state: Any, *, xp: Any = np) -> Any:
        """``[..., action_dim]``: what a relative dimension is relative to (0 for an absolute one)."""
        if not self.relative:
            return 0.0
        gather = [0 if i is None else i for i in self.state_index]
        mask = xp.asarray([0.0 if i is None else 1.0 for i in self.state_index])
        return state[..., gather] * mask

    def to_model(self, chunk: Any, state: Any, *, xp: Any = np) -> Any:
        """Robot units ``[..., H, A]`` -> the model's space, relative to ``state [..., S]``."""
        return (chunk - self._expand(self.offset(state, xp=xp)) - xp.asarray(self.shift)) / xp.asarray(self.scale)

    def to_robot(self, chunk: Any, state: Any, *, xp: Any = np) -> Any:
        """The model's space ``[..., H, A]`` -> robot units, relative to ``state [..., S]``."""
        return chunk * xp.asarray(self.scale) + xp.asarray(self.shift) + self._expand(self.offset(state, xp=xp))

    @staticmethod
    def _expand(offset: Any) -> Any:
        return offset if isinstance(offset, float) else offset[..., None, :]


StateOf = Callable[[Any], Any]  # an observation -> the robot state the relative dimensions refer to
# which state the previous chunk's rest enters the model's space relative to: the new
# observation's (the contract, ``ActionSpacePolicy``), the one its own chunk was planned from, or
# none (not converted): the last two are the mistakes the contract prevents, kept to measure them
Anchor = Literal["new", "old", "none"]


class ActionSpacePolicy:
    """A policy that works in an ``ActionSpace`` behind the robot-units contract: the previous chunk
    comes in robot units and enters the model's space relative to the new observation's state
    (``state_of(obs)``); the chunk goes back to robot units relative to that same state."""

    def __init__(self, policy: Any, action_space: ActionSpace, state_of: StateOf | None = None) -> None:
        action_space.check_use(policy.action_dim, state_of)
        self.policy, self.action_space, self.state_of = policy, action_space, state_of
        self.horizon, self.action_dim = policy.horizon, policy.action_dim
        self.method = getattr(policy, "method", None)

    def _state(self, obs: Any) -> np.ndarray | None:
        return None if self.state_of is None else np.asarray(self.state_of(obs), np.float64)

    def _prev_to_model(self, prev_chunk: Any, state: np.ndarray | None) -> np.ndarray | None:
        if prev_chunk is None:
            return None
        return self.action_space.to_model(np.asarray(prev_chunk, np.float64), state).astype(np.float32)

    def _to_robot(self, chunk: Any, state: np.ndarray | None) -> np.ndarray:
        return self.action_space.to_robot(np.asarray(chunk, np.float64), state).astype(np.float32)

    def infer(self, obs: Any, prev_chunk: Any, inference_delay: int, execution_horizon: int) -> np.ndarray:
        state = self._state(obs)
        chunk = self.policy.infer(obs, self._prev_to_model(prev_chunk, state), inference_delay, execution_horizon)
        return self._to_robot(chunk, state)

    def infer_batch(
        self,
        obs: Sequence[Any],
        prev_chunks: Sequence[Any] | None,
        inference_delays: Sequence[int],
        execution_horizons: Sequence[int],
    ) -> np.ndarray:
        """Several requests in one call (the server's dynamic batching), each converted with its
        own observation's state; one at a time when the wrapped policy does not batch. Written
        here, not passed through: the wrapped policy's own would answer in the model's space."""
        states = [self._state(o) for o in obs]
        prevs = (
            None
            if prev_chunks is None
            else [self._prev_to_model(p, st) for p, st in zip(prev_chunks, states, strict=True)]
        )
        if hasattr(self.policy, "infer_batch"):
            chunks = self.policy.infer_batch(obs, prevs, inference_delays, execution_horizons)
        else:
            rows = zip(obs, prevs or [None] * len(obs), inference_delays, execution_horizons, strict=True)
            chunks = [self.policy.infer(*row) for row in rows]
        return np.stack([self._to_robot(c, st) for c, st in zip(chunks, states, strict=True)])

    def __getattr__(self, name: str) -> Any:  # compile, close, timings, ... of the wrapped policy
        if name == "policy":  # not set yet: no recursion
            raise AttributeError(name)
        return getattr(self.policy, name)
