"""Does dynamic batching pay? ``rtc serve`` throughput and latency with batching on and off.

Run: ``.venv/bin/python benchmarks/serve_batching.py [--seconds 6] [--clients 1,4,16,64]``

The paper-size MLP-Mixer (H = 8 x 6 actions, Kinetix's 679-D observation; untrained: timing only)
is served with RTC; ``N`` robots send RTC requests back to back (each its own WebSocket connection,
all in one asyncio client process, so the load generator does not fight the server for the GIL).
Both server settings are measured in the same run, after ``PolicyServer.warm_up`` compiled every batch size.
Prints requests per second and p50 / p99 latency per setting and the batched / unbatched ratio.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import time

import numpy as np

from rtc.dev.timing import add_json_argument, write_json

H, A, OBS = 8, 6, 679


async def _robot(url: str, until: float, latencies: list[float]) -> None:
    from websockets.asyncio.client import connect

    from rtc.serving import wire

    rng = np.random.default_rng()
    prev = rng.standard_normal((H, A)).astype(np.float32)
    async with connect(url, max_size=None, compression=None) as ws:
        await ws.recv()  # metadata
        while time.monotonic() < until:
            request = {"state": rng.standard_normal(OBS).astype(np.float32), "rtc": {"prev_chunk": prev}}
            request["rtc"] |= {"inference_delay": 2, "execution_horizon": 3, "method": "rtc"}
            t0 = time.perf_counter()
            await ws.send(wire.packb(request))
            reply = wire.unpackb(await ws.recv())
            latencies.append(time.perf_counter() - t0)
            prev = reply["actions"]


def _load(url: str, clients: int, seconds: float, out) -> None:
    """One process: ``clients`` connections sending for ``seconds``; puts (requests/s, latencies ms)."""
    latencies: list[float] = []

    async def run() -> float:
        start = time.monotonic()
        await asyncio.gather(*(_robot(url, start + seconds, latencies) for _ in range(clients)))
        return time.monotonic() - start

    wall = asyncio.run(run())
    out.put((len(latencies) / wall, np.asarray(latencies) * 1e3))


def load(url: str, clients: int, seconds: float) -> tuple[float, np.ndarray]:
    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    proc = ctx.Process(target=_load, args=(url, clients, seconds, out))
    proc.start()
    result = out.get(timeout=seconds + 600)
    proc.join()
    return result


def main() -> None:
    import flax.nnx as nnx

    from rtc.models import FlowMixer, MixerConfig
    from rtc.serving.policies import ServedModel, as_served
    from rtc.serving.server import ServerConfig
    from rtc.serving.spec import ArraySpec

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0, help="measured seconds per setting")
    parser.add_argument("--clients", default="1,4,16,64")
    parser.add_argument("--window-ms", type=float, default=2.0)
    add_json_argument(parser)
    args = parser.parse_args()
    clients = [int(c) for c in args.clients.split(",")]
    model = FlowMixer(OBS, A, MixerConfig(), rngs=nnx.Rngs(0))
    served = as_served(ServedModel(model, H, A, ArraySpec((OBS,)), "mixer-paper-size"), "benchmark")
    settings = {"unbatched": 1, "batched": max(clients)}
    rows = {}
    for name, max_batch in settings.items():
        config = ServerConfig(port=0, max_batch=max_batch, batch_window_ms=args.window_ms)
        with served.server(config) as server:
            server.warm_up(np.zeros(OBS, np.float32), ["rtc"])  # every batch size compiled before timing
            url = f"ws://127.0.0.1:{server.port}"
            for n in clients:
                rows[name, n] = load(url, n, args.seconds)
                rate = rows[name, n][0]
                print(f"  {name:>9} {n:>3} clients: {rate:8.1f} req/s", flush=True)
    print(
        f"\nRTC requests to the paper-size Mixer (H={H} x {A}, obs {OBS}), n = 5 flow steps, {args.seconds:.0f} s per cell"
    )
    print(f"batching: up to {max(clients)} requests, window {args.window_ms} ms; unbatched: one request per call\n")
    print(
        f"{'clients':>7} | {'unbatched req/s':>15} {'p50 ms':>7} {'p99 ms':>7} | {'batched req/s':>13} {'p50 ms':>7} {'p99 ms':>7} | {'ratio':>6}"
    )
    for n in clients:
        (r1, l1), (r2, l2) = rows["unbatched", n], rows["batched", n]
        print(
            f"{n:>7} | {r1:>15.1f} {np.median(l1):>7.1f} {np.percentile(l1, 99):>7.1f} | "
            f"{r2:>13.1f} {np.median(l2):>7.1f} {np.percentile(l2, 99):>7.1f} | {r2 / r1:>5.2f}x"
        )
    table = [
        {"setting": name, "clients": n, "requests_per_s": rate, "p50_ms": float(np.median(lat))}
        | {"p99_ms": float(np.percentile(lat, 99))}
        for (name, n), (rate, lat) in rows.items()
    ]
    write_json(
        args.json, "serve_batching", table, seconds=args.seconds, window_ms=args.window_ms, max_batch=max(clients)
    )


if __name__ == "__main__":
    main()
