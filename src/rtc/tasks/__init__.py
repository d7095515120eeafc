"""Tasks for the benchmark: a fast suite of dynamic 2-D tasks in pure JAX with scripted, multimodal
experts (the default), behind the same ``Task`` interface as the Kinetix levels."""

from rtc.tasks.base import Task
from rtc.tasks.catch import Catch
from rtc.tasks.obstacle import Obstacle
from rtc.tasks.swingup import Swingup

SUITE: dict[str, Task] = {t.name: t for t in (Obstacle(), Catch(), Swingup())}


def get_task(name: str) -> Task:
    if name not in SUITE:
        raise ValueError(f"task must be one of {tuple(SUITE)}, got {name!r}")
    return SUITE[name]


__all__ = ["SUITE", "Catch", "Obstacle", "Swingup", "Task", "get_task"]
