"""Checkpoints: Flax msgpack files of the whole model state (parameters and observation
statistics) plus a JSON sidecar."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import flax.nnx as nnx
import jax
import jax.numpy as jnp
from flax import serialization

from rtc.models import FlowMixer, MixerConfig


def save_checkpoint(path: Path, model: nnx.Module, meta: dict[str, Any]) -> None:
    """The whole model state (parameters and observation statistics) as Flax msgpack (``path``),
    ``meta`` (configs, dims, losses) as JSON beside it. Each file is written whole or not at all
    (a temporary name per process, then a rename): shards on a shared filesystem that train the
    same deterministic policy at once never read a half-written one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(path.with_suffix(".json"), json.dumps(meta, indent=2, sort_keys=True).encode())
    write_atomically(path, serialization.to_bytes(nnx.to_pure_dict(nnx.state(model))))


def write_atomically(path: Path, data: bytes) -> None:
    """``path`` holds ``data`` whole or keeps what it had: a reader never sees half a file."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def load_checkpoint(path: Path, obs_dim: int, action_dim: int, model_cfg: MixerConfig) -> FlowMixer:
    return load_state(path, FlowMixer(obs_dim, action_dim, model_cfg, rngs=nnx.Rngs(0)))


def load_state(path: Path, module: Any) -> Any:
    """``module`` (an ``nnx.Module`` of the right shapes) with the state saved in ``path``."""
    nnx.update(module, restore_state(nnx.state(module), serialization.msgpack_restore(path.read_bytes())))
    return module


def restore_state(state: Any, saved: Any) -> Any:
    """``state`` (an ``nnx.State``, the template of shapes and structure) holding ``saved``, the
    serialised form of ``nnx.to_pure_dict`` of a state like it; changed in place and returned."""
    nnx.replace_by_pure_dict(state, serialization.from_state_dict(nnx.to_pure_dict(state), saved))
    return state


def with_params(model: FlowMixer, params: Any) -> FlowMixer:
    """A copy of ``model`` carrying ``params`` (e.g. the EMA or an early snapshot); the observation
    statistics are kept."""
    graphdef, state = nnx.split(model)
    new = nnx.merge(graphdef, jax.tree.map(jnp.copy, state))
    nnx.update(new, params)
    return new
