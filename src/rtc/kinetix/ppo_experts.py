"""The experts stage of ``rtc kinetix``: a level's PPO experts (shipped, cached or trained now,
resumable), the demonstrators the data protocol draws from them, and shipping them into the
package. Caches under ``out/kinetix-experts/<level>-<hash>/`` (``rtc.kinetix.pipeline``'s doc)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from rtc.kinetix import shipped
from rtc.kinetix.curves import write_learning_curve
from rtc.kinetix.levels import level_path
from rtc.kinetix.ppo import (
    Snapshots,
    acting_params,
    config_record,
    init_params,
    ppo_mesh,
    squash_bounds,
    survivors,
    train_experts,
)
from rtc.kinetix.presets import KinetixPreset
from rtc.kinetix.protocol import DataProtocol, demonstrators
from rtc.training.config import cache_key
from rtc.utils.workunits import Shard, select

CHECKPOINT = "ppo-checkpoint.msgpack"  # an unfinished run's state, every 5 updates (a few minutes of a CPU core)
FINAL = "ppo-final.msgpack"  # the same at the end of a run: its last (not best) parameters
SNAPSHOTS = "snapshots.msgpack"  # every seed's acting parameters every 25 updates, with solve rates


def save_snapshots(path: Path, snapshots: Snapshots) -> None:
    """``snapshots`` as one msgpack file (``load_snapshots`` reads it back)."""
    path.write_bytes(serialization.to_bytes(snapshots.to_state()))


def load_snapshots(path: Path, seeds: int) -> Snapshots:
    """The snapshots ``save_snapshots`` wrote; none for a run from before they were kept."""
    if not path.exists():
        return Snapshots.empty(seeds)
    return Snapshots.from_state(serialization.msgpack_restore(path.read_bytes()), seeds)


def cache_folder(level: str, preset: KinetixPreset, out_dir: Path) -> tuple[Path, str]:
    """Where PPO's experts for ``level`` at ``preset`` are cached, and their fingerprint."""
    fingerprint = cache_key({"level": level, "ppo": config_record(preset.ppo)})
    return out_dir / "kinetix-experts" / f"{level}-{fingerprint}", fingerprint


