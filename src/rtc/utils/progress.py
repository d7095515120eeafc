"""The progress bar every long stage shows (training, collection, sweeps): one style, off when
``enabled`` is false (tests, quiet runs)."""

from __future__ import annotations

from typing import Any


def progress_bar(total: int, desc: str, enabled: bool) -> Any:
    """A ``tqdm`` bar over ``total`` units; imported lazily so that the robot-side install, which
    has no tqdm, never needs it."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, leave=False, dynamic_ncols=True)
