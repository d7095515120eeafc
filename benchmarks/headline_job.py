"""The main job's wall time: ``make run`` on a fresh clone, where its time went, and whether its rows
are the committed ones.

Run: ``.venv/bin/python benchmarks/headline_job.py --json docs/results/timing/headline_job.json``

By default the checkout's ``HEAD`` is cloned into an empty temporary folder and installed there
(``make .venv/.installed``, not timed: the README's first command does it once per machine), then
``make run`` is timed in the clone. ``--here`` times ``rtc bench --jobs 2`` in this checkout
instead, into a temporary ``--out`` (nothing is cached outside ``--out``, so it costs what a fresh
clone's run costs, less the first imports' bytecode). The rows are the job's own per-stage
``timings-<preset>.json``, the clock around the job (wall, user and system seconds of it and its
children, the largest resident set of any of them; the install not included), and how many of its result rows have exactly
the successes of the committed cpu-preset rows for the same cells (``docs/results/bench-cpu``;
episodes near a threshold can differ between machines). The load average before the job started
says how much else was running: the number means something only near zero.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rtc.bench.sweep import KEY_FIELDS
from rtc.dev.timing import add_json_argument, write_json

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "docs" / "results" / "bench-cpu" / "results-cpu.csv"
JOBS = 2  # what `make run` passes


# Runs the timed command in a process of its own, so that its children's resource usage is the
# job's alone (this process's also counts the clone and the install, and a largest resident set
# cannot be subtracted); ru_maxrss is in kilobytes on Linux.
_USAGE = """import json, resource, subprocess, sys
subprocess.run(sys.argv[2:], check=True)
r = resource.getrusage(resource.RUSAGE_CHILDREN)
usage = {"user_s": round(r.ru_utime, 2), "system_s": round(r.ru_stime, 2), "max_rss_mb": round(r.ru_maxrss / 1024)}
open(sys.argv[1], "w").write(json.dumps(usage))
"""


def _successes(path: Path) -> dict[tuple[str, ...], str]:
    with path.open() as f:
        return {tuple(row[k] for k in KEY_FIELDS): row["successes"] for row in csv.DictReader(f)}


def _run(command: list[str], cwd: Path) -> None:
    print(f"$ {shlex.join(command)}  (in {cwd})", flush=True)
    subprocess.run(command, cwd=cwd, check=True)


def _settle(below: float, patience_s: float = 900.0) -> float:
    """Wait (up to ``patience_s``) for the 1-minute load average to fall below ``below`` before the
    clock starts, so that the recorded number is the job's alone; the load average it started at."""
    t0 = time.monotonic()
    if os.getloadavg()[0] >= below:
        print(f"waiting for the load average to fall below {below} (now {os.getloadavg()[0]:.2f})", flush=True)
    while os.getloadavg()[0] >= below and time.monotonic() - t0 < patience_s:
        time.sleep(5)
    return os.getloadavg()[0]


def timed_job(here: bool, work: Path, settle: float) -> tuple[Path, dict[str, float], str]:
    """Run the main job; its output folder, the clock around it, and the command that was timed."""
    if here:
        checkout, out = ROOT, work / "out"
        command = [str(ROOT / ".venv" / "bin" / "rtc"), "bench", "--jobs", str(JOBS), "--out", str(out)]
    else:
        checkout = work / "clone"
        _run(["git", "clone", "--quiet", str(ROOT), str(checkout)], work)
        _run(["make", ".venv/.installed"], checkout)
        out, command = checkout / "rtc-results", ["make", "run"]
    load = _settle(settle)
    usage = work / "usage.json"
    t0 = time.perf_counter()
    print(f"$ {shlex.join(command)}  (in {checkout}; timed)", flush=True)
    subprocess.run([sys.executable, "-c", _USAGE, str(usage), *command], cwd=checkout, check=True)
    wall = time.perf_counter() - t0
    clock = {"wall_s": round(wall, 2), **json.loads(usage.read_text()), "load_average_start": round(load, 2)}
    timed = shlex.join(command) if here else "make run (in a fresh clone, after make .venv/.installed)"
    return out, clock, timed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--here", action="store_true", help="time rtc bench in this checkout, not make run in a clone")
    parser.add_argument(
        "--settle", type=float, default=0.5, help="start the clock once the load average is below this (up to 15 min)"
    )
    parser.add_argument("--keep", type=Path, default=None, help="keep the job's output folder here (default: deleted)")
    add_json_argument(parser)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="headline-job-") as tmp:
        out, clock, timed = timed_job(args.here, Path(tmp), args.settle)
        (timings,) = out.glob("timings-*.json")
        preset = timings.stem.removeprefix("timings-")
        rows = json.loads(timings.read_text())["stages"]
        mine, committed = _successes(out / f"results-{preset}.csv"), _successes(COMMITTED)
        if args.keep is not None:
            shutil.copytree(out, args.keep, dirs_exist_ok=True)
    equal = sum(committed.get(key) == successes for key, successes in mine.items())
    print(
        f"{timed}: {clock['wall_s'] / 60:.1f} min; {equal} of {len(mine)} rows equal to the committed cpu rows; {clock}"
    )
    write_json(
        args.json,
        "headline_job",
        rows,
        **clock,
        timed=timed,
        fresh_clone=not args.here,
        preset=preset,
        jobs=JOBS,
        cells=len(mine),
        rows_equal_to_committed_cpu_rows=equal,
    )


if __name__ == "__main__":
    main()
