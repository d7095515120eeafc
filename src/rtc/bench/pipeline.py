"""``rtc bench``: expert data -> flow policy -> sweep -> CSV, figures and summary, per task.

Checkpoints are cached under ``out/checkpoints/<task>-<hash of what made them>/`` and reused by the
same command; the CSV is appended cell by cell, so an interrupted run resumes where it stopped.
The expert demonstrations are cached too (``out/demonstrations/<task>-<hash>.npz``, keyed by what
makes the data only, so policies of other training budgets share them), and a
policy's training saves its state every epoch and resumes from it (``rtc.training.loop``).
"""

from __future__ import annotations

import dataclasses
import io
import json
import platform
import shutil
import time
from pathlib import Path
from typing import Any

import flax.nnx as nnx
import jax
import numpy as np

from rtc.action_space import ActionSpace, StateOf
from rtc.bench.budget import HELD_OUT_KEY, choose_steps
from rtc.bench.presets import BenchConfig
from rtc.bench.stages import StageTimes
from rtc.bench.sweep import KEY_FIELDS, Cell, append_row, done_keys, read_rows, run_cells
from rtc.jax import sample_flow
from rtc.methods import GUIDANCE_LIMIT, get_method
from rtc.models import FlowMixer, as_velocity_fn, bind
from rtc.models.correction import CorrectionHead, as_correction_fn
from rtc.tasks import Task, get_task
from rtc.tasks.base import action_state_of, expert_solve_rate, robot_model
from rtc.timeline import headline_horizon
from rtc.training import (
    Dataset,
    TrainConfig,
    TrainResult,
    collect,
    load_checkpoint,
    save_checkpoint,
    train,
    with_params,
)
from rtc.training.checkpoints import load_state, write_atomically
from rtc.training.config import cache_key, config_record
from rtc.training.correction import Matched, Score, correction_record, matched_base_chunks, train_correction
from rtc.utils.flags import config_from_record
from rtc.utils.progress import progress_bar
from rtc.utils.workunits import Shard, merge_rows, select


def _data_record(cfg: BenchConfig, task: Task) -> dict[str, Any]:
    """What makes a task's expert demonstrations (and nothing that only trains on them)."""
    return {
        "task": dataclasses.asdict(task) if dataclasses.is_dataclass(task) else task.name,
        "task_fingerprint": getattr(task, "fingerprint", ""),  # e.g. which experts made the data
        "transitions": cfg.transitions,
        "horizon": cfg.horizon,
        "seed": cfg.seed,
    }


def _fingerprint(cfg: BenchConfig, task: Task, train_cfg: TrainConfig) -> str:
    record = {**_data_record(cfg, task), "model": dataclasses.asdict(cfg.model), "train": config_record(train_cfg)}
    if cfg.action_space != "robot":  # the robot's own space keeps the keys it had before there was a choice
        record["action_space"] = cfg.action_space
    return cache_key(record)


def action_space_for(
    cfg: BenchConfig, task: Task, out_dir: Path, log: Any = print, progress: bool = True
) -> tuple[ActionSpace, StateOf] | None:
    """The policy's action space (``cfg.action_space``) fitted on the task's demonstrations, and
    what its relative dimensions read from an observation (the observation itself: the space's
    ``state_index`` are the task's ``action_state`` entries); ``None`` for the robot's own units."""
    if cfg.action_space == "robot":
        return None
    index = action_state_of(task) if cfg.action_space == "relative" else ()
    data = demonstrations(cfg, task, out_dir, log, progress)
    return ActionSpace.fit(data.chunks, data.obs, index), _whole_observation


def _whole_observation(obs: Any) -> Any:
    return obs


def engine_space_options(cfg: BenchConfig, space: tuple[ActionSpace, StateOf] | None) -> dict[str, Any]:
    """``make_rollout_fn``'s (and ``run_cells``') action-space arguments: none in the robot's units."""
    if space is None:
        return {}
    return {"action_space": space[0], "state_of": space[1], "anchor": cfg.anchor}


