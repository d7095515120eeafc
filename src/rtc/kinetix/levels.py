"""Where the paper's 12 Kinetix level files are, and a clear error when they are not there.

The files are data published with the paper's benchmark (``worlds/l/`` of
github.com/Physical-Intelligence/real-time-chunking-kinetix); the project never ships them. A user
points at a folder with ``--levels-dir``, the ``RTC_KINETIX_LEVELS`` environment variable, or the
``levels_dir`` argument of ``KinetixTask``.
"""

from __future__ import annotations

import os
from pathlib import Path

# The paper's 12 dynamic levels (10 from Kinetix, 2 added by the paper).
LEVELS = (
    "car_launch",
    "cartpole_thrust",
    "catapult",
    "catcher_v3",
    "chain_lander",
    "grasp_easy",
    "h17_unicycle",
    "hard_lunar_lander",
    "mjc_half_cheetah",
    "mjc_swimmer",
    "mjc_walker",
    "trampoline",
)
ENV_VAR = "RTC_KINETIX_LEVELS"


def check_levels(levels: tuple[str, ...] | list[str], param: str = "levels") -> None:
    """Refuse any name that is not one of the paper's 12 levels, naming ``param`` (the caller's
    parameter or flag) and all 12."""
    unknown = [level for level in levels if level not in LEVELS]
    if unknown:
        raise ValueError(f"{param} must be among the paper's {', '.join(LEVELS)}; got {', '.join(unknown)}")


def task_name(level: str) -> str:
    """The benchmark's name of a level's task (CSV rows, figures, claims)."""
    return f"kinetix-{level}"


SOURCE = "https://github.com/Physical-Intelligence/real-time-chunking-kinetix (folder worlds/l/)"


def levels_dir(path: str | os.PathLike[str] | None = None) -> Path:
    """The level folder: ``path``, else ``$RTC_KINETIX_LEVELS``; it must hold the 12 files."""
    chosen = path if path is not None else os.environ.get(ENV_VAR)
    if chosen is None:
        raise FileNotFoundError(
            f"no Kinetix level folder given: pass --levels-dir DIR or set {ENV_VAR}=DIR; "
            f"the paper's level files are published at {SOURCE}"
        )
    folder = Path(chosen).expanduser().resolve()
    if not folder.is_dir():
        raise FileNotFoundError(
            f"Kinetix level folder {folder} does not exist; the paper's level files are published at {SOURCE}"
        )
    missing = [name for name in LEVELS if not (folder / f"{name}.json").is_file()]
    if missing:
        raise FileNotFoundError(
            f"{folder} lacks the level files {', '.join(f'{m}.json' for m in missing)}; "
            f"the paper's level files are published at {SOURCE}"
        )
    return folder


def level_path(level: str, path: str | os.PathLike[str] | None = None) -> Path:
    """Absolute path of one level file (kinetix looks relative paths up inside its own package)."""
    check_levels([level], param="level")
    return levels_dir(path) / f"{level}.json"
