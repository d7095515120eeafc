"""The benchmark's sweep as work units any cluster scheduler can run, and their merge.

A unit is one sweep cell (task x method x d x s x beta x flow steps x seed), named by its key.
``Shard(index, count)`` owns the units whose key hashes (sha256) to ``index`` modulo ``count``:
a partition that does not depend on the machine, the order or the other units, so ``--shard
$SLURM_ARRAY_TASK_ID/$N`` (0-based) on N machines runs every unit exactly once. A unit's result
does not depend on where it ran either: its noise comes from the cell's seed, the same for every
method so that paired differences stay paired. Each shard writes its own CSV
(``results-<preset>.shard-I-of-N.csv``); ``merge_rows`` combines shard files into one, refusing a
unit that two files report differently and naming the units no file has.
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from collections.abc import Callable, Iterable, Sequence
from typing import Any

UnitKey = tuple[str, ...]
WALL_TIME_COLUMNS = ("seconds",)  # differ between machines; never a disagreement


@dataclasses.dataclass(frozen=True)
class Shard:
    """The ``index``-th (0-based) of ``count`` deterministic parts of the units."""

    index: int
    count: int

    def __post_init__(self) -> None:
        if self.count < 1 or not 0 <= self.index < self.count:
            raise ValueError(f"shard must be I/N with 0 <= I < N and N >= 1, got {self.index}/{self.count}")

    @staticmethod
    def parse(text: str) -> Shard:
        """``"I/N"`` (``--shard``), e.g. ``"3/8"``."""
        match = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
        if match is None:
            raise ValueError(f"shard must be I/N with 0 <= I < N (e.g. 0/4), got {text!r}")
        return Shard(int(match[1]), int(match[2]))

    def owns(self, key: UnitKey) -> bool:
        digest = hashlib.sha256("|".join(key).encode()).digest()
        return int.from_bytes(digest[:8], "big") % self.count == self.index

    @property
    def suffix(self) -> str:
        return f"shard-{self.index}-of-{self.count}"


def select(units: Iterable[Any], shard: Shard | None, key: Callable[[Any], UnitKey]) -> list[Any]:
    """The units ``shard`` owns (all of them for ``None``), in their given order."""
    return [u for u in units if shard is None or shard.owns(key(u))]


class MergeError(ValueError):
    """Shard files that disagree on a unit, or units that no file has."""


def merge_rows(
    parts: dict[str, list[dict[str, str]]],
    key: Callable[[dict[str, str]], UnitKey],
    expected: Sequence[UnitKey] | None = None,
) -> list[dict[str, str]]:
    """One row per unit from every file's rows (``{file name: rows}``): a unit reported by several
    files must agree on every column but the wall time; with ``expected``, every expected unit must
    be there and the rows come back in that order (else in order of first appearance)."""
    merged: dict[UnitKey, tuple[str, dict[str, str]]] = {}
    for name, rows in parts.items():
        for row in rows:
            k = key(row)
            if k in merged:
                first, seen = merged[k]
                diff = sorted(
                    c for c in set(row) | set(seen) if c not in WALL_TIME_COLUMNS and row.get(c) != seen.get(c)
                )
                if diff:
                    raise MergeError(f"unit {'|'.join(k)} differs between {first} and {name} in {diff}")
                continue
            merged[k] = (name, row)
    if expected is None:
        return [row for _, row in merged.values()]
    missing = [k for k in expected if k not in merged]
    if missing:
        shown = ", ".join("|".join(k) for k in missing[:5])
        raise MergeError(f"{len(missing)} of {len(expected)} units are in no file, e.g. {shown}: run their shards")
    return [merged[k][1] for k in expected]
