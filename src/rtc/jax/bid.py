"""Bidirectional decoding (BID; Liu et al. 2024), the paper's strongest baseline (section 5.2).

BID draws ``num_samples`` chunks from the policy and keeps, per batch element, the one that
minimises a backward coherence loss against the previous chunk, plus (optionally) a forward
contrast loss that prefers samples close to the strong policy's likely modes and far from a weak
policy's. Choices, where the papers leave room:

- backward loss: ``sum_i W_i ||a_i - prev_i||_2`` with W the ``"exp"`` prefix mask over the
  overlap, as in the RTC paper's own BID baseline (BID's paper uses a geometric decay);
- forward loss: positives are the ``mode_size`` (K) strong samples with the lowest backward
  loss, negatives the K weak samples with the lowest backward loss; a candidate's contrast is its
  horizon-summed L2 distance to the positives minus that to the negatives, *summed* over the K
  and divided by the number of candidates N, then added to the backward loss: the official
  code's ``bid_action`` (``src/model.py``). The RTC paper does not write the normalisation; a
  mean over K (what this module did before) weights the contrast N/K times more (16/3 at the
  official N = 16) and picks other candidates;
- the weak policy samples from the same noise as the strong one (common random numbers), so the
  contrast measures the policies, not the noise.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from rtc.jax.sampling import VelocityFn, sample_flow
from rtc.masks import prefix_weights
from rtc.methods import BID_MODE_SIZE
from rtc.validation import check_chunk_args, check_chunk_ndim, check_num_steps, check_shape


def _sample_many(velocity_fn: VelocityFn, obs: Any, noise: jax.Array, num_steps: Any) -> jax.Array:
    """``[num_samples, batch, H, A]`` noise -> as many chunks, in one batched call of the field."""
    n, b = noise.shape[:2]
    tiled_obs = jax.tree.map(lambda o: jnp.concatenate([o] * n, axis=0), obs)
    flat = sample_flow(velocity_fn, tiled_obs, noise.reshape((n * b, *noise.shape[2:])), num_steps)
    return flat.reshape(noise.shape)


def backward_loss(chunks: jax.Array, prev_chunk: jax.Array, weights: jax.Array) -> jax.Array:
    """``[n, batch, H, A]`` candidates vs ``[batch, H, A]`` previous chunk -> ``[n, batch]``."""
    w = weights[None, None, :]
    safe_prev = jnp.where(w[..., None] > 0, prev_chunk[None], chunks)
    dist = jnp.linalg.norm(chunks - safe_prev, axis=-1)
    return jnp.sum(dist * w, axis=-1)


def _lowest(losses: jax.Array, chunks: jax.Array, k: int) -> jax.Array:
    """The k chunks with the lowest loss per batch element: ``[k, batch, H, A]``."""
    idx = jax.lax.top_k(-losses.T, k)[1].T
    return jnp.take_along_axis(chunks, idx[:, :, None, None], axis=0)


def _summed_distance(chunks: jax.Array, refs: jax.Array) -> jax.Array:
    """Horizon-summed L2 distance summed over refs: ``[n, b, H, A] x [k, b, H, A] -> [n, b]``."""
    dist = jnp.linalg.norm(chunks[:, None] - refs[None], axis=-1)  # [n, k, b, H]
    return jnp.sum(dist, axis=(1, 3))


def forward_loss(strong: jax.Array, weak: jax.Array, strong_bwd: jax.Array, weak_bwd: jax.Array, k: int) -> jax.Array:
    """BID's contrast term for each of the N strong candidates, divided by N: ``[n, batch]``."""
    positives = _lowest(strong_bwd, strong, k)
    negatives = _lowest(weak_bwd, weak, k)
    return (_summed_distance(strong, positives) - _summed_distance(strong, negatives)) / strong.shape[0]


def sample_bid(
    velocity_fn: VelocityFn,
    obs: Any,
    noise: jax.Array,
    prev_chunk: jax.Array,
    inference_delay: Any,
    execution_horizon: Any,
    num_steps: Any,
    mode_size: int = BID_MODE_SIZE,
    weak_velocity_fn: VelocityFn | None = None,
) -> jax.Array:
    """Bidirectional decoding. ``noise``: ``[num_samples, batch, horizon, action_dim]``.

    Returns the selected chunk per batch element, ``[batch, horizon, action_dim]``. Without
    ``weak_velocity_fn`` it is rejection sampling on the backward loss alone.
    """
    check_chunk_ndim("noise", noise.shape, ndim=4)
    check_num_steps(num_steps)
    check_shape("prev_chunk", prev_chunk.shape, noise.shape[1:])
    check_chunk_args(inference_delay, execution_horizon, noise.shape[2])
    num_samples = noise.shape[0]
    if weak_velocity_fn is not None and not 1 <= mode_size <= num_samples:
        raise ValueError(f"mode_size must satisfy 1 <= mode_size <= num_samples = {num_samples}, got {mode_size}")
    weights = prefix_weights(inference_delay, execution_horizon, noise.shape[2], "exp", xp=jnp)
    prev_chunk = prev_chunk.astype(noise.dtype)

    strong = _sample_many(velocity_fn, obs, noise, num_steps)
    loss = backward_loss(strong, prev_chunk, weights)
    if weak_velocity_fn is not None:
        weak = _sample_many(weak_velocity_fn, obs, noise, num_steps)
        loss = loss + forward_loss(strong, weak, loss, backward_loss(weak, prev_chunk, weights), mode_size)
    best = jnp.argmin(loss, axis=0)  # [batch]
    return jnp.take_along_axis(strong, best[None, :, None, None], axis=0)[0]
