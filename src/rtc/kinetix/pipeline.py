"""``rtc kinetix``: PPO experts -> expert data -> flow policy -> sweep, per level, resumable.
The presets live in ``rtc.kinetix.presets``, the experts stage in ``rtc.kinetix.ppo_experts``; the
data, policy and sweep stages are the benchmark's own (``rtc.bench.pipeline``).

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

from rtc.kinetix.levels import check_levels, task_name
from rtc.kinetix.modes import ModesConfig, measure
from rtc.kinetix.ppo_experts import (
    CHECKPOINT,
    FINAL,
    SNAPSHOTS,
    cache_folder,
    demonstrator_task,
    expert_units,
    experts_for,
    load_snapshots,
    save_snapshots,
    ship,
    stacked_template,
    with_protocol,
)
from rtc.kinetix.presets import PRESETS, KinetixPreset

# the stages' names where they were before the presets and the experts stage had modules of their own
__all__ = [
    "CHECKPOINT",
    "FINAL",
    "PRESETS",
    "SNAPSHOTS",
    "KinetixPreset",
    "cache_folder",
    "demonstrator_task",
    "expert_units",
    "experts_for",
    "load_snapshots",
    "measure_modes",
    "report",
    "run",
    "save_snapshots",
    "ship",
    "stacked_template",
    "with_protocol",
]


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
    trained or swept. Returns the summary. A level without rows is refused (a pooled table
    silently missing a level misleads)."""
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
