"""A user's own task by import path: ``package.module:Name`` or ``path/to/file.py:Name``.

``Name`` may be a class (instantiated without arguments), a function returning a task, or a task
object. What comes back must have the ``rtc.tasks.Task`` attributes; a missing one is named.
"""

from __future__ import annotations

from rtc.tasks.base import Task
from rtc.utils.imports import load_object

REQUIRED = ("name", "obs_dim", "action_dim", "max_steps", "action_noise", "reset", "step", "expert")


def load_task(spec: str) -> Task:
    """The task named by ``spec`` (``module:Name`` or ``file.py:Name``), checked against ``Task``."""
    obj = load_object(spec, "task")
    is_factory = isinstance(obj, type) or (callable(obj) and not hasattr(obj, "reset"))
    task = obj() if is_factory else obj
    missing = [a for a in REQUIRED if not hasattr(task, a)]
    if missing:
        raise ValueError(f"{spec} is not a Task: it lacks {', '.join(missing)} (see rtc.tasks.base.Task)")
    for a in ("obs_dim", "action_dim", "max_steps"):
        if not isinstance(getattr(task, a), int) or getattr(task, a) < 1:
            raise ValueError(f"{spec}: {a} must be a positive int, got {getattr(task, a)!r}")
    return task
