"""The wall-clock episodes: the world ticks every ``dt`` whatever the controller does."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from rtc.methods import get_method
from rtc.metrics import episode_metrics
from rtc.runtime import RealTimeController
from rtc.wallclock.config import WallClockConfig
from rtc.wallclock.report import breakdown
from rtc.wallclock.setup import Models, load_models, local_policy, remote_policy, start_server


@dataclasses.dataclass(frozen=True)
class Episode:
    """One wall-clock episode of one method at one injected latency."""

    method: str
    latency_ms: float
    success: bool
    wall_s: float
    steps: int
    pauses: int
    deadline_misses: int
    underruns: int
    excess_acc: int
    observed_delays: list[int]
    horizons: list[int]
    latency_s: list[float]
    metrics: dict[str, float]
    lateral: list[float]  # executed action, first dimension (for the trace plot)
    tick_late_ms: list[float]  # per tick: how late get_action was called after its scheduled time
    get_action_us: list[float]  # per tick: what the non-blocking get_action cost
    breakdown: dict[str, float] = dataclasses.field(default_factory=dict)  # Table 2, mean ms per inference


def run_episode(
    task: Any,
    policy: Any,
    method: str,
    cfg: WallClockConfig,
    key: jax.Array,
    step_fn: Any,
    latency_ms: float = 0.0,
    corrector: Any = None,
    forecaster: Any = None,
) -> Episode:
    """One wall-clock episode (``latency_ms``: what ``policy`` injects, for the record;
    ``corrector``: a corrected method's per-step head, ``Models.corrector_for``; ``forecaster``:
    a forecasting method's roll-forward, ``Models.forecaster_for``).

    Deadline miss: a tick that starts more than a whole period after its scheduled time (the loop
    then runs late ticks back to back to catch up, as a fixed-rate robot loop does)."""
    k_reset, k_run = jax.random.split(key)
    state, obs = task.reset(k_reset)
    ctrl = RealTimeController(
        policy,
        method=method,
        dt=cfg.dt,
        min_execution_horizon=cfg.min_execution_horizon,
        corrector=corrector,
        forecaster=forecaster,
    )
    ctrl.start(np.asarray(obs))  # warm-up: the first chunk exists before the clock starts
    last = None
    pauses = misses = 0
    executed: list[np.ndarray] = []
    late_ms: list[float] = []
    cost_us: list[float] = []
    success = False
    t0 = time.perf_counter()
    next_tick = t0
    try:
        for t in range(task.max_steps):
            tick = time.perf_counter()
            late_ms.append((tick - next_tick) * 1e3)
            misses += tick - next_tick > cfg.dt
            action = ctrl.get_action(np.asarray(obs), block=False)
            cost_us.append((time.perf_counter() - tick) * 1e6)
            if action is None:
                pauses += 1
                action = last
            last = action
            executed.append(np.asarray(action))
            state, obs, done, ok = step_fn(jax.random.fold_in(k_run, t), state, jnp.asarray(action))
            if bool(done):
                success = bool(ok)
                break
            next_tick += cfg.dt
            lag = next_tick - time.perf_counter()
            if lag > 0:
                time.sleep(lag)
    finally:
        ctrl.close()
    wall = time.perf_counter() - t0
    recs = [r for r in ctrl.inferences if not r.warmup]
    acts = np.stack(executed)
    acc = np.linalg.norm(np.diff(acts, n=2, axis=0), axis=-1) if len(acts) > 2 else np.zeros(0)
    return Episode(
        method=method,
        latency_ms=latency_ms,
        success=success,
        wall_s=wall,
        steps=len(executed),
        pauses=pauses,
        deadline_misses=misses,
        underruns=ctrl.underruns,
        excess_acc=int(np.sum(acc > cfg.acc_limit)),
        observed_delays=[r.observed_delay for r in recs],
        horizons=[r.execution_horizon for r in recs],
        latency_s=[r.latency_s for r in recs],
        metrics=episode_metrics(ctrl.steps, dt=1.0, pauses=pauses) if ctrl.steps else {},
        lateral=acts[:, 0].tolist(),
        tick_late_ms=late_ms,
        get_action_us=cost_us,
    )


def _warn_long_latencies(cfg: WallClockConfig, horizon: int, log: Any) -> None:
    for latency in cfg.latencies_ms:
        steps = latency / 1e3 / cfg.dt
        if steps > horizon // 2:
            log(
                f"note: +{latency:.0f} ms is {steps:.1f} control steps at dt = {cfg.dt} s, more than H/2 = "
                f"{horizon // 2}: chunks will run out (underruns) and the simulated clock cannot compare "
                "(it needs d <= H/2)"
            )


def _log_cell(episodes: list[Episode], log: Any) -> None:
    e0 = episodes[0]
    delays = [x for e in episodes for x in e.observed_delays] or [0]
    log(
        f"[{e0.method} +{e0.latency_ms:.0f} ms] success {np.mean([e.success for e in episodes]):.2f}, "
        f"median d {np.median(delays):.0f}, pauses {np.mean([e.pauses for e in episodes]):.1f}, "
        f"excess acc {np.mean([e.excess_acc for e in episodes]):.1f}"
    )


def run(cfg: WallClockConfig, out_dir: Path, log: Any = print, models: Models | None = None) -> list[Episode]:
    """Every method x latency x episode on the wall clock. ``models``: from ``load_models`` (loaded
    here when not given; pass the same object to ``agreement`` to load the policies once)."""
    models = models if models is not None else load_models(cfg, out_dir, log)
    task = models.task
    step_fn = jax.jit(task.step)
    state, _ = task.reset(jax.random.key(0))
    step_fn(jax.random.key(0), state, jnp.zeros(task.action_dim))  # compile the world before its clock starts
    _warn_long_latencies(cfg, models.horizon, log)
    server = start_server(models, cfg.task, cfg.methods) if cfg.remote else None
    episodes: list[Episode] = []
    try:
        for method in cfg.methods:
            policy_method = get_method(method).policy_method
            corrector, forecaster = models.corrector_for(method), models.forecaster_for(method)
            for latency in cfg.latencies_ms:
                if server is None:
                    policy = local_policy(models, policy_method, latency)
                else:
                    policy = remote_policy(models, policy_method, server, latency)
                cell = []
                for ep in range(cfg.episodes):
                    key = jax.random.fold_in(jax.random.key(cfg.seed), ep)
                    first = len(getattr(policy, "timings", ()))
                    e = run_episode(task, policy, method, cfg, key, step_fn, latency, corrector, forecaster)
                    cell.append(dataclasses.replace(e, breakdown=breakdown(e, policy, first)))
                if hasattr(policy, "close"):
                    policy.close()
                _log_cell(cell, log)
                episodes += cell
    finally:
        if server is not None:
            server.stop()
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"wallclock-{cfg.task}.json").write_text(json.dumps([dataclasses.asdict(e) for e in episodes]))
    return episodes