def demonstrations(cfg: BenchConfig, task: Task, out_dir: Path, log: Any = print, progress: bool = True) -> Dataset:
    """The task's expert demonstrations (``rtc.training.collect``, seeded by ``cfg.seed``), collected
    now or read from their cache: a Kinetix collection takes a quarter of an hour on a CPU core per
    128k transitions, and every policy trained on the same data (another budget, the correction
    head) reuses it. The collection's finished rounds are kept beside the cache until it is
    written, so an interrupted collection resumes where it stopped."""
    path = out_dir / "demonstrations" / f"{task.name}-{cache_key(_data_record(cfg, task))}.npz"
    if path.exists():
        data = Dataset.load(path)
        log(f"[{task.name}] reusing {len(data.obs)} expert transitions in {path}")
        return data
    t0 = time.perf_counter()
    rounds_dir = path.with_suffix(".rounds")
    resumed = len(list(rounds_dir.glob("round-*.npz"))) if rounds_dir.exists() else 0
    log(
        f"[{task.name}] collecting {cfg.transitions} transitions from the expert"
        + (f" (resuming after {resumed} finished rounds in {rounds_dir})" if resumed else "")
        + " ..."
    )
    data = collect(
        task, jax.random.key(cfg.seed), cfg.horizon, cfg.transitions, rounds_dir=rounds_dir, progress=progress
    )
    log(
        f"[{task.name}] collected {len(data.obs)} transitions from {data.episodes} expert episodes "
        f"(expert solve rate {data.expert_success:.3f}) in {time.perf_counter() - t0:.1f}s"
    )
    data.save(path)
    shutil.rmtree(rounds_dir, ignore_errors=True)
    return data


def versions() -> dict[str, str]:
    import flax
    import numpy

    import rtc

    return {
        "rtc": rtc.__version__,
        "jax": jax.__version__,
        "flax": flax.__version__,
        "numpy": numpy.__version__,
        "python": platform.python_version(),
        "device": str(jax.devices()[0]),
    }


def policy_for(
    cfg: BenchConfig, task: Task, out_dir: Path, progress: bool, log: Any = print, train_cfg: TrainConfig | None = None
) -> tuple[FlowMixer, FlowMixer]:
    """The strong policy and the weak (early-snapshot) one for BID, trained now or loaded from cache.

    ``train_cfg`` overrides ``cfg.train`` (the training-time-RTC policy is trained with its own)."""
    train_cfg = train_cfg or cfg.train
    kind = {"base": "policy", "training_time": "training-time RTC policy", "vlash": "VLASH policy"}[
        train_cfg.trained_for
    ]
    robot_obs = robot_model(task).robot_obs if train_cfg.vlash_max_offset > 0 else None
    ckpt_dir = out_dir / "checkpoints" / f"{task.name}-{_fingerprint(cfg, task, train_cfg)}"
    strong_path, weak_path = ckpt_dir / "policy.msgpack", ckpt_dir / "weak.msgpack"
    if strong_path.exists() and weak_path.exists():
        log(f"[{task.name}] reusing {kind} checkpoints in {ckpt_dir}")
        return tuple(load_checkpoint(p, task.obs_dim, task.action_dim, cfg.model) for p in (strong_path, weak_path))  # type: ignore[return-value]
    data = demonstrations(cfg, task, out_dir, log, progress)
    space = action_space_for(cfg, task, out_dir, log, progress)
    if space is not None:  # the policy learns the chunks in its own space, each at its own observation
        data = dataclasses.replace(data, chunks=space[0].to_model(data.chunks, data.obs).astype(np.float32))
    t0 = time.perf_counter()
    log(f"[{task.name}] training the {kind} ({train_cfg.steps} steps of {train_cfg.batch_size}):")
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    resume = ckpt_dir / f"{strong_path.stem}-training.msgpack"  # the loop's state, every epoch, until done
    result: TrainResult = train(
        data,
        task.obs_dim,
        task.action_dim,
        cfg.model,
        train_cfg,
        progress=progress,
        log=log,
        resume=resume,
        robot_obs=robot_obs,
    )
    weak = with_params(result.model, result.weak)
    meta = {
        "config": cfg.name,
        "task": task.name,
        "losses": result.losses,
        "val_losses": result.val_losses,
        "steps_per_epoch": result.steps_per_epoch,
        "weak_step": result.weak_step,
        "model": dataclasses.asdict(cfg.model),
        "train": dataclasses.asdict(train_cfg),
        "obs_dim": task.obs_dim,
        "action_dim": task.action_dim,
        "transitions": len(data.obs),
        "episodes": data.episodes,
        "expert_success": data.expert_success,
        "versions": versions(),
    }
    save_checkpoint(strong_path, result.model, meta)
    save_checkpoint(weak_path, weak, meta)
    resume.unlink(missing_ok=True)
    val = f", validation loss {result.val_losses[-1]:.4f}" if result.val_losses else ""
    log(f"[{task.name}] trained the {kind} in {time.perf_counter() - t0:.1f}s: final loss {result.losses[-1]:.4f}{val}")
    return result.model, weak


