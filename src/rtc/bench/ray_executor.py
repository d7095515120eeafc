"""``rtc bench --executor ray``: the sweep's shards (``rtc.utils.workunits``) as Ray tasks.

Each of ``units`` shards is one Ray task that needs ``cpus_per_unit`` CPUs; it runs
``run_bench(..., shard=Shard(i, units))`` into the shared ``--out`` folder (every node must see
it: a cluster filesystem), then the driver merges the shard files exactly as ``--merge`` does. A
worker that dies mid-unit (a node lost, a process killed) is retried by Ray (``max_retries``); the
retry resumes from the rows the unit had already appended to its CSV, so nothing is computed
twice and the merged CSV equals an unsharded run's. Progress: units done / total.

Ray is an optional extra (``rtc[ray]``); ``address`` empty starts a local Ray on this machine (or
joins the one already initialised in this process), ``"auto"`` joins a running cluster.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rtc.bench.presets import BenchConfig
from rtc.utils.workunits import Shard


def _run_unit(cfg: BenchConfig, out_dir: str, index: int, count: int, tasks: list[Any] | None) -> str:
    """One shard in a Ray worker: the rows it owns into its own CSV (resuming any it already has)."""
    from rtc.bench.pipeline import run_bench

    path = run_bench(cfg, Path(out_dir), progress=False, log=lambda *_: None, tasks=tasks, shard=Shard(index, count))
    return str(path)


def run_on_ray(
    cfg: BenchConfig,
    out_dir: Path,
    units: int,
    address: str = "",
    cpus_per_unit: float = 1.0,
    max_retries: int = 3,
    tasks: list[Any] | None = None,
    progress: bool = True,
    log: Any = print,
) -> Path:
    """Run the sweep as ``units`` Ray tasks, then merge their CSVs; returns the merged CSV."""
    try:
        import ray
    except ImportError as e:
        raise SystemExit("--executor ray needs Ray: pip install 'rtc[ray]'") from e
    from tqdm.auto import tqdm

    from rtc.bench.pipeline import merge_shards

    if units < 1:
        raise ValueError(f"units must be >= 1, got {units}")
    if not ray.is_initialized():
        ray.init(address=address or None, include_dashboard=False, log_to_driver=False)
    out_dir.mkdir(parents=True, exist_ok=True)
    remote = ray.remote(num_cpus=cpus_per_unit, max_retries=max_retries)(_run_unit)
    pending = [remote.remote(cfg, str(out_dir.resolve()), i, units, tasks) for i in range(units)]
    bar = tqdm(total=units, desc="ray units", disable=not progress, dynamic_ncols=True)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        ray.get(done)  # a unit that failed after its retries raises here
        bar.update(1)
    bar.close()
    log(f"{units} Ray units done; merging")
    return merge_shards(cfg, out_dir, log, tasks)
