"""The built-in default job: RTC against its baselines on the analytic obstacle policy (paper Fig. 2/4).

A previous chunk, committed to one way round the obstacle, has executed ``s`` actions; inference
takes ``d`` steps. Every method generates the next chunk from the same noise; we report how well
each continues what the robot is already doing. ``compare`` is pure; ``plot`` and ``main`` are the
I/O edge.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import rtc
from rtc.jax import sample_bid, sample_flow, sample_inpaint, sample_rtc
from rtc.methods import FLOW_STEPS
from rtc.models.analytic import GaussianMixtureField, obstacle_field
from rtc.utils.plotting import pyplot, save

METHODS = ("naive", "rtc", "hard", "inpaint", "bid")


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    horizon: int = 16  # H, actions per chunk
    inference_delay: int = 3  # d, actions that run while the next chunk is computed
    execution_horizon: int = 5  # s, actions executed from each chunk
    num_steps: int = FLOW_STEPS  # flow (Euler) steps, as in the paper
    batch: int = 512  # independent trials per method
    bid_samples: int = 16  # candidates per BID decision
    prev_mode: int = 2  # the previous chunk's mode: above the obstacle, highest clearance
    seed: int = 0
    episodes: int = 8  # closed-loop episodes per method (simulated clock)
    episode_steps: int = 24  # control steps per episode: through the obstacle and out


@dataclasses.dataclass(frozen=True)
class DemoResult:
    config: DemoConfig
    prev_chunk: np.ndarray  # [batch, H, 2], shifted to the new chunk's steps
    chunks: dict[str, np.ndarray]  # method -> [batch, H, 2]
    metrics: dict[str, dict[str, float]]  # method -> metric -> value


def previous_chunk(field: GaussianMixtureField, cfg: DemoConfig, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The executing chunk (one noisy sample of ``prev_mode``) shifted by s, and the new chunk's phase."""
    phase = jnp.full((cfg.batch,), 4.0)
    full = field.means_fn(phase)[:, cfg.prev_mode]
    full = full + field.stds[cfg.prev_mode] * jax.random.normal(key, full.shape)
    s = cfg.execution_horizon
    return jnp.concatenate([full[:, s:], jnp.full_like(full[:, :s], jnp.nan)], axis=1), phase + s


def compare(cfg: DemoConfig = DemoConfig()) -> DemoResult:
    field = obstacle_field(cfg.horizon)
    k_prev, k_noise, k_bid = jax.random.split(jax.random.key(cfg.seed), 3)
    prev, obs = previous_chunk(field, cfg, k_prev)
    noise = jax.random.normal(k_noise, prev.shape)
    d, s, n = cfg.inference_delay, cfg.execution_horizon, cfg.num_steps
    bid_noise = jnp.concatenate([noise[None], jax.random.normal(k_bid, (cfg.bid_samples - 1, *prev.shape))])
    chunks = {
        "naive": sample_flow(field, obs, noise, n),
        "rtc": sample_rtc(field, obs, noise, prev, d, s, n, schedule="exp"),
        "hard": sample_rtc(field, obs, noise, prev, d, s, n, schedule="hard"),
        "inpaint": sample_inpaint(field, obs, noise, prev, d, s, n),
        "bid": sample_bid(field, obs, bid_noise, prev, d, s, n),
    }
    chunks = {m: np.asarray(c) for m, c in chunks.items()}
    prev_np = np.asarray(prev)
    metrics = {m: chunk_metrics(field, obs, c, prev_np, cfg) for m, c in chunks.items()}
    return DemoResult(cfg, prev_np, chunks, metrics)


def chunk_metrics(
    field: GaussianMixtureField, obs: jax.Array, chunks: np.ndarray, prev: np.ndarray, cfg: DemoConfig
) -> dict[str, float]:
    d, end = cfg.inference_delay, cfg.horizon - cfg.execution_horizon

    def err(sl: slice) -> float:
        return float(np.mean(np.linalg.norm(chunks[:, sl] - prev[:, sl], axis=-1)))

    modes = np.asarray(field.mode_of(obs, jnp.asarray(chunks)))
    side = np.asarray(field.means_fn.side(modes))
    return {
        "frozen_err": err(slice(0, d)),
        "overlap_err": err(slice(d, end)),
        # What the robot feels at the switch: the new chunk's first executed action vs the old plan.
        "switch_jump": float(np.mean(np.linalg.norm(chunks[:, d] - prev[:, d], axis=-1))),
        "same_mode": float(np.mean(modes == cfg.prev_mode)),
        "same_side": float(np.mean(side == int(field.means_fn.side(cfg.prev_mode)))),
    }


def format_table(result: DemoResult) -> str:
    cols = ("frozen_err", "overlap_err", "switch_jump", "same_mode", "same_side")
    lines = [f"{'method':<8} " + " ".join(f"{c:>11}" for c in cols)]
    for method, m in result.metrics.items():
        lines.append(f"{method:<8} " + " ".join(f"{m[c]:>11.3f}" for c in cols))
    return "\n".join(lines)