def budgeted(cfg: BenchConfig, task: Task, out_dir: Path, progress: bool, log: Any = print) -> BenchConfig:
    """``cfg`` with the training steps ``cfg.budget`` chooses for ``task`` (``rtc.bench.budget``);
    ``cfg`` itself when the budget is fixed. The choice is cached in ``budget-<preset>.json``
    under the base policy's fingerprint, and every policy tried stays in the checkpoint cache."""
    from rtc.bench.engine import make_rollout_fn

    if not cfg.budget.max_steps:
        return cfg
    path = out_dir / f"budget-{cfg.name}.json"
    known = json.loads(path.read_text()) if path.exists() else {}
    fingerprint = _fingerprint(cfg, task, cfg.train)
    entry = known.get(task.name, {})
    if entry.get("fingerprint") == fingerprint and entry.get("budget") == dataclasses.asdict(cfg.budget):
        return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=entry["steps"]))
    key = jax.random.key(cfg.seed + HELD_OUT_KEY)
    expert = expert_solve_rate(task, key, cfg.budget.rollouts, 1)
    rollout = None
    space_options = engine_space_options(cfg, action_space_for(cfg, task, out_dir, log, progress))

    def ratio_at(steps: int) -> float:
        nonlocal rollout
        strong = policy_for(cfg, task, out_dir, progress, log, dataclasses.replace(cfg.train, steps=steps))[0]
        apply, params = as_velocity_fn(strong, cfg.train.noise_schedule())
        if rollout is None:  # one compile for every budget: the parameters are an argument
            rollout = make_rollout_fn(
                task, apply, "naive", cfg.horizon, task.action_dim, cfg.budget.rollouts, **space_options
            )
        solved = float(np.mean(rollout(params, params, key, 0, 1, 0.0, cfg.num_flow_steps).success))
        ratio = solved / expert if expert > 0 else 1.0  # an expert that never solves sets no bar
        log(
            f"[{task.name}] budget check at {steps} steps: policy at d = 0 {solved:.3f}, expert {expert:.3f} ({ratio:.3f}x)"
        )
        return ratio

    steps, ratios = choose_steps(cfg.budget, cfg.train.steps, ratio_at)
    if ratios[steps] < cfg.budget.target:
        log(
            f"[{task.name}] warning: no budget up to {cfg.budget.max_steps} steps reached {cfg.budget.target}x the "
            f"expert; keeping {steps} steps ({ratios[steps]:.3f}x)"
        )
    else:
        log(f"[{task.name}] training budget: {steps} steps ({ratios[steps]:.3f}x the expert at d = 0)")
    known[task.name] = {
        "fingerprint": fingerprint,
        "budget": dataclasses.asdict(cfg.budget),
        "expert": expert,
        "ratios": {str(k): v for k, v in ratios.items()},
        "steps": steps,
    }
    write_atomically(path, json.dumps(known, indent=2, sort_keys=True).encode())  # shards may read it meanwhile
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=steps))


