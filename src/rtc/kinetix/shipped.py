"""PPO experts shipped with the package, so ``rtc kinetix run`` skips the hours of PPO on a CPU.

A shipped expert is files in ``rtc/kinetix/experts/``: ``<level>.msgpack`` (what acting needs:
the surviving seeds' actor MLPs, stacked on axis 0, in float16, and their observation statistics,
exploration ``log_std`` (for sampled demonstrations; experts shipped before it was kept lack it)
and, for an expert trained with ``squash``, action bounds in float32; the critic stays behind:
``rtc.kinetix.ppo.acting_params``) and ``<level>.json`` (the PPO
config it was trained with, the sha256 of the level file, the training curve's summary and the
mean-action solve rate in float32 and float16, paired on the same noise). Several seeds are one
file each, ``<level>.seed-<k>.msgpack`` (k = 0, 1, ... in the stacked order), so that every file
stays under ``MAX_BYTES`` whatever the number of seeds; ``params_sha256`` is then their list.

An expert shipped under the paper's data protocol (``checkpoints="eligible"``) holds each kept
seed's *chosen* snapshot, not its best parameters, and its JSON the choice (``demonstrators``:
the updates drawn, their solve rates, which seeds were masked) and the protocol that drew it
(``checkpoints``, ``eligible_solve_rate``, ``protocol_seed``); it serves only that protocol, and
an expert of the default protocol serves only the default (``serves``).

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
from rtc.kinetix.protocol import DataProtocol

SHIPPED_DIR = Path(__file__).with_name("experts")
MAX_BYTES = 2_000_000  # per file
FLOAT16_TOLERANCE = 0.02  # largest change of the mean-action solve rate that float16 may cause
MIN_SOLVE_RATE = 0.5  # an expert is shipped only if its mean action solves this often (float32)


def file_sha256(path: str | os.PathLike[str]) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def as_float32(params: dict[str, Any]) -> dict[str, Any]:
    return jax.tree.map(lambda p: np.asarray(p, np.float32), params)


def stem(level: str, data: DataProtocol | None = None) -> str:
    """A shipped expert's file name: the level's for the experts of the default protocol (each
    seed's best), ``<level>.eligible`` for the paper protocol's chosen snapshots (``None``: the
    default), so that a level can ship both side by side."""
    return level if data is None or data.checkpoints == "best" else f"{level}.{data.checkpoints}"


def _paths(level: str, folder: Path, data: DataProtocol | None = None) -> tuple[Path, Path]:
    name = stem(level, data)
    return folder / f"{name}.msgpack", folder / f"{name}.json"


def _seed_path(level: str, folder: Path, seed: int, data: DataProtocol | None = None) -> Path:
    return folder / f"{stem(level, data)}.seed-{seed}.msgpack"


def expert_files(level: str, folder: Path = SHIPPED_DIR, data: DataProtocol | None = None) -> list[Path]:
    """The parameter files of the expert shipped for ``data``'s protocol that exist in ``folder``."""
    name = stem(level, data)
    return sorted((*folder.glob(f"{name}.msgpack"), *folder.glob(f"{name}.seed-*.msgpack")))


def save_expert(
    level: str,
    params: dict[str, Any],
    meta: dict[str, Any],
    level_file: Path,
    folder: Path = SHIPPED_DIR,
    data: DataProtocol | None = None,
) -> Path:
    """Write ``params`` (already ``acting_params``, seeds stacked on axis 0) and ``meta`` plus the
    level file's sha256: one file for one seed, one per seed for several (module doc), named for
    the protocol ``data`` that chose the parameters (``stem``); refuses a file over ``MAX_BYTES``.
    Returns the JSON file."""
    seeds = len(jax.tree.leaves(params)[0])
    parts = [params] if seeds == 1 else [jax.tree.map(lambda p, k=k: p[k : k + 1], params) for k in range(seeds)]
    blobs = [serialization.to_bytes(part) for part in parts]
    for blob in blobs:
        if len(blob) > MAX_BYTES:
            raise ValueError(
                f"{level}: an expert file is {len(blob):,} bytes, over the {MAX_BYTES:,} a shipped file may take"
            )
    folder.mkdir(parents=True, exist_ok=True)
    params_path, meta_path = _paths(level, folder, data)
    for stale in expert_files(level, folder, data):  # a reshipped expert replaces the old
        stale.unlink(missing_ok=True)
    paths = [params_path] if seeds == 1 else [_seed_path(level, folder, k, data) for k in range(seeds)]
    for path, blob in zip(paths, blobs, strict=True):
        path.write_bytes(blob)
    digests = [hashlib.sha256(blob).hexdigest() for blob in blobs]
    full = {
        **meta,
        "level": level,
        "level_sha256": file_sha256(level_file),
        "params_sha256": digests[0] if seeds == 1 else digests,
    }
    meta_path.write_text(json.dumps(full, indent=1, sort_keys=True) + "\n")
    return meta_path


def shipped_meta(level: str, folder: Path = SHIPPED_DIR, data: DataProtocol | None = None) -> dict[str, Any] | None:
    meta_path = _paths(level, folder, data)[1]
    return json.loads(meta_path.read_text()) if meta_path.exists() else None


def protocol_record(data: DataProtocol) -> dict[str, Any]:
    """What decides which parameters act, as a shipped expert records it (how actions are drawn
    does not: that is the data's business, not the expert's)."""
    if data.checkpoints == "best":
        return {"checkpoints": "best"}
    return {"checkpoints": "eligible", "eligible_solve_rate": data.eligible_solve_rate, "protocol_seed": data.seed}


def recorded_protocol(meta: dict[str, Any]) -> dict[str, Any]:
    """A shipped expert's ``protocol_record`` (experts shipped before the protocol existed hold
    each seed's best: the default's)."""
    shipped = {k: meta[k] for k in ("checkpoints", "eligible_solve_rate", "protocol_seed") if k in meta}
    return shipped or {"checkpoints": "best"}


def serves(meta: dict[str, Any], data: DataProtocol) -> bool:
    """Whether a shipped expert's parameters are the ones ``data`` would choose."""
    return recorded_protocol(meta) == protocol_record(data)


def shipped_for(
    level: str, ppo: PPOConfig, folder: Path = SHIPPED_DIR, data: DataProtocol | None = None
) -> dict[str, Any] | None:
    """The shipped expert's metadata if one exists for ``level``, was trained with this PPO config
    (compared by ``config_record``) and holds the parameters ``data`` chooses (``serves``; None:
    the default protocol); ``None`` means: train (or read PPO's cache) instead."""
    known = shipped_meta(level, folder, data)
    if known is None or known.get("ppo") != config_record(ppo):
        return None
    return known if serves(known, data or DataProtocol()) else None


def serving_another_protocol(
    level: str, ppo: PPOConfig, folder: Path = SHIPPED_DIR, data: DataProtocol | None = None
) -> dict[str, Any] | None:
    """The metadata of an expert shipped for ``level`` with this PPO config that does not serve
    ``data`` (it holds the parameters another protocol chose), under either protocol's file name;
    ``None`` if there is none. Training anew with this config would then silently shadow it, so
    the pipeline refuses and names ``--retrain-experts``."""
    wanted = data or DataProtocol()
    for protocol in (DataProtocol(), DataProtocol.paper()):
        meta = shipped_meta(level, folder, protocol)
        if meta is not None and meta.get("ppo") == config_record(ppo) and not serves(meta, wanted):
            return meta
    return None


def load_expert(
    level: str, level_file: Path, folder: Path = SHIPPED_DIR, data: DataProtocol | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(float32 params, meta)`` of the expert shipped for ``data``'s protocol (``stem``); a level
    file other than the one it was trained on (by sha256) or a damaged parameter file is refused."""
    meta = shipped_meta(level, folder, data)
    if meta is None:
        raise FileNotFoundError(f"no shipped expert for {level} in {folder}")
    found = file_sha256(level_file)
    if found != meta["level_sha256"]:
        raise ValueError(
            f"the shipped expert for {level} was trained on a level file with sha256 {meta['level_sha256']}, "
            f"but {level_file} has sha256 {found}: an expert of another world would make wrong demonstrations. "
            "Use the paper's level file, or pass --retrain-experts to train one with PPO on this file"
        )
    digests = meta["params_sha256"]
    if isinstance(digests, str):
        paths, digests = [_paths(level, folder, data)[0]], [digests]
    else:
        paths = [_seed_path(level, folder, k, data) for k in range(len(digests))]
    parts = []
    for path, digest in zip(paths, digests, strict=True):
        blob = path.read_bytes()
        if hashlib.sha256(blob).hexdigest() != digest:
            raise ValueError(f"{path} does not match its {level}.json (damaged or replaced)")
        parts.append(restore_tree(serialization.msgpack_restore(blob)))
    stacked = jax.tree.map(lambda *p: np.concatenate(p), *parts) if len(parts) > 1 else parts[0]
    return as_float32(stacked), meta
