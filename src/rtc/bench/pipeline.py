"""``rtc bench``: expert data -> flow policy -> sweep -> CSV, figures and summary, per task.

Checkpoints are cached under ``out/checkpoints/<task>-<hash of what made them>/`` and reused by the
same command; the CSV is appended cell by cell, so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
import time
from pathlib import Path
from typing import Any

import jax

from rtc.bench.presets import BenchConfig
from rtc.bench.sweep import run_cells
from rtc.models import FlowMixer, as_velocity_fn
from rtc.tasks import Task, get_task
from rtc.training import TrainConfig, TrainResult, collect, load_checkpoint, save_checkpoint, train


def _fingerprint(cfg: BenchConfig, task: Task, train_cfg: TrainConfig) -> str:
    made_by = {
        "task": dataclasses.asdict(task) if dataclasses.is_dataclass(task) else task.name,
        "task_fingerprint": getattr(task, "fingerprint", ""),  # e.g. which experts made the data
        "model": dataclasses.asdict(cfg.model),
        "train": dataclasses.asdict(train_cfg),
        "episodes": cfg.episodes,
        "horizon": cfg.horizon,
        "seed": cfg.seed,
    }
    return hashlib.sha256(json.dumps(made_by, sort_keys=True).encode()).hexdigest()[:10]


def versions() -> dict[str, str]:
    import flax
    import numpy

    import rtc

    return {"rtc": rtc.__version__, "jax": jax.__version__, "flax": flax.__version__, "numpy": numpy.__version__,
            "python": platform.python_version(), "device": str(jax.devices()[0])}  # fmt: skip


def policy_for(
    cfg: BenchConfig, task: Task, out_dir: Path, progress: bool, log: Any = print, train_cfg: TrainConfig | None = None
) -> tuple[FlowMixer, FlowMixer]:
    """The strong policy and the weak (early-snapshot) one for BID, trained now or loaded from cache.

    ``train_cfg`` overrides ``cfg.train`` (the training-time-RTC policy is trained with its own)."""
    train_cfg = train_cfg or cfg.train
    kind = "training-time RTC policy" if train_cfg.training_time_max_delay else "policy"
    ckpt_dir = out_dir / "checkpoints" / f"{task.name}-{_fingerprint(cfg, task, train_cfg)}"
    strong_path, weak_path = ckpt_dir / "policy.msgpack", ckpt_dir / "weak.msgpack"
    if strong_path.exists() and weak_path.exists():
        log(f"[{task.name}] reusing {kind} checkpoints in {ckpt_dir}")
        return tuple(load_checkpoint(p, task.obs_dim, task.action_dim, cfg.model) for p in (strong_path, weak_path))  # type: ignore[return-value]
    t0 = time.perf_counter()
    data = collect(task, jax.random.key(cfg.seed), cfg.episodes, cfg.horizon)
    log(f"[{task.name}] collected {len(data.obs)} transitions from {cfg.episodes} expert episodes "
        f"(expert solve rate {data.expert_success:.3f}) in {time.perf_counter() - t0:.1f}s")  # fmt: skip
    t0 = time.perf_counter()
    result: TrainResult = train(data, task.obs_dim, task.action_dim, cfg.model, train_cfg, progress=progress)
    weak_epoch = max(result.snapshots)
    from rtc.training import with_params

    weak = with_params(result.model, result.snapshots[weak_epoch])
    meta = {"config": cfg.name, "task": task.name, "losses": result.losses, "weak_epoch": weak_epoch,
            "model": dataclasses.asdict(cfg.model), "obs_dim": task.obs_dim, "action_dim": task.action_dim,
            "transitions": len(data.obs), "expert_success": data.expert_success, "versions": versions()}  # fmt: skip
    save_checkpoint(strong_path, result.model, meta)
    save_checkpoint(weak_path, weak, meta)
    log(f"[{task.name}] trained the {kind}: {train_cfg.epochs} epochs in {time.perf_counter() - t0:.1f}s, "
        f"final loss {result.losses[-1]:.4f} (weak policy: epoch {weak_epoch})")  # fmt: skip
    return result.model, weak


def run_bench(
    cfg: BenchConfig,
    out_dir: Path,
    progress: bool = True,
    log: Any = print,
    tasks: list[Task] | None = None,
    devices: int = 1,
) -> Path:
    """Run the whole benchmark; returns the CSV path. Figures and summary are written beside it.

    ``tasks``: task objects to run instead of the suite's ``cfg.tasks`` (the Kinetix levels).
    ``devices``: split the sweep's rollouts over this many local devices (0: all; results do not
    depend on it, so it is not part of the config)."""
    from rtc.bench import report
    from rtc.sharding import batch_mesh

    if tasks is not None:
        cfg = dataclasses.replace(cfg, tasks=tuple(t.name for t in tasks))
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / f"results-{cfg.name}.csv"
    (out_dir / f"config-{cfg.name}.json").write_text(
        json.dumps({"config": dataclasses.asdict(cfg), "versions": versions()}, indent=2, default=str)
    )
    for task in tasks if tasks is not None else [get_task(name) for name in cfg.tasks]:
        name = task.name
        strong, weak = policy_for(cfg, task, out_dir, progress, log)
        apply, params = as_velocity_fn(strong)
        _, weak_params = as_velocity_fn(weak)
        cells = cfg.cells(name)
        groups = [([c for c in cells if c.method != "training_time"], params)]
        if any(c.method == "training_time" for c in cells):
            tt_cfg = dataclasses.replace(cfg.train, training_time_max_delay=max(cfg.delays))
            tt_params = as_velocity_fn(policy_for(cfg, task, out_dir, progress, log, tt_cfg)[0])[1]
            groups.append(([c for c in cells if c.method == "training_time"], tt_params))
        mesh = batch_mesh("rollouts", cfg.rollouts, devices, log)
        bar = _bar(len(cells), f"sweep {name}", progress)
        t0 = time.perf_counter()
        rows = []
        for group, group_params in groups:
            rows += run_cells(task, apply, group_params, weak_params, group, csv_path, cfg.horizon, cfg.rollouts,
                              cfg.bid_samples, on_row=lambda _row, bar=bar: bar.update(1), mesh=mesh)  # fmt: skip
        bar.close()
        log(
            f"[{name}] swept {len(rows)} new cells ({len(cells) - len(rows)} already in the CSV) in {time.perf_counter() - t0:.1f}s"
        )
    report.write_all(csv_path, out_dir, cfg, log)
    return csv_path


def _bar(total: int, desc: str, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, leave=False, dynamic_ncols=True)