def experts_for(
    level: str,
    preset: KinetixPreset,
    levels_dir: Any,
    out_dir: Path,
    progress: bool = True,
    log: Any = print,
    devices: int = 1,
    retrain: bool = False,
    shipped_dir: Path = shipped.SHIPPED_DIR,
) -> tuple[Any, str, dict[str, Any]]:
    """``(stacked survivor params or None, fingerprint, meta)``: the shipped expert (unless
    ``retrain``), else trained now or loaded from the cache; ``devices`` (0: all local ones) split
    the PPO seeds, or one seed's environments (``ppo_mesh``)."""
    from rtc.bench.pipeline import versions
    from rtc.kinetix.env import KinetixTask

    known = None if retrain else shipped.shipped_for(level, preset.ppo, shipped_dir, preset.data)
    other = (
        None
        if retrain or known is not None
        else shipped.serving_another_protocol(level, preset.ppo, shipped_dir, preset.data)
    )
    if other is not None:
        raise ValueError(
            f"{level}: the shipped expert for this PPO config holds the parameters another data protocol "
            f"chose ({shipped.recorded_protocol(other)}), not those of "
            f"{shipped.protocol_record(preset.data)} (a 'best' expert keeps no snapshots to draw from): pass "
            "--retrain-experts (PPO keeps the snapshots), or the shipped expert's --data-checkpoints"
        )
    if known is not None:
        params, meta = shipped.load_expert(level, level_path(level, levels_dir), shipped_dir, preset.data)
        log(
            f"[{level}] using the shipped expert ({len(jax.tree.leaves(params)[0])} seed(s), {meta['env_steps']:,} "
            f"PPO steps, mean-action solve rate {meta['mean_action_solve_rate']['float16']:.3f}); --retrain-experts "
            "runs PPO"
        )
        digests = meta["params_sha256"]
        return params, "shipped-" + (digests if isinstance(digests, str) else "".join(digests))[:10], meta
    folder, fingerprint = cache_folder(level, preset, out_dir)
    meta_path, params_path = folder / "experts.json", folder / "experts.msgpack"
    task = KinetixTask(level, levels_dir)
    if meta_path.exists():
        meta = json.loads(meta_path.read_text())
        log(f"[{level}] reusing experts in {folder} (survivors {meta['survivors']} of {preset.ppo.seeds})")
    else:
        folder.mkdir(parents=True, exist_ok=True)
        checkpoint = folder / CHECKPOINT  # resumed if a run was killed; kept as FINAL when done
        if checkpoint.exists():
            log(f"[{level}] resuming PPO from {checkpoint}")
        mesh = ppo_mesh(preset.ppo, devices, log)
        result = train_experts(task, preset.ppo, progress=progress, checkpoint=checkpoint, mesh=mesh)
        write_learning_curve(result, preset.ppo, folder, f"PPO on {level} ({preset.name} preset)")
        params, keep = survivors(result, preset.ppo.success_threshold)
        meta = {
            "level": level,
            "ppo": config_record(preset.ppo),
            "best_solve_rate": result.best_solve_rate.tolist(),
            "survivors": keep.tolist(),
            "updates": len(result.history),
            "env_steps": len(result.history) * preset.ppo.num_envs * preset.ppo.rollout_steps,
            "stopped_early": len(result.history) < preset.ppo.updates,
            "history": np.nan_to_num(result.history, nan=-1).tolist(),
            "seconds": result.seconds,  # every segment of a resumed run
            "versions": versions(),
        }
        if result.seconds_from_update:  # resumed from a checkpoint that kept no time: seconds from there on
            meta["seconds_from_update"] = result.seconds_from_update
        if len(keep):
            params_path.write_bytes(serialization.to_bytes(params))
        save_snapshots(folder / SNAPSHOTS, result.snapshots)
        meta_path.write_text(json.dumps(meta, indent=1))
        checkpoint.replace(folder / FINAL)  # the last parameters, which `survey --outcomes` runs
        rates = np.round(result.best_solve_rate, 3).tolist()
        log(
            f"[{level}] PPO: best training solve rate per seed {rates} after {meta['env_steps']:,} steps in "
            f"{meta['seconds']:.0f}s; {len(keep)} of {preset.ppo.seeds} reach {preset.ppo.success_threshold}; "
            f"learning curve in {folder / 'learning_curve.png'}"
        )
    if preset.data.checkpoints == "eligible":
        params, meta["demonstrators"] = demonstrators(load_snapshots(folder / SNAPSHOTS, preset.ppo.seeds), preset.data)
        log(f"[{level}] demonstrators (the paper's choice of checkpoints): {meta['demonstrators']}")
    elif meta["survivors"]:
        template = stacked_template(task, preset, len(meta["survivors"]))
        params = serialization.from_bytes(template, params_path.read_bytes())
    else:
        params = None
    return params, with_protocol(fingerprint, preset.data), meta


def expert_units(levels: tuple[str, ...], shard: Shard | None) -> tuple[str, ...]:
    """The levels whose PPO run ``shard`` owns (all for ``None``): PPO's work unit is a level with
    all its seeds, vmapped in one process as the official code does (a seed block of its own
    would need per-seed update keys, which would change every run's numbers); its result is the
    level's cache folder, keyed by the level and the PPO config, so shards need no merge."""
    return tuple(select(levels, shard, lambda level: ("ppo", level)))


def with_protocol(fingerprint: str, data: DataProtocol) -> str:
    """The experts' fingerprint with the data protocol's: the default protocol adds nothing, so
    the caches made before the protocol existed keep their keys."""
    return f"{fingerprint}-data{data.tag()}" if not data.is_default else fingerprint


