"""``rtc kinetix``: PPO experts -> expert data -> flow policy -> sweep, per level, resumable.

Stages and their caches (under ``out/``):
1. experts: the shipped expert of the level (``rtc.kinetix.shipped``) when there is one for the
   preset's PPO config (``retrain`` skips it), else ``kinetix-experts/<level>-<hash>/experts.msgpack`` (the survivors' best actor params,
   stacked) and ``experts.json`` (solve rate per seed, the training curve, config, versions); while
   PPO runs, ``ppo-checkpoint.msgpack`` there (every 5 updates), from which a killed run resumes,
   renamed ``ppo-final.msgpack`` when the run ends (its last parameters, for ``survey --outcomes``);
2. data + flow policy: the benchmark's own cache (``checkpoints/kinetix-<level>-<hash>/``), whose
   hash includes the experts' hash;
3. sweep: ``results-<preset>.csv``, appended cell by cell, then the same figures and summary as
   ``rtc bench``; ``report`` rewrites them from the CSV alone (a folder of merged CSVs, the
   committed ``docs/results/``), running nothing.
A level whose experts all stay under the preset's success threshold is reported and skipped.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from rtc.bench.presets import BenchConfig
from rtc.kinetix import shipped
from rtc.kinetix.curves import write_learning_curve
from rtc.kinetix.levels import LEVELS, check_levels, level_path, task_name
from rtc.kinetix.modes import ModesConfig, measure
from rtc.kinetix.ppo import (
    PPOConfig,
    Snapshots,
    acting_params,
    config_record,
    init_params,
    ppo_mesh,
    squash_bounds,
    survivors,
    train_experts,
)
from rtc.kinetix.protocol import PAPER_ELIGIBLE_SOLVE_RATE, DataProtocol, demonstrators
from rtc.methods import BETA_SWEEP
from rtc.models import MixerConfig
from rtc.training import TrainConfig
from rtc.training.config import cache_key
from rtc.utils.workunits import Shard, select


@dataclasses.dataclass(frozen=True)
class KinetixPreset:
    name: str
    levels: tuple[str, ...]
    ppo: PPOConfig
    bench: BenchConfig
    # how the experts make demonstrations (rtc.kinetix.protocol)
    data: DataProtocol = dataclasses.field(default_factory=DataProtocol)


_MAIN = ("naive", "rtc", "hard", "bid", "te_sparse", "synchronous")

# One seed, up to 5M PPO steps (it stops once the training solve rate held 0.9 for 20 updates),
# 128k expert transitions; sized for two levels at once on 2 cores (costs measured: docs/notes/).
_CPU = KinetixPreset(
    "cpu",
    # the levels with a shipped expert of this preset (README's survey): no PPO stage
    (
        "hard_lunar_lander",
        "chain_lander",
        "h17_unicycle",
        "mjc_half_cheetah",
        "catapult",
        "mjc_swimmer",
        "grasp_easy",
    ),
    PPOConfig(seeds=1, num_envs=32, rollout_steps=128, total_steps=5_000_000, success_threshold=0.3),
    BenchConfig(
        name="kinetix-cpu",
        model=MixerConfig(channel_dim=128, channel_hidden_dim=256, token_hidden_dim=32),
        train=TrainConfig(steps=4000, batch_size=256),
        transitions=128_000,
        rollouts=256,
        methods=_MAIN,
        horizon_sweep_methods=("naive", "rtc"),
        bid_samples=8,
        command="rtc kinetix run --preset cpu",
    ),
)

# The cpu preset with the paper's data protocol (rtc.kinetix.protocol): 3 PPO seeds, each
# demonstrating with a snapshot drawn among its eligible ones, actions sampled from its Gaussian.
# PPO stops once two of the seeds have a snapshot whose training solve rate reached the
# eligibility rate: the demonstrators the protocol draws need nothing more, and a seed still under
# it is masked out, as the official code masks a seed with no eligible checkpoint. Holding 0.9 with
# every seed (the cpu preset's rule) costs hours more per level on a CPU: one straggling seed holds
# the others, and mjc_swimmer's single seed never held 0.9 in 5M steps.
_CPU_PAPER_DATA = dataclasses.replace(
    _CPU,
    name="cpu-paper-data",
    ppo=dataclasses.replace(_CPU.ppo, seeds=3, stop_solve_rate=PAPER_ELIGIBLE_SOLVE_RATE, stop_eligible=2),
    # the four methods the protocol's question is about: te_sparse and synchronous took 40% of a
    # single-seed level's sweep and say nothing about consistency between chunks
    bench=dataclasses.replace(
        _CPU.bench,
        name="kinetix-cpu-paper-data",
        methods=("naive", "rtc", "hard", "bid"),
        command="rtc kinetix run --preset cpu-paper-data",
    ),
    data=DataProtocol.paper(),
)

PRESETS = {
    p.name: p
    for p in (
        # A minutes-long check that every stage runs (tests use it); its numbers mean nothing.
        KinetixPreset(
            "smoke",
            ("cartpole_thrust",),
            PPOConfig(seeds=2, num_envs=8, rollout_steps=16, total_steps=256, minibatches=2, success_threshold=0.0),
            BenchConfig(
                name="kinetix-smoke",
                model=MixerConfig(channel_dim=32, channel_hidden_dim=64, token_hidden_dim=16, num_layers=2),
                train=TrainConfig(steps=4, batch_size=128),
                transitions=512,
                rollouts=4,
                methods=("naive", "rtc"),
                delays=(1,),
                horizon_sweep_methods=(),
                bid_samples=2,
                measure_experts=False,  # two more Kinetix compilations: minutes the test does not need
                command="rtc kinetix run --preset smoke",
            ),
        ),
        _CPU,
        _CPU_PAPER_DATA,
        # The paper's sizes and data protocol: 8 seeds x 65M steps per level, demonstrators drawn among
        # each seed's snapshots >= 0.65 with sampled actions, 1M transitions, 32 epochs, 2048 rollouts.
        # What a GPU box runs: `rtc kinetix run --preset paper` (resumable; rows in the cpu preset's format).
        KinetixPreset(
            "paper",
            LEVELS,
            PPOConfig(seeds=8, num_envs=2048, rollout_steps=128, total_steps=65_000_000, success_threshold=0.5),
            BenchConfig(
                name="kinetix-paper",
                train=TrainConfig(steps=64_000, batch_size=512),
                transitions=1_000_000,
                rollouts=2048,
                methods=("naive", "rtc", "hard", "bid", "bid_weak", "te_sparse", "te_dense", "synchronous"),
                full_horizon_grid=True,
                horizon_sweep_methods=(),
                betas=BETA_SWEEP,
                schedule_methods=("linear", "ones", "inpaint"),
                command="rtc kinetix run --preset paper",
            ),
            DataProtocol.paper(),
        ),
    )
}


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


def measure_modes(
    level: str,
    preset: KinetixPreset,
    levels_dir: Any,
    out_dir: Path,
    cfg: ModesConfig | None = None,
    progress: bool = True,
    log: Any = print,
) -> dict[str, Any]:
    """``rtc.kinetix.modes.measure`` on ``level``'s demonstrators and the flow policy the sweep
    uses (trained now or loaded from ``out_dir``'s cache), recorded under the level's task in
    ``out_dir/modes-<bench name>.json`` with the protocol and the policy's training steps."""
    from rtc.bench.pipeline import policies_for
    from rtc.jax import sample_flow
    from rtc.models import as_velocity_fn, bind
    from rtc.training.checkpoints import write_atomically

    task, meta = demonstrator_task(level, preset, levels_dir, out_dir, progress, log)
    if task is None:
        raise ValueError(
            f"{level}: no demonstrators at the '{preset.name}' preset (best {max(meta['best_solve_rate']):.3f})"
        )
    cfg = cfg or ModesConfig()
    sample, steps = None, None
    if cfg.measure_policy:
        models = policies_for(
            dataclasses.replace(preset.bench, measure_experts=False), task, out_dir, {"naive"}, progress, log
        )
        trained = models.cfg
        apply, params = as_velocity_fn(models.strong, trained.train.noise_schedule())
        sample = jax.jit(lambda obs, noise: sample_flow(bind(apply, params), obs, noise, trained.num_flow_steps))
        steps = trained.train.steps
    result = measure(task, sample, preset.bench.horizon, cfg) | {
        "protocol": dataclasses.asdict(preset.data),
        "train_steps": steps,
        "experts": task.fingerprint,
    }
    disagreement, chunks = result["seed_disagreement"], result["chunk_modes"]
    log(
        f"[{level}] {result['seeds']} seed(s) over {result['states']} states: "
        + (
            f"seeds' mean actions {disagreement['mean_pair_distance']:.3f} apart (one seed's sampling std "
            f"{disagreement.get('sampling_std_norm', float('nan')):.3f}); "
            if disagreement
            else ""
        )
        + (
            f"policy chunks {chunks['median_distance']:.3f} apart (median), {chunks['gap']:.3f} of pairs across a gap"
            if chunks
            else "no policy measured (--no-measure-policy)"
        )
    )
    path = out_dir / f"modes-{preset.bench.name}.json"
    known = json.loads(path.read_text()) if path.exists() else {}
    known[task.name] = result
    write_atomically(path, json.dumps(known, indent=2, sort_keys=True).encode())
    return result


def report(preset: KinetixPreset, out_dir: Path, levels: tuple[str, ...] | None = None, log: Any = print) -> Path:
    """The summary and figures of ``levels`` (default: the preset's) from the rows already in
    ``out_dir``'s CSV and its ``experts-<preset>.json``, described by the config the sweep there
    recorded (its rollouts and reproduce line; the preset's where none was recorded); nothing is
    trained or swept. Returns the summary. A level without rows is refused (a pooled table silently missing a level misleads)."""
    from rtc.bench import report as bench_report
    from rtc.bench.pipeline import recorded_config
    from rtc.bench.sweep import read_rows

    cfg = recorded_config(preset.bench, out_dir)
    csv_path = out_dir / f"results-{cfg.name}.csv"
    names = tuple(task_name(level) for level in levels or preset.levels)
    present = {r["task"] for r in read_rows(csv_path)}
    missing = [n for n in names if n not in present]
    if missing:
        raise ValueError(
            f"{csv_path} has no rows for {', '.join(missing)}: run them, or choose --levels among the rest"
        )
    return bench_report.write_all(csv_path, out_dir, dataclasses.replace(cfg, tasks=names, control_tasks=()), log)


def run(
    preset: KinetixPreset,
    levels_dir: Any,
    out_dir: Path,
    levels: tuple[str, ...] | None = None,
    progress: bool = True,
    log: Any = print,
    devices: int = 1,
    retrain: bool = False,
    shard: Any = None,
    policies_only: bool = False,
) -> Path | None:
    """Every stage for every level; returns the CSV (None when no level reached an expert;
    ``out_dir`` with ``policies_only``: the flow policies of the levels ``shard`` owns, no sweep).
    ``devices`` (0: all local ones) split PPO's seeds (or environments) and the sweep's rollouts; ``retrain``: PPO
    even where an expert is shipped; ``shard`` (``rtc.utils.workunits.Shard``): sweep only its cells (the levels'
    experts, data and policies are made or loaded as in a whole run)."""
    from rtc.bench.pipeline import run_bench, train_policies
    from rtc.kinetix.levels import levels_dir as resolve

    check_levels(levels or preset.levels)
    folder = resolve(levels_dir)
    tasks = []
    for level in levels or preset.levels:
        task, meta = demonstrator_task(level, preset, folder, out_dir, progress, log, devices, retrain)
        if task is None:
            needed = (
                preset.data.eligible_solve_rate
                if preset.data.checkpoints == "eligible"
                else preset.ppo.success_threshold
            )
            log(
                f"[{level}] skipped: no PPO seed reached solve rate {needed} at the "
                f"'{preset.name}' preset (best {max(meta['best_solve_rate']):.3f})"
            )
            continue
        tasks.append(task)
    if not tasks:
        return None
    if policies_only:
        train_policies(preset.bench, out_dir, progress, log, tasks=tasks, shard=shard)
        return out_dir
    return run_bench(preset.bench, out_dir, progress, log, tasks=tasks, devices=devices, shard=shard)
