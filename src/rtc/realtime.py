"""``rtc realtime``: the paper's real-world protocol against a simulator, on the wall clock.

The simulator advances one control step every ``dt`` of wall time in its own loop and never waits:
each tick it asks the ``RealTimeController`` for an action without blocking; when there is none
(``synchronous`` pausing for inference) it holds the previous action, as a robot holds position.
The policy runs in the controller's background thread, in-process or through ``rtc serve`` on
loopback, with latency injected (``+0 / +100 / +200 ms`` by default, as in the paper). Per episode
we record success, wall time, throughput, the observed delays and horizons, the latency breakdown,
deadline misses of the loop, underruns, pauses, smoothness and an excess-acceleration count (steps
whose acceleration exceeds the task's limit: a stand-in for the robots' protective stops).

Then the same policy is swept on the *simulated* clock at the delay the wall clock produced, to
check that the simulated protocol the benchmark relies on predicts real-time behaviour.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from rtc.metrics import episode_metrics
from rtc.runtime import GUIDED_METHODS, LatencyInjected, RealTimeController, VelocityPolicy

# acceleration (2nd difference of commanded actions) beyond which a real arm would protective-stop
ACC_LIMITS = {"obstacle": 1.5, "catch": 1.5, "swingup": 1.5}


@dataclasses.dataclass(frozen=True)
class RealtimeConfig:
    task: str = "obstacle"
    methods: tuple[str, ...] = ("synchronous", "naive", "te_sparse", "te_dense", "rtc")
    latencies_ms: tuple[float, ...] = (0.0, 100.0, 200.0)  # injected on top of the model
    dt: float = 0.02  # control period (50 Hz, as the paper's robots)
    episodes: int = 8  # per method and latency
    min_execution_horizon: int = 4  # s_min (synchronous and te_sparse execute this many per chunk)
    remote: bool = False  # run the policy behind `rtc serve` on loopback
    preset: str = "cpu"  # the `rtc bench` preset whose (cached) policy is used
    seed: int = 0


@dataclasses.dataclass
class Episode:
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


def run_episode(task: Any, policy: Any, method: str, cfg: RealtimeConfig, key: jax.Array, step_fn: Any) -> Episode:
    """One wall-clock episode: the world ticks every dt whatever the controller does."""
    k_reset, k_run = jax.random.split(key)
    state, obs = task.reset(k_reset)
    ctrl = RealTimeController(policy, method=method, dt=cfg.dt, min_execution_horizon=cfg.min_execution_horizon)
    ctrl.start(np.asarray(obs))  # warm-up: the first chunk exists before the clock starts
    last = None
    pauses = misses = 0
    executed: list[np.ndarray] = []
    success = False
    t0 = time.perf_counter()
    next_tick = t0
    try:
        for t in range(task.max_steps):
            action = ctrl.get_action(np.asarray(obs), block=False)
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
            elif -lag > cfg.dt:
                misses += 1  # more than a whole period late
    finally:
        ctrl.close()
    wall = time.perf_counter() - t0
    recs = [r for r in ctrl.inferences if not r.warmup]
    acts = np.stack(executed)
    acc = np.linalg.norm(np.diff(acts, n=2, axis=0), axis=-1) if len(acts) > 2 else np.zeros(0)
    limit = ACC_LIMITS.get(task.name, 1.5)
    return Episode(
        method, 0.0, success, wall, len(executed), pauses, misses, ctrl.underruns, int(np.sum(acc > limit)),
        [r.observed_delay for r in recs], [r.execution_horizon for r in recs], [r.latency_s for r in recs],
        episode_metrics(ctrl.steps, dt=1.0, pauses=pauses) if ctrl.steps else {}, acts[:, 0].tolist(),
    )  # fmt: skip


def run(cfg: RealtimeConfig, out_dir: Path, log: Any = print) -> list[Episode]:
    from rtc.bench.pipeline import policy_for
    from rtc.bench.presets import PRESETS
    from rtc.tasks import get_task

    bench_cfg = dataclasses.replace(PRESETS[cfg.preset], tasks=(cfg.task,))
    task = get_task(cfg.task)
    model, _ = policy_for(bench_cfg, task, out_dir, progress=True, log=log)
    step_fn = jax.jit(task.step)
    server = None
    episodes: list[Episode] = []
    try:
        for method in cfg.methods:
            policy_method = method if method in GUIDED_METHODS else "naive"
            base, server = _policy(model, bench_cfg.horizon, task.action_dim, policy_method, cfg, server)
            for latency in cfg.latencies_ms:
                policy = LatencyInjected(base, latency / 1e3)
                for ep in range(cfg.episodes):
                    key = jax.random.fold_in(jax.random.key(cfg.seed), ep)
                    e = run_episode(task, policy, method, cfg, key, step_fn)
                    e.latency_ms = latency
                    episodes.append(e)
                done = [e for e in episodes if e.method == method and e.latency_ms == latency]
                log(f"[{method} +{latency:.0f} ms] success {np.mean([e.success for e in done]):.2f}, "
                    f"median d {np.median([x for e in done for x in e.observed_delays] or [0]):.0f}, "
                    f"pauses {np.mean([e.pauses for e in done]):.1f}, excess acc {np.mean([e.excess_acc for e in done]):.1f}")  # fmt: skip
    finally:
        if server is not None:
            server.stop()
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"realtime-{cfg.task}.json").write_text(json.dumps([dataclasses.asdict(e) for e in episodes]))
    return episodes


def _policy(
    model: Any, horizon: int, action_dim: int, method: str, cfg: RealtimeConfig, server: Any
) -> tuple[Any, Any]:
    local = VelocityPolicy(model, horizon, action_dim, method=method)
    if not cfg.remote:
        return local, server
    from rtc.serving import RemotePolicy
    from rtc.serving.server import PolicyServer, ServerConfig

    if server is None:
        policies: dict[str, Any] = {}

        def factory(m: str) -> Any:
            policies.setdefault(m, VelocityPolicy(model, horizon, action_dim, method=m))
            return policies[m]

        server = PolicyServer(factory, horizon, action_dim, "bench-policy", ServerConfig(port=0)).start()
    return RemotePolicy(f"ws://127.0.0.1:{server.port}", method=method), server


def summary(episodes: list[Episode]) -> list[dict[str, Any]]:
    rows = []
    for method in dict.fromkeys(e.method for e in episodes):
        for latency in dict.fromkeys(e.latency_ms for e in episodes):
            es = [e for e in episodes if e.method == method and e.latency_ms == latency]
            if not es:
                continue
            delays = [x for e in es for x in e.observed_delays]
            rows.append({
                "method": method, "latency_ms": latency, "episodes": len(es),
                "success": float(np.mean([e.success for e in es])),
                "throughput": float(np.mean([e.success / e.wall_s for e in es])),  # successes per second
                "wall_s": float(np.mean([e.wall_s for e in es])),
                "median_d": float(np.median(delays)) if delays else 0.0,
                "pauses": float(np.mean([e.pauses for e in es])),
                "underruns": float(np.mean([e.underruns for e in es])),
                "deadline_misses": float(np.mean([e.deadline_misses for e in es])),
                "excess_acc": float(np.mean([e.excess_acc for e in es])),
                "model_ms": float(np.mean([x for e in es for x in e.latency_s] or [0.0]) * 1e3),
                "acc_max": float(np.mean([e.metrics.get("acc_max", 0.0) for e in es])),
            })  # fmt: skip
    return rows


def format_summary(rows: list[dict[str, Any]]) -> str:
    cols = ("success", "throughput", "median_d", "model_ms", "pauses", "underruns", "excess_acc", "deadline_misses")
    lines = [f"{'method':<12} {'+ms':>5} " + " ".join(f"{c:>15}" for c in cols)]
    for r in rows:
        lines.append(f"{r['method']:<12} {r['latency_ms']:>5.0f} " + " ".join(f"{r[c]:>15.3f}" for c in cols))
    return "\n".join(lines)


def plots(episodes: list[Episode], out_dir: Path, dt: float) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary(episodes)
    written = []
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for method in dict.fromkeys(r["method"] for r in rows):
        rs = [r for r in rows if r["method"] == method]
        sem = [np.std([e.success / e.wall_s for e in episodes if e.method == method and e.latency_ms == r["latency_ms"]])
               / np.sqrt(r["episodes"]) for r in rs]  # fmt: skip
        ax.errorbar(
            [r["latency_ms"] for r in rs], [r["throughput"] for r in rs], yerr=sem, marker="o", capsize=3, label=method
        )
    ax.set(
        xlabel="injected latency (ms)",
        ylabel="throughput (successes / s)",
        title="Throughput vs latency (Fig. 6 right)",
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    written.append(out_dir / "realtime_throughput.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 3.6))
    for method in dict.fromkeys(e.method for e in episodes):
        es = [e for e in episodes if e.method == method]
        times = np.cumsum([e.wall_s for e in es])
        ax.step(times, np.cumsum([e.success for e in es]), where="post", label=method)
    ax.set(
        xlabel="wall time (s), all latencies back to back",
        ylabel="cumulative successes",
        title="Successes vs time (Fig. 6 left)",
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    written.append(out_dir / "realtime_cumulative.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for method in dict.fromkeys(e.method for e in episodes):
        e = next(e for e in episodes if e.method == method and e.latency_ms == max(x.latency_ms for x in episodes))
        y = np.asarray(e.lateral)
        tt = np.arange(len(y)) * dt
        axes[0].plot(tt, y, label=method)
        axes[1].plot(tt[1:], np.diff(y) / dt)
        axes[2].plot(tt[2:], np.diff(y, n=2) / dt**2)
    for ax, label in zip(axes, ("action (dim 0)", "velocity", "acceleration"), strict=True):
        ax.set_ylabel(label)
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(fontsize=7, ncol=3)
    axes[0].set_title(f"One episode per method at +{max(x.latency_ms for x in episodes):.0f} ms (Fig. 1 bottom)")
    fig.tight_layout()
    written.append(out_dir / "realtime_traces.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written


def agreement(cfg: RealtimeConfig, episodes: list[Episode], out_dir: Path) -> list[dict[str, Any]]:
    """Simulated-clock solve rate (and Wilson interval) at the median delay the wall clock produced."""
    from rtc.bench.engine import METHOD_SPECS, make_rollout_fn
    from rtc.bench.pipeline import policy_for
    from rtc.bench.presets import PRESETS
    from rtc.bench.stats import wilson_interval
    from rtc.models import as_velocity_fn
    from rtc.tasks import get_task

    bench_cfg = dataclasses.replace(PRESETS[cfg.preset], tasks=(cfg.task,))
    task = get_task(cfg.task)
    model, _ = policy_for(bench_cfg, task, out_dir, progress=False, log=lambda *_: None)
    apply, params = as_velocity_fn(model)
    h, rows, fns = bench_cfg.horizon, [], {}
    for r in summary(episodes):
        if r["method"] not in METHOD_SPECS:
            continue
        d = int(min(round(r["median_d"]), h // 2))
        s = min(max(d, cfg.min_execution_horizon, 1), h - d)
        fn = fns.setdefault(r["method"], make_rollout_fn(task, apply, r["method"], h, task.action_dim, 512))
        st = fn(params, params, jax.random.key(cfg.seed + 1), d, s, 5.0, bench_cfg.num_flow_steps)
        k, n = int(np.sum(np.asarray(st.success))), len(np.asarray(st.success))
        lo, hi = wilson_interval(k, n)
        wk, wn = round(r["success"] * r["episodes"]), r["episodes"]
        wlo, whi = wilson_interval(wk, wn)
        rows.append({"method": r["method"], "latency_ms": r["latency_ms"], "d": d, "s": s, "wall": r["success"],
                     "wall_ci": (wlo, whi), "sim": k / n, "sim_ci": (lo, hi), "overlap": wlo <= hi and lo <= whi})  # fmt: skip
    return rows


def format_agreement(rows: list[dict[str, Any]]) -> str:
    lines = [
        f"{'method':<12} {'+ms':>5} {'d':>3} {'s':>3} {'wall clock':>22} {'simulated clock':>22}  intervals overlap"
    ]
    for r in rows:
        w, sm = r["wall_ci"], r["sim_ci"]
        lines.append(f"{r['method']:<12} {r['latency_ms']:>5.0f} {r['d']:>3} {r['s']:>3} {r['wall']:>6.2f} [{w[0]:.2f}, {w[1]:.2f}]"
                     f"     {r['sim']:>6.2f} [{sm[0]:.2f}, {sm[1]:.2f}]  {'yes' if r['overlap'] else 'NO'}")  # fmt: skip
    return "\n".join(lines)