def correction_for(
    cfg: BenchConfig, task: Task, out_dir: Path, strong: FlowMixer, progress: bool, log: Any = print
) -> CorrectionHead:
    """A2C2's correction head for ``strong`` (``rtc.training.correction``), trained now on the
    task's expert data and the policy's own chunks, or loaded from the policy's checkpoint folder."""
    made_by = {"correction": correction_record(cfg.correction), "max_delay": max(cfg.delays), "n": cfg.num_flow_steps}
    tag = cache_key(made_by)
    path = out_dir / "checkpoints" / f"{task.name}-{_fingerprint(cfg, task, cfg.train)}" / f"correction-{tag}.msgpack"
    head = CorrectionHead(task.obs_dim, task.action_dim, cfg.horizon, cfg.correction.head, rngs=nnx.Rngs(0))
    if path.exists():
        log(f"[{task.name}] reusing the correction head in {path}")
        return load_state(path, head)
    t0 = time.perf_counter()
    data = demonstrations(cfg, task, out_dir, log, progress)  # the policy's own data
    apply, params = as_velocity_fn(strong, cfg.train.noise_schedule())
    shape = (cfg.horizon, task.action_dim)

    @jax.jit
    def sample(obs: jax.Array, key: jax.Array) -> jax.Array:
        return sample_flow(bind(apply, params), obs, jax.random.normal(key, (obs.shape[0], *shape)), cfg.num_flow_steps)

    base = _matched_base_chunks(sample, data, cfg, task, path.parent, log, progress)
    stats = (np.asarray(strong.obs_mean[...]), np.asarray(strong.obs_std[...]))
    log(f"[{task.name}] training the correction head ({cfg.correction.steps} steps of {cfg.correction.batch_size}):")
    score = closed_loop_score(cfg, task, apply, params) if cfg.correction.selection == "closed_loop" else None
    result = train_correction(data, base, cfg.horizon, max(cfg.delays), cfg.correction, stats, progress, score)
    for epoch, by_d in result.scores.items():
        kept = " (kept)" if epoch == result.best_epoch else ""
        log(f"[{task.name}] head at epoch {epoch}: a2c2 closed loop {_per_delay(by_d)}{kept}")
    meta = {
        "made_by": made_by,
        "val_losses": result.val_losses,
        "best_epoch": result.best_epoch,
        "scores": {str(e): {str(d): v for d, v in by_d.items()} for e, by_d in result.scores.items()},
        "versions": versions(),
    }
    save_checkpoint(path, result.head, meta)
    log(
        f"[{task.name}] trained the correction head in {time.perf_counter() - t0:.1f}s: held-out error "
        f"{result.base_val_loss:.4f} uncorrected -> {min(result.val_losses):.4f} (epoch {result.best_epoch})"
    )
    return result.head


def _matched_base_chunks(
    sample: Any, data: Dataset, cfg: BenchConfig, task: Task, folder: Path, log: Any, progress: bool
) -> np.ndarray:
    """``matched_base_chunks`` saved after every draw into the policy's checkpoint folder and resumed
    from there: on a paper-size dataset one draw is a long stage of its own. The draws depend on the
    policy and its data (the folder's fingerprint) and the number of flow steps (the file's name);
    a run asking for more draws than a saved file has goes on from it."""
    path = folder / f"base-chunks-n{cfg.num_flow_steps}.npz"
    start = None
    if path.exists():
        with np.load(path) as saved:
            start = Matched(int(saved["draws"]), saved["chunks"], saved["dist"])
        if not start.resumes(cfg.correction.base_samples, data):
            start = None  # made for another pairing: recomputed, and the file replaced
        else:
            log(
                f"[{task.name}] resuming the base chunks from draw {start.draws} of {cfg.correction.base_samples} ({path})"
            )

    def save(state: Matched) -> None:
        buffer = io.BytesIO()
        np.savez(buffer, draws=state.draws, chunks=state.chunks, dist=state.dist)
        write_atomically(path, buffer.getvalue())

    path.parent.mkdir(parents=True, exist_ok=True)
    return matched_base_chunks(
        sample, data, cfg.correction.base_samples, start=start, after_draw=save, progress=progress
    )