def demonstrator_task(
    level: str,
    preset: KinetixPreset,
    levels_dir: Any,
    out_dir: Path,
    progress: bool = True,
    log: Any = print,
    devices: int = 1,
    retrain: bool = False,
) -> tuple[Any, dict[str, Any]]:
    """``(KinetixTask whose expert makes the preset's demonstrations, or None, meta)``: the
    experts of ``experts_for``, acting as ``preset.data`` says."""
    from rtc.kinetix.env import KinetixTask

    params, fingerprint, meta = experts_for(level, preset, levels_dir, out_dir, progress, log, devices, retrain)
    if params is None:
        return None, meta
    task = KinetixTask(
        level,
        levels_dir,
        expert_params=params,
        fingerprint=fingerprint,
        expert_actions=preset.data.actions,
        expert_std=preset.data.action_sample_std,
        expert_clip=preset.data.clip_actions,
    )
    return task, meta


def stacked_template(task: Any, preset: KinetixPreset, n: int) -> Any:
    """Zero PPO parameters for ``task``'s shapes stacked ``[n, ...]``: what saved experts restore into."""
    bounds = squash_bounds(task, preset.ppo)
    one = init_params(jax.random.key(0), task.feature_dim, task.action_dim, preset.ppo.width, bounds)
    return jax.tree.map(lambda p: np.zeros((n, *p.shape), p.dtype), one)


def ship(
    level: str,
    preset: KinetixPreset,
    levels_dir: Any,
    out_dir: Path,
    episodes: int = 512,
    log: Any = print,
    folder: Path = shipped.SHIPPED_DIR,
) -> Path:
    """Ship the experts PPO cached for ``level`` at ``preset``: measure the mean-action solve rate
    in float32 and float16 on the same noise (``episodes`` each), refuse if float32's is under
    ``shipped.MIN_SOLVE_RATE`` or float16 changes it by more than ``shipped.FLOAT16_TOLERANCE``, and
    write the float16 expert into ``folder``."""
    from rtc.kinetix.env import KinetixTask
    from rtc.tasks.base import expert_solve_rate

    cached = cache_folder(level, preset, out_dir)[0] / "experts.json"
    if not cached.exists():
        raise FileNotFoundError(
            f"no trained experts for {level} at the '{preset.name}' preset in {out_dir} ({cached} is missing): "
            "run `rtc kinetix train-expert` with the same --out first"
        )
    params, fingerprint, meta = experts_for(level, preset, levels_dir, out_dir, progress=False, log=log, retrain=True)
    if params is None:
        raise ValueError(f"{level}: no PPO seed reached {preset.ppo.success_threshold}; nothing to ship")
    half = acting_params(params)
    rates = {}
    for name, acting in (("float32", acting_params(params, np.float32)), ("float16", shipped.as_float32(half))):
        task = KinetixTask(level, levels_dir, expert_params=acting)
        rates[name] = expert_solve_rate(task, jax.random.key(0), episodes)
    log(
        f"[{level}] mean-action solve rate over {episodes} episodes: float32 {rates['float32']:.3f}, float16 {rates['float16']:.3f}"
    )
    if rates["float32"] < shipped.MIN_SOLVE_RATE:
        raise ValueError(
            f"{level}: the mean action solves {rates['float32']:.3f} of episodes, under the "
            f"{shipped.MIN_SOLVE_RATE} an expert needs; not shipped (train longer or with more seeds)"
        )
    if abs(rates["float16"] - rates["float32"]) > shipped.FLOAT16_TOLERANCE:
        raise ValueError(f"{level}: float16 changes the mean-action solve rate ({rates}); not shipped")
    kept = ("ppo", "best_solve_rate", "survivors", "updates", "env_steps", "stopped_early", "seconds", "versions")
    summary = {k: meta[k] for k in kept} | {k: meta[k] for k in ("seconds_from_update",) if k in meta}
    summary |= {"mean_action_solve_rate": rates, "episodes": episodes, "trained_as": fingerprint}
    if preset.data.checkpoints == "eligible":  # the chosen snapshots act, not the best: say which and how
        summary |= shipped.protocol_record(preset.data) | {"demonstrators": meta["demonstrators"]}
    path = shipped.save_expert(level, half, summary, level_path(level, levels_dir), folder, preset.data)
    files = shipped.expert_files(level, folder, preset.data)
    log(f"[{level}] shipped {path} and {', '.join(f'{f.name} ({f.stat().st_size:,} bytes)' for f in files)}")
    return path
