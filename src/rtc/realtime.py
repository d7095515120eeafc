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

from rtc.methods import METHODS, get_method
from rtc.metrics import episode_metrics
from rtc.plotting import pyplot, save
from rtc.runtime import LatencyInjected, RealTimeController, VelocityPolicy

# acceleration (2nd difference of commanded actions) beyond which a real arm would protective-stop
ACC_LIMITS = {"obstacle": 1.5, "catch": 1.5, "swingup": 1.5}
BREAKDOWN = ("model", "queue", "network", "injected", "other", "total")  # Table 2's columns, ms


@dataclasses.dataclass(frozen=True)
class RealtimeConfig:
    task: str = "obstacle"
    methods: tuple[str, ...] = ("synchronous", "naive", "te_sparse", "te_dense", "rtc", "training_time")
    latencies_ms: tuple[float, ...] = (0.0, 100.0, 200.0)  # injected on top of the model
    dt: float = 0.02  # control period (50 Hz, as the paper's robots)
    episodes: int = 8  # per method and latency
    min_execution_horizon: int = 4  # s_min (synchronous and te_sparse execute this many per chunk)
    remote: bool = False  # run the policy behind `rtc serve` on loopback
    preset: str = "cpu"  # the `rtc bench` (or `rtc kinetix`) preset whose (cached) policy is used
    levels_dir: str | None = None  # for task="kinetix-<level>": the level files (else $RTC_KINETIX_LEVELS)
    seed: int = 0

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise ValueError(f"methods must be among {METHODS}, got {unknown}")
        if self.dt <= 0 or self.episodes < 1 or any(x < 0 for x in self.latencies_ms):
            raise ValueError(f"need dt > 0, episodes >= 1 and latencies >= 0 ms; got dt={self.dt}, "
                             f"episodes={self.episodes}, latencies_ms={self.latencies_ms}")  # fmt: skip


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
    tick_late_ms: list[float]  # per tick: how late get_action was called after its scheduled time
    get_action_us: list[float]  # per tick: what the non-blocking get_action cost
    breakdown: dict[str, float] = dataclasses.field(default_factory=dict)  # Table 2, mean ms per inference


def run_episode(task: Any, policy: Any, method: str, cfg: RealtimeConfig, key: jax.Array, step_fn: Any) -> Episode:
    """One wall-clock episode: the world ticks every dt whatever the controller does.

    Deadline miss: a tick that starts more than a whole period after its scheduled time (the loop
    then runs late ticks back to back to catch up, as a fixed-rate robot loop does)."""
    k_reset, k_run = jax.random.split(key)
    state, obs = task.reset(k_reset)
    ctrl = RealTimeController(policy, method=method, dt=cfg.dt, min_execution_horizon=cfg.min_execution_horizon)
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
    limit = ACC_LIMITS.get(task.name, 1.5)
    return Episode(
        method, 0.0, success, wall, len(executed), pauses, misses, ctrl.underruns, int(np.sum(acc > limit)),
        [r.observed_delay for r in recs], [r.execution_horizon for r in recs], [r.latency_s for r in recs],
        episode_metrics(ctrl.steps, dt=1.0, pauses=pauses) if ctrl.steps else {}, acts[:, 0].tolist(),
        late_ms, cost_us,
    )  # fmt: skip


def _breakdown(e: Episode, policy: Any, first_timing: int) -> dict[str, float]:
    """The paper's Table 2 for one episode: mean ms per (non-warm-up) inference by component."""
    timings = getattr(policy, "timings", None)
    if timings is not None:  # remote: the server's and the client's clocks
        parts = [t.components() for t in timings[first_timing + 1 :] or timings[first_timing:]]
        return {k: float(np.mean([p[k] for p in parts])) for k in BREAKDOWN}
    total = float(np.mean(e.latency_s) * 1e3) if e.latency_s else 0.0
    return {"model": max(total - e.latency_ms, 0.0), "queue": 0.0, "network": 0.0, "injected": e.latency_ms,
            "other": 0.0, "total": total}  # fmt: skip