def closed_loop_score(cfg: BenchConfig, task: Task, apply: Any, params: Any) -> Score:
    """A head -> a2c2's closed-loop success at each of the sweep's delays (s = max(1, d)), on the
    budget check's held-out episodes (``HELD_OUT_KEY``, never the sweep's): what
    ``selection="closed_loop"`` ranks candidate heads by (``rtc.training.correction``)."""
    from rtc.bench.engine import make_rollout_fn

    head_apply, _ = as_correction_fn(
        CorrectionHead(task.obs_dim, task.action_dim, cfg.horizon, cfg.correction.head, rngs=nnx.Rngs(0))
    )
    rollout = make_rollout_fn(
        task, apply, "a2c2", cfg.horizon, task.action_dim, cfg.correction.selection_rollouts, correction=head_apply
    )
    key = jax.random.key(cfg.seed + HELD_OUT_KEY)

    def score(head: CorrectionHead) -> dict[int, float]:
        head_params = as_correction_fn(head)[1]

        def solved(d: int) -> float:
            s = headline_horizon(d)
            stats = rollout(params, params, key, d, s, GUIDANCE_LIMIT, cfg.num_flow_steps, head_params)
            return float(np.mean(stats.success))

        return {d: solved(d) for d in cfg.delays}

    return score


def _per_delay(by_d: dict[int, float]) -> str:
    return ", ".join(f"d={d} {v:.3f}" for d, v in by_d.items())


def expert_quality(cfg: BenchConfig, task: Task, out_dir: Path, log: Any = print) -> dict[str, Any]:
    """The expert's solve rate closed loop and executed open loop for a whole chunk (``s = H``),
    ``cfg.rollouts`` episodes each; cached in ``experts-<preset>.json`` under the task's data
    fingerprint (so a changed task is measured again)."""
    path = out_dir / f"experts-{cfg.name}.json"
    known = json.loads(path.read_text()) if path.exists() else {}
    fingerprint = _fingerprint(cfg, task, cfg.train)
    if known.get(task.name, {}).get("fingerprint") != fingerprint:
        key = jax.random.key(cfg.seed)
        known[task.name] = {
            "fingerprint": fingerprint,
            "episodes": cfg.rollouts,
            "closed_loop": expert_solve_rate(task, key, cfg.rollouts, 1),
            "open_loop": expert_solve_rate(task, key, cfg.rollouts, cfg.horizon),
            "control": task.name in cfg.control_tasks,
        }
        path.write_text(json.dumps(known, indent=2, sort_keys=True))
    q = known[task.name]
    log(f"[{task.name}] expert: closed loop {q['closed_loop']:.3f}, open loop for a whole chunk {q['open_loop']:.3f}")
    return q


@dataclasses.dataclass
class TaskPolicies:
    """What a task's cells run on: the policy (at the steps ``cfg.budget`` chose), BID's weak
    snapshot, the twins trained for a method (``rtc.methods.Model``: training-time RTC, VLASH)
    and A2C2's head, when a method needs them."""

    cfg: BenchConfig  # the preset with this task's training steps
    strong: FlowMixer
    weak: FlowMixer
    twins: dict[str, FlowMixer] = dataclasses.field(default_factory=dict)  # Model -> its policy
    correction: CorrectionHead | None = None


def policies_for(
    cfg: BenchConfig,
    task: Task,
    out_dir: Path,
    methods: set[str],
    progress: bool,
    log: Any = print,
    times: StageTimes | None = None,
) -> TaskPolicies:
    """Every model ``methods`` need on ``task``, trained now or loaded from the cache (and the
    expert measured for the quality table, as a whole run does); ``times`` records each stage."""
    times = times if times is not None else StageTimes()
    with times.stage(task.name, "policy (data, training, budget check)"):
        task_cfg = budgeted(cfg, task, out_dir, progress, log)  # the task's training steps (cfg.budget)
        strong, weak = policy_for(task_cfg, task, out_dir, progress, log)
    if cfg.measure_experts:
        with times.stage(task.name, "expert closed and open loop"):
            expert_quality(task_cfg, task, out_dir, log)
    models = TaskPolicies(task_cfg, strong, weak)
    if any(get_method(m).corrected for m in methods):
        with times.stage(task.name, "A2C2 head"):
            models.correction = correction_for(task_cfg, task, out_dir, strong, progress, log)
    for model in sorted({get_method(m).model for m in methods} - {"base"}):
        with times.stage(task.name, f"{model} policy"):
            models.twins[model] = policy_for(task_cfg, task, out_dir, progress, log, task_cfg.train_for(model))[0]  # type: ignore[arg-type]
    return models


