"""The option groups several commands share (where to write, progress bars, devices, work
units) and the helpers that read them; each group is a small frozen dataclass whose fields are
flags (``rtc.utils.flags``)."""

from __future__ import annotations

import argparse
import dataclasses

from rtc.utils.flags import command_line, without_flags
from rtc.utils.workunits import Shard


@dataclasses.dataclass(frozen=True)
class OutDir:
    out: str = "rtc-results"


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """Where a long run writes, whether it shows progress bars, how many devices it uses."""

    out: str = "rtc-results"
    progress: bool = True
    devices: int = 0


@dataclasses.dataclass(frozen=True)
class ShardOptions:
    """The sweep as work units on a cluster (``rtc.utils.workunits``)."""

    shard: str = ""
    merge: bool = False
    policies_only: bool = False


@dataclasses.dataclass(frozen=True)
class JobOptions:
    """Local parallelism of ``rtc bench``'s policy stage (the work units ``--shard`` splits)."""

    jobs: int = 1


HELP = {
    "out": "output directory",
    "progress": "progress bars",
    "devices": "local devices to split the sweep's rollouts (and PPO's seeds, or one seed's environments) over; 0 = all (on a CPU every core "
    "is a device unless XLA_FLAGS sets a count); results do not depend on it",
    "tasks": "a subset of the preset's tasks (control tasks stay control tasks)",
    "shard": "I/N (0 <= I < N): sweep only the I-th of N deterministic parts of the cells, into "
    "results-<preset>.shard-I-of-N.csv (a cluster job array: --shard $SLURM_ARRAY_TASK_ID/$N)",
    "executor": "local: this process; ray: the sweep as --ray-units shards, each a Ray task (rtc[ray]), merged at the end",
    "ray_address": "the Ray cluster to join ('auto': the running one); empty: start Ray on this machine",
    "ray_units": "how many shards (Ray tasks) the sweep is split into",
    "ray_cpus_per_unit": "CPUs Ray reserves for each unit",
    "jobs": "train the tasks' policies in this many processes at once (each one `--policies-only --shard I/N` "
    "unit, one device each), then sweep here: on N cores, N tasks' policies train side by side; 1 = all in this "
    "process",
    "policies_only": "train (or load) only the models of the tasks this --shard owns (one unit per task), no sweep: "
    "run it as a first job array so that the sweep's shards only load them",
    "merge": "combine the shard CSVs in --out into results-<preset>.csv (refuses disagreeing cells, names missing "
    "ones), then write the summary and figures",
    "task": "your own tasks instead of the suite: package.module:Name or path/to/file.py:Name (a class, factory "
    "or object with the rtc.tasks.Task attributes)",
    "levels_dir": "folder with the paper's level files (or $RTC_KINETIX_LEVELS)",
    "retrain_experts": "run PPO even for levels whose expert ships with the package (rtc/kinetix/experts/)",
    "outcomes": "survey: also run this many episodes per level of random actions and of PPO's policy, and say how "
    "they end (solved / died / timed out, share of the way to the goal); 0 = skip (needs --levels-dir; the "
    "engine compiles once for all levels)",
}


def preset_named(presets: dict[str, object], name: str) -> object:
    """The preset called ``name``, or a clear exit naming the valid ones."""
    if name not in presets:
        raise SystemExit(f"--preset must be one of {sorted(presets)}, got {name!r}")
    return presets[name]


def command_line_of(args: argparse.Namespace, replace: dict[str, str] | None = None) -> str:
    """How this run was started, for the summary's reproduce line, less the work-unit flags
    (``--shard``, ``--merge``: a merge's rows are the whole run's); ``replace`` swaps the first
    occurrence of each given word."""
    argv = without_flags(without_flags(args.argv, ShardOptions), JobOptions)
    for old, new in (replace or {}).items():
        if old in argv:
            argv[argv.index(old)] = new
    return command_line(argv)


def merging(units: ShardOptions) -> bool:
    """``--merge``, refused beside the flags that contradict it."""
    if units.merge and units.shard:
        raise SystemExit("--merge combines the shards' CSVs: give it without --shard")
    if units.merge and units.policies_only:
        raise SystemExit("--merge combines the shards' CSVs: give it without --policies-only")
    return units.merge


def shard_of(text: str) -> Shard | None:
    """``--shard I/N`` (empty: the whole run), or a clear exit."""
    if not text:
        return None
    try:
        return Shard.parse(text)
    except ValueError as e:
        raise SystemExit(f"--shard: {e}") from None
