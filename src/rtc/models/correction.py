"""A2C2's per-step correction head (Sendai et al., "Leave No Observation Behind", arXiv 2509.23224).

A chunk is computed from an observation that is ``d + k`` steps old by the time its index ``k``
executes. The head restores closed-loop reactivity without retraining the base policy: at every
control step it reads

- the **latest observation** (normalised with the base policy's own statistics),
- the **base action** due at this step (the executed chunk's index ``k``),
- the step's **position in the chunk**, ``k``, as ``(cos, sin)(2 pi k / H)`` and ``k / H``,
- the **delay** the chunk was generated under, ``d / H`` (the paper conditions on the chunk's
  timing; with RTC the delay also sets how much of the chunk was frozen),

and adds its output, a residual, to the base action. The paper also feeds base-policy features
(the VLA's hidden state); a flow policy's features depend on the noise and the flow time, so they
are left out here: every input above is available to any policy.

The last layer starts at zero, so an untrained head *is* its base method, exactly (tested); the
head is trained afterwards on the base policy's chunks paired with the expert's action at
execution time (``rtc.training.correction``). Pure: ``features`` works on NumPy, JAX or torch
arrays (``xp``), ``correct`` on JAX arrays; the network is a small Flax NNX MLP, cheap next to a
chunk's inference (``benchmarks/correction_cost.py`` measures both).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any, NamedTuple

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np

from rtc.models import ObsNorm


@dataclasses.dataclass(frozen=True)
class CorrectionConfig:
    """The head's size: ``depth`` hidden layers of ``width`` (GELU)."""

    width: int = 128
    depth: int = 2

    def __post_init__(self) -> None:
        if self.width < 1 or self.depth < 1:
            raise ValueError(f"width and depth must be >= 1, got width={self.width}, depth={self.depth}")


TIME_FEATURES = 4  # cos, sin of the position's phase; position / H; delay / H


def time_features(index: Any, delay: Any, horizon: int, *, xp: Any = np) -> Any:
    """``[..., 4]``: the step's position ``index`` in its chunk and the chunk's ``delay``, both
    ``[...]`` integers, as the head reads them (module doc)."""
    k = xp.asarray(index) * 1.0
    phase = (2.0 * math.pi / horizon) * k
    return xp.stack([xp.cos(phase), xp.sin(phase), k / horizon, xp.asarray(delay) * 1.0 / horizon], -1)


def features(norm_obs: Any, base_action: Any, index: Any, delay: Any, horizon: int, *, xp: Any = np) -> Any:
    """The head's input ``[..., obs_dim + action_dim + 4]`` (module doc): the normalised latest
    observation ``[..., obs_dim]``, the base action ``[..., action_dim]``, position and delay."""
    parts = [norm_obs, base_action, time_features(index, delay, horizon, xp=xp)]
    parts = [xp.asarray(p, dtype=parts[1].dtype) for p in parts]
    if xp is np or xp is jnp:
        return xp.concatenate(parts, -1)
    return xp.cat(parts, -1)  # torch


class CorrectionHead(nnx.Module):
    """``head(obs, base_action, index, delay) -> residual`` ``[..., action_dim]``; the observation
    is normalised inside, with the statistics of the base policy (``obs_mean``, ``obs_std``)."""

    def __init__(self, obs_dim: int, action_dim: int, horizon: int, cfg: CorrectionConfig, *, rngs: nnx.Rngs) -> None:
        self.obs_dim, self.action_dim, self.horizon, self.cfg = obs_dim, action_dim, horizon, cfg
        sizes = [obs_dim + action_dim + TIME_FEATURES] + [cfg.width] * cfg.depth
        self.hidden = nnx.List([nnx.Linear(i, o, rngs=rngs) for i, o in itertools.pairwise(sizes)])
        self.out = nnx.Linear(cfg.width, action_dim, kernel_init=nnx.initializers.zeros, rngs=rngs)
        self.obs_mean = ObsNorm(jnp.zeros(obs_dim))
        self.obs_std = ObsNorm(jnp.ones(obs_dim))

    def __call__(self, obs: jax.Array, base_action: jax.Array, index: jax.Array, delay: jax.Array) -> jax.Array:
        norm = (obs - self.obs_mean[...]) / self.obs_std[...]
        x = features(norm, base_action, index, delay, self.horizon, xp=jnp)
        for layer in self.hidden:
            x = jax.nn.gelu(layer(x))
        return self.out(x)