def _suite(cfg: BenchConfig) -> list[Task]:
    return [get_task(n) for n in (*cfg.tasks, *cfg.control_tasks)]


def train_policies(
    cfg: BenchConfig,
    out_dir: Path,
    progress: bool = True,
    log: Any = print,
    tasks: list[Task] | None = None,
    shard: Shard | None = None,
) -> list[str]:
    """The policy stage alone, as work units: one per task (``("policy", task)``), each training
    (or loading) every model the task's cells need into the shared checkpoint cache, so that the
    sweep's shards afterwards only load them. Returns the names of the tasks this shard owns."""
    owned = select(tasks if tasks is not None else _suite(cfg), shard, lambda t: ("policy", t.name))
    if tasks is not None:
        cfg = dataclasses.replace(cfg, tasks=tuple(t.name for t in tasks), control_tasks=())
    out_dir.mkdir(parents=True, exist_ok=True)
    for task in owned:
        policies_for(cfg, task, out_dir, {c.method for c in cfg.cells(task.name)}, progress, log)
    log(f"policies ready for {[t.name for t in owned] or 'no task (this shard owns none)'} in {out_dir}")
    return [t.name for t in owned]


def config_path(cfg: BenchConfig, out_dir: Path) -> Path:
    """Where a sweep records the config it ran with (``run_bench`` writes it, a report reads it)."""
    return out_dir / f"config-{cfg.name}.json"


def recorded_config(cfg: BenchConfig, out_dir: Path) -> BenchConfig:
    """``cfg`` as the last sweep in ``out_dir`` ran it (its rollouts, methods and command), from
    ``config_path``; ``cfg`` itself where no sweep ran there (a folder of committed rows)."""
    path = config_path(cfg, out_dir)
    if not path.exists():
        return cfg
    return config_from_record(cfg, json.loads(path.read_text())["config"])


