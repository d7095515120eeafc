"""What exact guidance's vector-Jacobian product keeps from its forward pass, and what it recomputes.

Reverse mode through a velocity field stores every intermediate its backward pass reads; on a
CPU the elementwise ones (GELU's derivative, the normalised and modulated activations) are memory
traffic as large as the activations and cost more to store and reload than to recompute inside
the backward's own fused loops. So while a guided sampler traces the field it differentiates
(``guided_vjp``), a field may checkpoint its blocks (``remat_active``; the Mixer checkpoints each
of its blocks, ``rtc.models.flow``) under ``GUIDANCE_REMAT``: a block keeps its input and its
matmuls' outputs (recomputing one would cost a matmul) and recomputes the rest. Per block, not
around the whole field: each block's checkpoint is a fusion boundary of its own, and a single
checkpoint around the field gained less (``docs/notes/2026-12-24-exact-rtc-against-the-official.md``
has the ablation). The recomputed values are the same operations on the same inputs, so the chunk
is the same; training's gradients are never rematerialised (their numbers, and the committed
results, stay as they were).
``benchmarks/official_rtc_speed.py`` measures the result.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterator

import jax

GUIDANCE_REMAT = jax.checkpoint_policies.dots_with_no_batch_dims_saveable

_GUIDED = contextvars.ContextVar("rtc_guided_vjp", default=False)


@contextlib.contextmanager
def guided_vjp() -> Iterator[None]:
    """The span in which a guided sampler traces the field whose VJP it takes."""
    token = _GUIDED.set(True)
    try:
        yield
    finally:
        _GUIDED.reset(token)


def remat_active() -> bool:
    """Whether the field being traced is one a guided sampler differentiates (``guided_vjp``)."""
    return _GUIDED.get()