def plot(result: DemoResult, path: Path, example: int = 0) -> None:
    """Figure-4-style picture: the previous chunk, the frozen region, each method's new chunk, the mask."""
    plt = pyplot()

    cfg = result.config
    d, s, h = cfg.inference_delay, cfg.execution_horizon, cfg.horizon
    fig, (ax, axw) = plt.subplots(2, 1, figsize=(8, 6.5), height_ratios=(3, 1), sharex=True)
    steps = np.arange(h)
    ax.axvspan(-0.5, d - 0.5, color="0.85", label=f"frozen (d={d})")
    ax.axvspan(d - 0.5, h - s - 0.5, color="0.93", label="soft-masked overlap")
    ax.plot(steps, result.prev_chunk[example, :, 1], "k-o", lw=2.5, ms=4, label="previous chunk")
    colors = {"naive": "tab:orange", "rtc": "tab:red", "hard": "tab:blue", "inpaint": "tab:green", "bid": "tab:purple"}
    for method, chunks in result.chunks.items():
        ax.plot(steps, chunks[example, :, 1], "-o", ms=3, color=colors.get(method), label=method)
    ax.set_ylabel("lateral action (y)")
    ax.set_title(f"Next chunk around the obstacle (H={h}, d={d}, s={s}); trial {example}")
    ax.legend(loc="best", fontsize=8, ncol=2)
    for schedule in ("exp", "linear", "hard"):
        axw.step(steps, rtc.prefix_weights(d, s, h, schedule), where="mid", label=schedule)
    axw.set_ylabel("mask W")
    axw.set_xlabel("index in new chunk")
    axw.legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    save(fig, path, dpi=120)


CLOSED_LOOP_METHODS = ("naive", "rtc", "hard", "inpaint", "bid", "te_sparse", "te_dense", "synchronous")


def closed_loop(cfg: DemoConfig) -> tuple[dict[str, dict[str, float]], dict[str, np.ndarray]]:
    """Every runtime strategy on the simulated clock: the policy sees the phase, d and s_min fixed.

    Returns per-method means over episodes of the runtime's smoothness metrics, and the executed
    lateral action of the first episode per method ``[episode_steps]``.
    """
    from rtc.methods import get_method
    from rtc.metrics import episode_metrics
    from rtc.runtime import VelocityPolicy, simulate

    field = obstacle_field(cfg.horizon)
    summary, traces = {}, {}
    for method in CLOSED_LOOP_METHODS:
        policy = VelocityPolicy(
            field,
            cfg.horizon,
            2,
            method=get_method(method).policy_method,
            num_steps=cfg.num_steps,
            bid_samples=cfg.bid_samples,
            seed=cfg.seed,
        )
        rows = []
        for episode in range(cfg.episodes):
            phase = [0.0]

            def advance(_action: np.ndarray, phase: list[float] = phase) -> np.float32:
                phase[0] += 1.0
                return np.float32(phase[0])

            run = simulate(
                policy, method, np.float32(0.0), advance, cfg.episode_steps, cfg.inference_delay, cfg.execution_horizon
            )
            rows.append(episode_metrics(run.steps, pauses=run.pause_ticks) | {"ticks": float(run.ticks)})
            if episode == 0:
                traces[method] = run.actions[:, 1]
        summary[method] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    return summary, traces


def format_closed_loop(summary: dict[str, dict[str, float]]) -> str:
    cols = ("jump_mean", "jump_max", "acc_max", "underruns", "ticks")
    lines = [f"{'method':<12} " + " ".join(f"{c:>10}" for c in cols)]
    for method, m in summary.items():
        lines.append(f"{method:<12} " + " ".join(f"{m[c]:>10.3f}" for c in cols))
    return "\n".join(lines)


def plot_traces(traces: dict[str, np.ndarray], path: Path) -> None:
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for method, y in traces.items():
        axes[0].plot(y, label=method)
        axes[1].plot(np.diff(y, n=2), label=method)
    axes[0].set(title="executed lateral action (episode 0)", xlabel="control step", ylabel="y")
    axes[1].set(title="its acceleration (2nd difference)", xlabel="control step")
    axes[0].legend(fontsize=7, ncol=2)
    save(fig, path)


def write_csv(path: Path, table: dict[str, dict[str, float]]) -> Path:
    """One row per method, one column per metric (the docs' demo page is generated from these)."""
    cols = list(next(iter(table.values())))
    rows = [",".join(["method", *cols])] + [",".join([m, *(f"{v[c]:.6f}" for c in cols)]) for m, v in table.items()]
    path.write_text("\n".join(rows) + "\n")
    return path


def main(cfg: DemoConfig, out_dir: Path) -> DemoResult:
    result = compare(cfg)
    print(
        f"RTC vs baselines on the analytic obstacle policy: H={cfg.horizon}, d={cfg.inference_delay}, "
        f"s={cfg.execution_horizon}, n={cfg.num_steps} flow steps, {cfg.batch} trials per method"
    )
    print(format_table(result))
    print(
        "frozen_err/overlap_err: mean L2 to the previous chunk over the frozen prefix / rest of the overlap; "
        "same_mode: fraction that keeps the previous chunk's way round (chance 1/6)"
    )
    png = out_dir / "demo_chunks.png"
    plot(result, png)
    csv = write_csv(out_dir / "demo_metrics.csv", result.metrics)
    print(f"wrote {png} and {csv}")
    summary, traces = closed_loop(cfg)
    print(
        f"\nClosed loop on the simulated clock ({cfg.episodes} episodes x {cfg.episode_steps} steps, d={cfg.inference_delay}, "
        f"s_min={cfg.execution_horizon}): means per episode"
    )
    print(format_closed_loop(summary))
    print("jump: ||executed - old chunk's plan|| at each chunk switch; ticks: control periods incl. pauses")
    trace_png = out_dir / "demo_closed_loop.png"
    plot_traces(traces, trace_png)
    print(f"wrote {trace_png} and {write_csv(out_dir / 'demo_closed_loop.csv', summary)}")
    return result