def run_bench(
    cfg: BenchConfig,
    out_dir: Path,
    progress: bool = True,
    log: Any = print,
    tasks: list[Task] | None = None,
    devices: int = 1,
    shard: Shard | None = None,
    times: StageTimes | None = None,
) -> Path:
    """Run the whole benchmark; returns the CSV path. Figures and summary are written beside it.
    ``times``: where the stages' seconds go (a caller's earlier stages already in it).

    ``shard``: sweep only the cells this shard owns (``rtc.utils.workunits``), into
    ``results-<preset>.shard-I-of-N.csv``, with no summary (``merge_shards`` writes it once every
    shard has run); the policies are trained or loaded as in a whole run (deterministic, so every
    shard that trains one trains the same). A shard skips the cells a whole run already wrote to
    ``results-<preset>.csv`` in the same folder (``merge_shards`` reads that file too), so a local
    sweep can be split over more processes midway: stop it, start the shards, merge.

    ``tasks``: task objects to run instead of the suite's ``cfg.tasks`` and ``cfg.control_tasks``
    (the Kinetix levels, a user's own task); they form the headline.
    ``devices``: split the sweep's rollouts over this many local devices (0: all; results do not
    depend on it, so it is not part of the config)."""
    from rtc.bench import report
    from rtc.utils.sharding import batch_mesh

    if tasks is not None:
        cfg = dataclasses.replace(cfg, tasks=tuple(t.name for t in tasks), control_tasks=())
    out_dir.mkdir(parents=True, exist_ok=True)
    whole_csv = out_dir / f"results-{cfg.name}.csv"
    csv_path = whole_csv if shard is None else out_dir / f"results-{cfg.name}.{shard.suffix}.csv"
    config_path(cfg, out_dir).write_text(
        json.dumps({"config": dataclasses.asdict(cfg), "versions": versions()}, indent=2, default=str)
    )
    mesh = batch_mesh("rollouts", cfg.rollouts, devices, log)
    times = times if times is not None else StageTimes()
    for task in tasks if tasks is not None else _suite(cfg):
        name = task.name
        cells = select(cfg.cells(name), shard, Cell.key)
        models = policies_for(cfg, task, out_dir, {c.method for c in cells}, progress, log, times)
        if shard is not None:
            in_whole = done_keys(whole_csv)
            cells = [c for c in cells if c.key() not in in_whole]
        if not cells:
            continue
        apply, params = as_velocity_fn(models.strong, cfg.train.noise_schedule())
        _, weak_params = as_velocity_fn(models.weak)
        correction = None if models.correction is None else as_correction_fn(models.correction)
        space_options = engine_space_options(cfg, action_space_for(cfg, task, out_dir, log, progress))
        groups = [([c for c in cells if get_method(c.method).model == "base"], params)]
        for model, twin in models.twins.items():
            groups.append(([c for c in cells if get_method(c.method).model == model], as_velocity_fn(twin)[1]))
        bar = progress_bar(len(cells), f"sweep {name}", progress)
        t0 = time.perf_counter()
        rows = []
        with times.stage(name, f"sweep ({len(cells)} cells of {cfg.rollouts} rollouts)"):
            for group, group_params in groups:
                rows += run_cells(
                    task,
                    apply,
                    group_params,
                    weak_params,
                    group,
                    csv_path,
                    cfg.horizon,
                    cfg.rollouts,
                    cfg.bid_samples,
                    on_row=lambda _row, bar=bar: bar.update(1),
                    mesh=mesh,
                    correction=correction,
                    **space_options,
                )
        bar.close()
        log(
            f"[{name}] swept {len(rows)} new cells ({len(cells) - len(rows)} already in the CSV) in {time.perf_counter() - t0:.1f}s"
        )
    if shard is None:
        times.write(out_dir / f"timings-{cfg.name}.json")
        report.write_all(csv_path, out_dir, cfg, log, times)
    else:
        log(
            f"wrote {csv_path}: shard {shard.index} of {shard.count}; once every shard has run, `--merge` combines them"
        )
    return csv_path


def merge_shards(cfg: BenchConfig, out_dir: Path, log: Any = print, tasks: list[Task] | None = None) -> Path:
    """Combine every shard CSV in ``out_dir`` (and the whole-run CSV, if any) into
    ``results-<preset>.csv`` in the configuration's cell order, then write the summary and figures.
    Refuses a cell two files report differently, and names the cells no file has."""
    from rtc.bench import report

    if tasks is not None:
        cfg = dataclasses.replace(cfg, tasks=tuple(t.name for t in tasks), control_tasks=())
    csv_path = out_dir / f"results-{cfg.name}.csv"
    files = sorted(out_dir.glob(f"results-{cfg.name}.shard-*-of-*.csv"))
    if not files and not csv_path.exists():
        raise FileNotFoundError(f"no results-{cfg.name}.shard-I-of-N.csv in {out_dir}: run the shards first")
    parts = {p.name: read_rows(p) for p in [csv_path, *files] if p.exists()}
    expected = [c.key() for t in (*cfg.tasks, *cfg.control_tasks) for c in cfg.cells(t)]
    rows = merge_rows(parts, lambda r: tuple(r[c] for c in KEY_FIELDS), expected)
    tmp = csv_path.with_suffix(".csv.tmp")
    tmp.unlink(missing_ok=True)
    for row in rows:
        append_row(tmp, row)
    tmp.replace(csv_path)
    log(f"merged {len(rows)} cells from {len(files)} shard files into {csv_path}")
    report.write_all(csv_path, out_dir, cfg, log)
    return csv_path
