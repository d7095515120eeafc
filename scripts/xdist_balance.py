"""How evenly does ``make test`` load its xdist workers? Replays a run's per-test times.

Run: ``PYTEST_ADDOPTS=--junitxml=run.xml make test``, then
``.venv/bin/python scripts/xdist_balance.py run.xml [--workers 2]``

The suite's wall time is the busiest worker's. ``--dist loadfile`` keeps a file on one worker and
hands the files out in a queue: each worker starts with one, and whenever a worker holds two
tests or fewer that have not finished, it takes the next file (pytest-xdist 3.8's
``LoadScopeScheduling``). This replays that rule on the recorded test times for three queue orders:
xdist's default (most tests first), the collection order ``make test`` uses (files marked
``heavy`` first, see ``tests/conftest.py``; read from ``pytest --collect-only``), and the longest
files first (the classic greedy bound). It prints each worker's seconds of tests and the ratio of
the busiest to the ideal (total / workers). Collection and start-up are not in the times.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path


def file_times(junit: Path) -> dict[str, list[float]]:
    """Per test file, its tests' durations in run order (``classname`` ``tests.a.test_b`` -> file)."""
    files: dict[str, list[float]] = defaultdict(list)
    for case in ET.parse(junit).getroot().iter("testcase"):
        files[case.get("classname", "").replace(".", "/") + ".py"].append(float(case.get("time", 0.0)))
    return dict(files)


def replay(order: list[str], files: dict[str, list[float]], workers: int) -> list[float]:
    """Seconds of tests per worker when the files are handed out in ``order`` by xdist's rule."""
    queue = list(order)
    pending: list[list[float]] = [[] for _ in range(workers)]  # unfinished tests, the running one first
    clock = [0.0] * workers

    def maybe_take(w: int) -> None:
        if queue and len(pending[w]) <= 2:
            pending[w].extend(files[queue.pop(0)])

    for _ in range(2):  # one file each, then the top-up xdist does right after
        for w in range(workers):
            maybe_take(w)
    while any(pending):
        w = min((i for i in range(workers) if pending[i]), key=lambda i: clock[i] + pending[i][0])
        clock[w] += pending[w].pop(0)
        maybe_take(w)
    return clock


def collection_order(files: dict[str, list[float]]) -> list[str]:
    """The files in ``pytest --collect-only`` order (what ``--no-loadscope-reorder`` hands out)."""
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider"],
        capture_output=True,
        text=True,
        check=False,
    ).stdout
    order = list(dict.fromkeys(line.split("::")[0] for line in out.splitlines() if line.startswith("tests/")))
    return [f for f in order if f in files] + [f for f in files if f not in order]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("junit", type=Path, help="the --junitxml file of a full run")
    parser.add_argument("--workers", type=int, default=2, help="xdist workers (make test: one per core, up to 4)")
    args = parser.parse_args()
    if args.workers < 1:
        parser.error(f"--workers must be >= 1; got {args.workers}")
    files = file_times(args.junit)
    total = sum(sum(t) for t in files.values())
    ideal = total / args.workers
    orders = {
        "xdist default (most tests first)": sorted(files, key=lambda f: -len(files[f])),
        "make test (heavy files first)": collection_order(files),
        "longest files first": sorted(files, key=lambda f: -sum(files[f])),
    }
    print(f"{len(files)} files, {total:.0f} s of tests, ideal {ideal:.0f} s per worker ({args.workers} workers)\n")
    print("| queue order | seconds per worker | busiest / ideal |\n| --- | --- | --- |")
    for name, order in orders.items():
        clock = replay(order, files, args.workers)
        print(f"| {name} | {' / '.join(f'{c:.0f}' for c in clock)} | {max(clock) / ideal:.3f} |")


if __name__ == "__main__":
    main()