def run(cfg: RealtimeConfig, out_dir: Path, log: Any = print, models: dict[str, Any] | None = None) -> list[Episode]:
    """Every method x latency x episode on the wall clock. ``models``: from ``load_models`` (loaded
    here when not given; pass the same dict to ``agreement`` to load the policies once)."""
    models = models if models is not None else load_models(cfg, out_dir, log)
    task = models["task"]
    step_fn = jax.jit(task.step)
    state, _ = task.reset(jax.random.key(0))
    step_fn(jax.random.key(0), state, jnp.zeros(task.action_dim))  # compile the world before its clock starts
    h = models["horizon"]
    for latency in cfg.latencies_ms:
        steps = latency / 1e3 / cfg.dt
        if steps > h // 2:
            log(f"note: +{latency:.0f} ms is {steps:.1f} control steps at dt = {cfg.dt} s, more than H/2 = {h // 2}: "
                f"chunks will run out (underruns) and the simulated clock cannot compare (it needs d <= H/2)")  # fmt: skip
    server = None
    episodes: list[Episode] = []
    try:
        for method in cfg.methods:
            policy_method = get_method(method).policy_method
            for latency in cfg.latencies_ms:
                policy, server = _policy(models, task.action_dim, policy_method, cfg, server, latency)
                for ep in range(cfg.episodes):
                    key = jax.random.fold_in(jax.random.key(cfg.seed), ep)
                    first = len(getattr(policy, "timings", ()))
                    e = run_episode(task, policy, method, cfg, key, step_fn)
                    e.latency_ms = latency
                    e.breakdown = _breakdown(e, policy, first)
                    episodes.append(e)
                if hasattr(policy, "close"):
                    policy.close()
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


def _task_and_bench(cfg: RealtimeConfig, out_dir: Path, log: Any) -> tuple[Any, Any]:
    """The task and the bench configuration whose cached policy drives it. ``kinetix-<level>``:
    that level with the experts ``rtc kinetix run --preset <preset>`` trained (they must exist)."""
    from rtc.bench.presets import PRESETS
    from rtc.tasks import get_task

    if not cfg.task.startswith("kinetix-"):
        return get_task(cfg.task), dataclasses.replace(PRESETS[cfg.preset], tasks=(cfg.task,))
    from rtc.kinetix.env import KinetixTask
    from rtc.kinetix.levels import levels_dir
    from rtc.kinetix.pipeline import PRESETS as KINETIX_PRESETS
    from rtc.kinetix.pipeline import experts_for

    level, preset, folder = cfg.task.removeprefix("kinetix-"), KINETIX_PRESETS[cfg.preset], levels_dir(cfg.levels_dir)
    params, fingerprint, _ = experts_for(level, preset, folder, out_dir, log=log)
    if params is None:
        raise ValueError(f"no expert reached the '{cfg.preset}' preset's threshold on {level}: no policy to run")
    task = KinetixTask(level, folder, expert_params=params, fingerprint=fingerprint)
    return task, dataclasses.replace(preset.bench, tasks=(task.name,))


def load_models(cfg: RealtimeConfig, out_dir: Path, log: Any = print) -> dict[str, Any]:
    """The task and its ``rtc bench`` policies (trained now or loaded from the cache); the
    training-time twin only when ``cfg.methods`` asks for it."""
    from rtc.bench.pipeline import policy_for

    task, bench_cfg = _task_and_bench(cfg, out_dir, log)
    out: dict[str, Any] = {
        "horizon": bench_cfg.horizon,
        "bench_cfg": bench_cfg,
        "task": task,
        "obs0": task.reset(jax.random.key(0))[1],
    }
    out["policy"] = policy_for(bench_cfg, task, out_dir, progress=True, log=log)[0]
    if "training_time" in cfg.methods:
        tt = dataclasses.replace(bench_cfg.train, training_time_max_delay=max(bench_cfg.delays))
        out["training_time"] = policy_for(bench_cfg, task, out_dir, progress=True, log=log, train_cfg=tt)[0]
    return out


def _model_for(models: dict[str, Any], method: str) -> Any:
    return models["training_time" if get_method(method).needs_training_time else "policy"]


def _policy(
    models: dict[str, Any], action_dim: int, method: str, cfg: RealtimeConfig, server: Any, latency_ms: float
) -> tuple[Any, Any]:
    """In-process: the policy behind ``LatencyInjected``. Remote: a client that injects the latency
    itself (so it shows in the Table-2 breakdown) against one loopback server for the whole run."""
    h = models["horizon"]
    if not cfg.remote:
        key = ("local", method)  # one compiled policy per method, reused across latencies
        if key not in models:
            models[key] = VelocityPolicy(_model_for(models, method), h, action_dim, method=method)
        return LatencyInjected(models[key], latency_ms / 1e3), server
    from rtc.serving import RemotePolicy
    from rtc.serving.server import PolicyServer, ServerConfig
    from rtc.serving.spec import ArraySpec

    if server is None:

        def factory(m: str) -> Any:
            return VelocityPolicy(_model_for(models, m), h, action_dim, method=m)

        obs0 = np.asarray(models["obs0"])
        spec = ArraySpec(tuple(obs0.shape), str(obs0.dtype))
        name = f"bench-policy:{cfg.task}"
        server = PolicyServer(factory, h, action_dim, name, ServerConfig(port=0), observation_spec=spec).start()
    remote = RemotePolicy(f"ws://127.0.0.1:{server.port}", method=method)
    # build and compile the method's policy on the server before the clock starts (the controller's
    # own warm-up request carries no prev_chunk, so it only reaches the plain sampler)
    remote.infer(np.asarray(models["obs0"]), np.zeros((h, action_dim), np.float32), 0, h)
    remote.inject_latency_ms = latency_ms
    return remote, server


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
                "tick_late_p99_ms": float(np.percentile([x for e in es for x in e.tick_late_ms], 99)),
                "get_action_p99_us": float(np.percentile([x for e in es for x in e.get_action_us], 99)),
                "breakdown": {k: float(np.mean([e.breakdown[k] for e in es if e.breakdown]))
                              for k in BREAKDOWN if any(e.breakdown for e in es)},
            })  # fmt: skip
    return rows


