"""Algorithm 1's timeline, defined once for both clocks: when chunks are inferred, and how the chunks
that overlap on it are mixed.

The runtime (``rtc.runtime``: a chunk starts when the previous one has landed and enough actions
ran) and the benchmark engine (``rtc.bench.engine``: the same protocol as closed-form step
arithmetic over a buffer of chunks) read these functions, as the tests that hold the two equal
step for step do. NumPy or JAX, following the inputs (``xp``), like ``rtc.masks``.

- ``min_interval``: the fewest control steps between two inference starts. ``s_min`` for every
  method that executes ``s`` actions of a chunk, 1 for dense temporal ensembling, which infers as
  often as it can (at least one step apart, so that a zero-delay simulated clock still advances).
- ``inference_interval``: the steps between starts on the simulated clock, where an inference takes
  exactly ``d`` steps: ``max(d, min_interval)``. With ``s >= d`` (the protocol's ``s = max(d,
  s_min)``) that is ``s``; dense TE starts again as soon as the last one landed, every ``max(d, 1)``.
- ``first_start``: the step of the first inference after step 0's (whose chunk is ready at once).
- ``ensemble_weights``: temporal ensembling's weights (ACT, Zhao et al. 2023) over the chunks that
  cover a step, ``exp(-decay * k)`` normalised, ``k = 0`` for the oldest.
- ``executed_action``: the action a step executes from every buffered chunk's plan for it: the
  newest live chunk's (switching: naive, every guided method, synchronous) or the ensemble of the
  live ones (temporal ensembling). The runtime calls it on the chunks it holds, the engine on its
  ring buffer.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rtc.methods import ENSEMBLE_DECAY

_NEVER = 1 << 30  # a chunk start no step reaches


def headline_horizon(inference_delay: int) -> int:
    """The shortest execution horizon real-time operation allows, ``s = max(1, d)``: the paper's
    Figure-5 protocol and every sweep's headline cell."""
    return max(1, inference_delay)


def min_interval(dense: bool, min_execution_horizon: Any) -> Any:
    """The fewest steps between two inference starts (module doc)."""
    return 1 if dense else min_execution_horizon


def inference_interval(dense: bool, inference_delay: Any, execution_horizon: Any, *, xp: Any = np) -> Any:
    """Steps between inference starts when each takes ``inference_delay`` steps (module doc)."""
    return xp.maximum(inference_delay, min_interval(dense, execution_horizon))


def first_start(dense: bool, execution_horizon: Any) -> Any:
    """The step of the first inference after step 0's."""
    return min_interval(dense, execution_horizon)


def ensemble_weights(rank: Any, live: Any = None, decay: float = ENSEMBLE_DECAY, *, xp: Any = np) -> Any:
    """Normalised ``exp(-decay * rank)`` over the ``live`` chunks (all when ``None``); ``rank`` 0 is
    the oldest live chunk. Zero where not live; all zeros when none is."""
    w = xp.exp(-decay * xp.asarray(rank, dtype=xp.float32 if xp is not np else np.float64))
    if live is not None:
        w = xp.where(live, w, 0.0)
    return w / xp.maximum(w.sum(), 1e-12)


def executed_action(
    plans: Any, live: Any, starts: Any, ensemble: bool, decay: float = ENSEMBLE_DECAY, *, xp: Any = np
) -> tuple[Any, Any]:
    """The action at a step (module doc). ``plans`` ``[..., K, A]``: each of ``K`` buffered chunks'
    action for this step (any value where not live); ``live`` ``[K]``: landed and covering the
    step; ``starts`` ``[K]``: the step each chunk's inference started (its age). Returns
    ``(action [..., A], index of the newest live chunk)``; with no live chunk the action is
    meaningless and the caller holds the last one."""
    newest = xp.argmax(xp.where(live, starts, -_NEVER))
    if not ensemble:
        return xp.take(plans, newest, axis=-2), newest
    rank = xp.argsort(xp.argsort(xp.where(live, starts, _NEVER)))  # 0 = oldest live
    return xp.einsum("k,...ka->...a", ensemble_weights(rank, live, decay, xp=xp), plans), newest