Apply = Any  # (params, obs, base_action, index, delay) -> residual


def as_correction_fn(head: CorrectionHead) -> tuple[Apply, Any]:
    """``(apply, params)`` of a head, the shape the engine and ``correct`` take (params are a pytree)."""
    graph, params = nnx.split(head)

    def apply(p: Any, obs: jax.Array, base: jax.Array, index: jax.Array, delay: jax.Array) -> jax.Array:
        return nnx.merge(graph, p)(obs, base, index, delay)

    return apply, params


def correct(
    apply: Apply, params: Any, obs: jax.Array, base: jax.Array, index: jax.Array, delay: jax.Array
) -> jax.Array:
    """The executed action: ``base + head(latest obs, base, position, delay)``, ``[..., action_dim]``."""
    return base + apply(params, obs, base, index, delay)


class HeadWeights(NamedTuple):
    """A trained head's arrays, for a forward pass outside Flax (``apply_weights``)."""

    hidden: tuple[tuple[Any, Any], ...]  # (kernel [in, out], bias [out]) per hidden layer
    out: tuple[Any, Any]
    obs_mean: Any
    obs_std: Any
    horizon: int


def head_weights(head: CorrectionHead, to: Any = np.asarray) -> HeadWeights:
    """The head's arrays converted by ``to`` (NumPy by default; e.g. a torch tensor maker)."""
    state = nnx.to_pure_dict(nnx.state(head))
    layer = lambda v: (to(np.asarray(v["kernel"], np.float32)), to(np.asarray(v["bias"], np.float32)))  # noqa: E731
    hidden = tuple(layer(v) for _, v in sorted(state["hidden"].items()))
    stats = (to(np.asarray(state[k], np.float32)) for k in ("obs_mean", "obs_std"))
    return HeadWeights(hidden, layer(state["out"]), *stats, head.horizon)


def gelu(x: Any, *, xp: Any = np) -> Any:
    """``jax.nn.gelu``'s default (the tanh approximation), in any array library."""
    return 0.5 * x * (1.0 + xp.tanh(math.sqrt(2.0 / math.pi) * (x + 0.044715 * x**3)))


def apply_weights(w: HeadWeights, obs: Any, base: Any, index: Any, delay: Any, *, xp: Any = np) -> Any:
    """The head's residual from its arrays, equal to ``CorrectionHead.__call__`` (tested)."""
    x = features((obs - w.obs_mean) / w.obs_std, base, index, delay, w.horizon, xp=xp)
    for kernel, bias in w.hidden:
        x = gelu(x @ kernel + bias, xp=xp)
    kernel, bias = w.out
    return x @ kernel + bias


def corrector(head: CorrectionHead) -> Any:
    """The runtime's per-step correction (``rtc.runtime.execution.Corrector``) of a head:
    ``(obs, base action [A], position, d) -> executed action [A]`` in NumPy (one small MLP per
    ``get_action``: a JAX call would cost more in dispatch than the whole forward pass). The
    observation is read as a flat ``[O]`` vector (a scalar is ``[1]``). It runs where the control
    loop runs: robot-side of any server, since it reads every step's observation and must answer
    within the control period."""
    w = head_weights(head)

    def run(obs: Any, base: np.ndarray, index: int, delay: int) -> np.ndarray:
        flat = np.ravel(np.asarray(obs, np.float32))
        b = np.asarray(base, np.float32)
        out = b + apply_weights(w, flat, b, np.asarray(index), np.asarray(delay))
        return out.astype(np.asarray(base).dtype)

    return run
