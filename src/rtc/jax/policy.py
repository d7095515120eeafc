"""``VelocityPolicy``: any JAX velocity field ``v(obs, x_t, t)`` as a runtime policy
(``rtc.runtime.Policy``: NumPy in, NumPy out), sampling through ``rtc.jax.sample_chunk``.

Re-exported as ``rtc.runtime.VelocityPolicy``; it lives here, beside the samplers, because it is
the one runtime piece that needs JAX.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from rtc.jax.methods import sample_chunk
from rtc.methods import BID_MODE_SIZE, BID_SAMPLES, FLOW_STEPS, GUIDANCE_LIMIT, POLICY_METHODS, get_method


class VelocityPolicy:
    """Turns a JAX velocity field ``v(obs, x_t, t)`` and a method name into a runtime policy.

    ``method``: one of ``rtc.methods.POLICY_METHODS`` -- ``"naive"`` (plain sampling, ignores
    ``prev_chunk``) or a method that reads the previous chunk (``"rtc"``, ``"hard"``, ``"bid"``,
    ...; ``"bid_weak"`` needs ``weak_velocity_fn``, ``"training_time"`` a field that accepts
    per-token ``t [batch, horizon]``). Methods that differ only in execution (``te_*``,
    ``synchronous``) use a ``"naive"`` policy: ``rtc.methods.Method.policy_method``. Any method
    samples plainly when ``prev_chunk`` is None. ``obs`` is one unbatched observation (a pytree);
    each call draws fresh noise from ``seed``. One jitted function per method serves every delay
    (d and s are traced).
    """

    def __init__(
        self,
        velocity_fn: Callable[..., Any],
        horizon: int,
        action_dim: int,
        method: str = "rtc",
        num_steps: int = FLOW_STEPS,
        max_guidance_weight: float = GUIDANCE_LIMIT,
        bid_samples: int = BID_SAMPLES,
        mode_size: int = BID_MODE_SIZE,
        weak_velocity_fn: Callable[..., Any] | None = None,
        seed: int = 0,
    ) -> None:
        spec = get_method(method, among=POLICY_METHODS)
        spec.weak_field(weak_velocity_fn)  # fail at construction, not at the first guided call
        self.horizon, self.action_dim, self.method, self._spec = horizon, action_dim, method, spec
        self._key = jax.random.key(seed)
        shape = (1, horizon, action_dim)

        def sample(obs: Any, key: Any, prev: Any, d: Any, s: Any) -> Any:
            return sample_chunk(
                spec,
                velocity_fn,
                obs,
                key,
                prev,
                d,
                s,
                num_steps,
                shape,
                max_guidance_weight=max_guidance_weight,
                bid_samples=bid_samples,
                bid_mode_size=mode_size,
                weak_velocity_fn=weak_velocity_fn,
            )

        self._plain = jax.jit(lambda obs, key: sample(obs, key, None, 0, horizon))
        self._guided = jax.jit(sample)
        self._compiled = False

        def one(obs: Any, key: Any, prev: Any, d: Any, s: Any) -> Any:  # one request of a batch
            single = jax.tree.map(lambda x: x[None], obs)
            return sample(single, key, None if prev is None else prev[None], d, s)[0]

        # vmapped over requests, each with its own noise, delay and execution horizon
        self._plain_many = jax.jit(jax.vmap(lambda obs, key: one(obs, key, None, 0, horizon)))
        self._guided_many = jax.jit(jax.vmap(one))

    def compile(self, obs: Any, batch_sizes: Sequence[int] = ()) -> None:
        """Run every path once for one unbatched ``obs``, on a throwaway key: the plain and guided
        samplers and the ops around them, and the padded batches ``infer_batch`` runs for
        ``batch_sizes``. It draws none of the policy's noise, so a server that warms up answers its
        first request exactly as a fresh policy would, and no compilation lands in a later call."""
        _, key = jax.random.split(jax.random.key(0))
        prev = np.zeros((self.horizon, self.action_dim), np.float32)
        guided = [(prev, 1, max(1, self.horizon // 2))] if self._spec.uses_prev_chunk else []
        for p, d, s in [(None, 0, self.horizon), *guided]:
            self._sample_one(obs, p, d, s, key)
            for size in sorted({1 << (n - 1).bit_length() for n in batch_sizes if n > 1}):
                self._sample_many([obs] * size, None if p is None else [p] * size, [d] * size, [s] * size, [key] * size)
        self._compiled = True

    def infer(
        self, obs: Any, prev_chunk: np.ndarray | None, inference_delay: int, execution_horizon: int
    ) -> np.ndarray:
        if not self._compiled:  # the first call compiles the guided path too, not the chunk after it
            self.compile(obs)
        self._key, key = jax.random.split(self._key)
        return self._sample_one(obs, prev_chunk, inference_delay, execution_horizon, key)

    def _sample_one(self, obs: Any, prev_chunk: np.ndarray | None, d: int, s: int, key: Any) -> np.ndarray:
        batched = jax.tree.map(lambda x: jnp.asarray(x)[None], obs)
        if prev_chunk is None or not self._spec.uses_prev_chunk:
            out = self._plain(batched, key)
        else:
            prev = jnp.asarray(prev_chunk, jnp.float32)[None]
            out = self._guided(batched, key, prev, jnp.int32(d), jnp.int32(s))
        return np.asarray(out[0])

    def infer_batch(
        self,
        obs: Sequence[Any],
        prev_chunks: Sequence[np.ndarray] | None,
        inference_delays: Sequence[int],
        execution_horizons: Sequence[int],
    ) -> np.ndarray:
        """``[batch, horizon, action_dim]``: ``infer`` for several requests in one call, each with
        its own noise (drawn in order, as that many ``infer`` calls would), delay and execution
        horizon; ``prev_chunks`` is None when none has a previous chunk. The batch is padded to the
        next power of two, so a server that batches compiles only a few sizes."""
        keys = []
        for _ in range(len(obs)):
            self._key, key = jax.random.split(self._key)
            keys.append(key)
        return self._sample_many(obs, prev_chunks, inference_delays, execution_horizons, keys)

    def _sample_many(
        self,
        obs: Sequence[Any],
        prev_chunks: Sequence[np.ndarray] | None,
        inference_delays: Sequence[int],
        execution_horizons: Sequence[int],
        keys: Sequence[Any],
    ) -> np.ndarray:
        n = len(obs)
        size = 1 << (n - 1).bit_length()

        def padded(items: Sequence[Any]) -> list[Any]:
            return [*items, *[items[0]] * (size - n)]

        stacked = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *padded(obs))
        key_batch = jnp.stack(padded(keys))
        if prev_chunks is None or not self._spec.uses_prev_chunk:
            out = self._plain_many(stacked, key_batch)
        else:
            prev = jnp.asarray(np.stack(padded(prev_chunks)), jnp.float32)
            d = jnp.asarray(padded(inference_delays), jnp.int32)
            s = jnp.asarray(padded(execution_horizons), jnp.int32)
            out = self._guided_many(stacked, key_batch, prev, d, s)
        return np.asarray(out[:n])
