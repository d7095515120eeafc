"""Can a Python control loop hold 50 Hz on this machine while a flow policy infers in the background?

Run: ``.venv/bin/python benchmarks/control_loop_timing.py [--episodes 3] [--channel 256]``

Each row runs ``rtc.wallclock.run_episode`` (the loop of ``rtc wallclock``: the world ticks every
``dt`` of wall time, ``get_action`` is called without blocking) on ``swingup`` (100 ticks an
episode) and reports deadline misses (a tick that starts more than a whole period late), tick
lateness (how long after its scheduled time a tick started: the jitter a robot would see) and the
cost of ``get_action``. The baseline, measured in the same run, is the same loop with a policy that
answers instantly (no model): its lateness is the OS's sleep granularity. Then every method with an
MLP-Mixer flow policy (the paper's size by default; untrained: timing does not depend on the
weights) inferring in a background thread of the same process, then RTC through ``rtc serve`` on
loopback: with the server in the same process, and in a separate process (no shared GIL).
"""

from __future__ import annotations

import argparse
import dataclasses
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import jax
import numpy as np
from flax import nnx

from rtc.dev.timing import add_json_argument, write_json
from rtc.models import FlowMixer, MixerConfig
from rtc.runtime import VelocityPolicy
from rtc.serving import RemotePolicy
from rtc.serving.server import PolicyServer, ServerConfig
from rtc.tasks import get_task
from rtc.training import save_checkpoint
from rtc.wallclock import WallClockConfig, run_episode


class Instant:
    """No model: a constant chunk, returned at once."""

    method = None

    def __init__(self, horizon: int, action_dim: int) -> None:
        self.horizon, self.action_dim = horizon, action_dim

    def infer(self, obs, prev_chunk, inference_delay, execution_horizon):
        return np.zeros((self.horizon, self.action_dim), np.float32)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve_in_subprocess(model: FlowMixer, task, cfg: MixerConfig, tmp: Path) -> tuple[subprocess.Popen, int]:
    path = tmp / "policy.msgpack"
    save_checkpoint(
        path,
        model,
        {"model": dataclasses.asdict(cfg), "obs_dim": task.obs_dim, "action_dim": task.action_dim, "task": task.name},
    )
    port = free_port()
    cmd = [
        sys.executable,
        "-c",
        "from rtc.cli import main; main()",
        "serve",
        "--policy",
        "checkpoint",
        "--checkpoint",
        str(path),
        "--port",
        str(port),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=1)
            return proc, port
        except OSError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError("the policy server did not come up within 120 s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3, help="episodes per row (100 ticks each)")
    parser.add_argument("--dt", type=float, default=0.02, help="control period (default 0.02 s: 50 Hz)")
    parser.add_argument("--channel", type=int, default=256, help="MLP-Mixer width (paper: 256)")
    add_json_argument(parser)
    args = parser.parse_args()

    task = get_task("swingup")
    mcfg = MixerConfig(channel_dim=args.channel, channel_hidden_dim=2 * args.channel)
    model = FlowMixer(task.obs_dim, task.action_dim, mcfg, rngs=nnx.Rngs(0))
    step_fn = jax.jit(task.step)
    h, a = mcfg.horizon, task.action_dim
    cfg = WallClockConfig(task="swingup", dt=args.dt, min_execution_horizon=2)

    def local(method: str) -> VelocityPolicy:
        return VelocityPolicy(model, h, a, method=method)

    state, obs = task.reset(jax.random.key(0))
    step_fn(jax.random.key(0), state, np.zeros(a, np.float32))  # compile the world before timing it

    def rows_for(name: str, policy, method: str) -> dict:
        for prev in (None, np.zeros((h, a), np.float32)):  # compile plain and guided paths (server side too)
            policy.infer(np.asarray(obs), prev, 1, 2)
        eps = [run_episode(task, policy, method, cfg, jax.random.key(k), step_fn) for k in range(args.episodes)]
        late = np.concatenate([e.tick_late_ms for e in eps])
        cost = np.concatenate([e.get_action_us for e in eps])
        lat = [x * 1e3 for e in eps for x in e.latency_s]
        return {
            "name": name,
            "ticks": len(late),
            "misses": sum(e.deadline_misses for e in eps),
            "late_p50": np.median(late),
            "late_p99": np.percentile(late, 99),
            "late_max": late.max(),
            "cost_p99": np.percentile(cost, 99),
            "infer_ms": np.median(lat) if lat else 0.0,
            "d": np.median([x for e in eps for x in e.observed_delays] or [0]),
        }

    rows = [rows_for("no model (baseline)", Instant(h, a), "naive")]
    for method in ("synchronous", "naive", "te_sparse", "te_dense", "rtc"):
        rows.append(rows_for(f"{method}, in-process", local("rtc" if method == "rtc" else "naive"), method))
    with PolicyServer(local, h, a, "mixer", ServerConfig(port=0)) as srv:
        remote = RemotePolicy(f"ws://127.0.0.1:{srv.port}", method="rtc")
        rows.append(rows_for("rtc, server thread", remote, "rtc"))
        remote.close()
    with tempfile.TemporaryDirectory() as tmp:
        proc, port = serve_in_subprocess(model, task, mcfg, Path(tmp))
        try:
            remote = RemotePolicy(f"ws://127.0.0.1:{port}", method="rtc")
            rows.append(rows_for("rtc, server process", remote, "rtc"))
            remote.close()
        finally:
            proc.terminate()
            proc.wait(10)

    base = rows[0]["late_p99"]
    print(
        f"control loop at {1 / args.dt:.0f} Hz on swingup, MLP-Mixer channel {args.channel}, "
        f"{args.episodes} episodes per row, {jax.device_count()} x {jax.devices()[0].platform}"
    )
    head = (
        "ticks",
        "misses",
        "late p50 ms",
        "late p99 ms",
        "late max ms",
        "p99/base",
        "get_action p99 us",
        "infer ms",
        "median d",
    )
    print(f"{'configuration':<24}" + "".join(f"{c:>18}" for c in head))
    for r in rows:
        vals = (
            r["ticks"],
            r["misses"],
            r["late_p50"],
            r["late_p99"],
            r["late_max"],
            r["late_p99"] / base,
            r["cost_p99"],
            r["infer_ms"],
            r["d"],
        )
        print(f"{r['name']:<24}" + "".join(f"{v:>18.2f}" if isinstance(v, float) else f"{v:>18}" for v in vals))
    table = [{k: v if isinstance(v, str) else float(v) for k, v in r.items()} for r in rows]
    write_json(args.json, "control_loop_timing", table, episodes=args.episodes, dt=args.dt, channel=args.channel)


if __name__ == "__main__":
    main()