def format_breakdown(rows: list[dict[str, Any]]) -> str:
    """The paper's Table 2 per method and latency: mean ms per inference by component."""
    lines = [f"{'method':<14} {'+ms':>5} " + " ".join(f"{k:>9}" for k in BREAKDOWN)]
    for r in rows:
        if r["breakdown"]:
            lines.append(
                f"{r['method']:<14} {r['latency_ms']:>5.0f} "
                + " ".join(f"{r['breakdown'][k]:>9.2f}" for k in BREAKDOWN)
            )
    return "\n".join(lines)


def format_summary(rows: list[dict[str, Any]]) -> str:
    cols = ("success", "throughput", "median_d", "model_ms", "pauses", "underruns", "excess_acc", "deadline_misses",
            "tick_late_p99_ms")  # fmt: skip
    lines = [f"{'method':<14} {'+ms':>5} " + " ".join(f"{c:>16}" for c in cols)]
    for r in rows:
        lines.append(f"{r['method']:<14} {r['latency_ms']:>5.0f} " + " ".join(f"{r[c]:>16.3f}" for c in cols))
    return "\n".join(lines)


def plots(episodes: list[Episode], out_dir: Path, dt: float) -> list[Path]:
    plt = pyplot()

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
    written.append(save(fig, out_dir / "realtime_throughput.png", ax))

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
    written.append(save(fig, out_dir / "realtime_cumulative.png", ax))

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
    written.append(save(fig, out_dir / "realtime_traces.png"))
    return written


def agreement(
    cfg: RealtimeConfig, episodes: list[Episode], out_dir: Path, models: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """Simulated-clock solve rate (and Wilson interval) at the median delay the wall clock produced.

    Rows whose wall-clock delay exceeds ``H/2`` get ``sim = None`` (the simulated protocol needs
    ``d <= s <= H - d``; clamping d would compare different experiments). ``synchronous`` is left out: on the simulated clock the world waits for each chunk, on the wall
    clock it runs on while the robot holds its last action, so the two are different experiments."""
    from rtc.bench.engine import make_rollout_fn
    from rtc.bench.stats import wilson_interval
    from rtc.models import as_velocity_fn

    rows_in = [r for r in summary(episodes) if r["method"] != "synchronous"]
    models = models if models is not None else load_models(cfg, out_dir, lambda *_: None)
    task = models["task"]
    h, rows, fns = models["horizon"], [], {}
    for r in rows_in:
        apply, params = as_velocity_fn(_model_for(models, r["method"]))
        d = round(r["median_d"])
        if d > h // 2:  # the simulated protocol needs d <= s <= H - d
            rows.append({"method": r["method"], "latency_ms": r["latency_ms"], "d": d, "s": None, "wall": r["success"],
                         "wall_ci": wilson_interval(round(r["success"] * r["episodes"]), r["episodes"]),
                         "sim": None, "sim_ci": None, "overlap": None})  # fmt: skip
            continue
        s = min(max(d, cfg.min_execution_horizon, 1), h - d)
        fn = fns.setdefault(r["method"], make_rollout_fn(task, apply, r["method"], h, task.action_dim, 512))
        st = fn(params, params, jax.random.key(cfg.seed + 1), d, s, 5.0, models["bench_cfg"].num_flow_steps)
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
        if sm is None:
            lines.append(f"{r['method']:<12} {r['latency_ms']:>5.0f} {r['d']:>3}   - {r['wall']:>6.2f} [{w[0]:.2f}, {w[1]:.2f}]"
                         f"     not comparable: d > H/2")  # fmt: skip
            continue
        lines.append(f"{r['method']:<12} {r['latency_ms']:>5.0f} {r['d']:>3} {r['s']:>3} {r['wall']:>6.2f} [{w[0]:.2f}, {w[1]:.2f}]"
                     f"     {r['sim']:>6.2f} [{sm[0]:.2f}, {sm[1]:.2f}]  {'yes' if r['overlap'] else 'NO'}")  # fmt: skip
    return "\n".join(lines)
