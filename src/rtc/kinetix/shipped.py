"""PPO experts shipped with the package, so ``rtc kinetix run`` skips the hours of PPO on a CPU.

A shipped expert is two files in ``rtc/kinetix/experts/``: ``<level>.msgpack`` (what acting needs:
the surviving seeds' actor MLPs, stacked on axis 0, in float16, and their observation statistics,
exploration ``log_std`` (for sampled demonstrations; experts shipped before it was kept lack it)
and, for an expert trained with ``squash``, action bounds in float32; the critic stays behind:
``rtc.kinetix.ppo.acting_params``) and ``<level>.json`` (the PPO
config it was trained with, the sha256 of the level file, the training curve's summary and the
mean-action solve rate in float32 and float16, paired on the same noise).

It is used only for the PPO config it was trained with (a preset or a ``--ppo-*`` flag that changes
the config trains anew, as the cache does) and only against the level file it was trained on: a
different file (an edited level, another version of the benchmark) is refused with the two hashes,
because an expert of another world silently produces wrong demonstrations.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from rtc.kinetix.ppo import PPOConfig, config_record, restore_tree

SHIPPED_DIR = Path(__file__).with_name("experts")
MAX_BYTES = 2_000_000  # per level
FLOAT16_TOLERANCE = 0.02  # largest change of the mean-action solve rate that float16 may cause
MIN_SOLVE_RATE = 0.5  # an expert is shipped only if its mean action solves this often (float32)


def file_sha256(path: str | os.PathLike[str]) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def as_float32(params: dict[str, Any]) -> dict[str, Any]:
    return jax.tree.map(lambda p: np.asarray(p, np.float32), params)


def _paths(level: str, folder: Path) -> tuple[Path, Path]:
    return folder / f"{level}.msgpack", folder / f"{level}.json"


def save_expert(
    level: str, params: dict[str, Any], meta: dict[str, Any], level_file: Path, folder: Path = SHIPPED_DIR
) -> Path:
    """Write ``params`` (already ``acting_params``) and ``meta`` plus the level file's sha256;
    refuses a file over ``MAX_BYTES``. Returns the parameter file."""
    blob = serialization.to_bytes(params)
    if len(blob) > MAX_BYTES:
        raise ValueError(
            f"{level}: the expert is {len(blob):,} bytes, over the {MAX_BYTES:,} a shipped expert may take"
        )
    folder.mkdir(parents=True, exist_ok=True)
    params_path, meta_path = _paths(level, folder)
    params_path.write_bytes(blob)
    full = {
        **meta,
        "level": level,
        "level_sha256": file_sha256(level_file),
        "params_sha256": hashlib.sha256(blob).hexdigest(),
    }
    meta_path.write_text(json.dumps(full, indent=1, sort_keys=True) + "\n")
    return params_path


def shipped_meta(level: str, folder: Path = SHIPPED_DIR) -> dict[str, Any] | None:
    meta_path = _paths(level, folder)[1]
    return json.loads(meta_path.read_text()) if meta_path.exists() else None


def shipped_for(level: str, ppo: PPOConfig, folder: Path = SHIPPED_DIR) -> dict[str, Any] | None:
    """The shipped expert's metadata if one exists for ``level`` and was trained with this PPO
    config (compared by ``config_record``); ``None`` means: train (or read PPO's cache) instead."""
    known = shipped_meta(level, folder)
    return known if known is not None and known.get("ppo") == config_record(ppo) else None


def load_expert(level: str, level_file: Path, folder: Path = SHIPPED_DIR) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(float32 params, meta)`` of the shipped expert; a level file other than the one it was
    trained on (by sha256) or a damaged parameter file is refused."""
    meta = shipped_meta(level, folder)
    if meta is None:
        raise FileNotFoundError(f"no shipped expert for {level} in {folder}")
    found = file_sha256(level_file)
    if found != meta["level_sha256"]:
        raise ValueError(
            f"the shipped expert for {level} was trained on a level file with sha256 {meta['level_sha256']}, "
            f"but {level_file} has sha256 {found}: an expert of another world would make wrong demonstrations. "
            "Use the paper's level file, or pass --retrain-experts to train one with PPO on this file"
        )
    blob = _paths(level, folder)[0].read_bytes()
    if hashlib.sha256(blob).hexdigest() != meta["params_sha256"]:
        raise ValueError(f"{folder / (level + '.msgpack')} does not match its {level}.json (damaged or replaced)")
    return as_float32(restore_tree(serialization.msgpack_restore(blob))), meta
