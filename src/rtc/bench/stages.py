"""Where a benchmark run's time goes: seconds per stage and task, for the summary's table.

A stage that loads from the cache shows as the seconds it took to load, so a resumed run's table
says what this run cost, not what the cached work once did (that is in the log it was made with).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from collections.abc import Iterator
from pathlib import Path


@dataclasses.dataclass
class StageTimes:
    """``(task, stage, seconds)`` in the order the stages ran."""

    rows: list[tuple[str, str, float]] = dataclasses.field(default_factory=list)

    @contextlib.contextmanager
    def stage(self, task: str, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.rows.append((task, name, time.perf_counter() - t0))

    def write(self, path: Path) -> None:
        rows = [{"task": t, "stage": s, "seconds": round(sec, 3)} for t, s, sec in self.rows]
        path.write_text(json.dumps({"stages": rows}, indent=1) + "\n")

    def table(self) -> str:
        """A Markdown table, one row per stage, with its share of the whole."""
        total = sum(sec for _, _, sec in self.rows) or 1.0
        lines = ["| task | stage | seconds | share |", "| --- | --- | --- | --- |"]
        lines += [f"| {t} | {s} | {sec:.1f} | {sec / total:.0%} |" for t, s, sec in self.rows]
        return "\n".join([*lines, f"| all | | {sum(sec for _, _, sec in self.rows):.1f} | 100% |"])
