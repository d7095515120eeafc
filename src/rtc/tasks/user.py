"""A user's own task by import path: ``package.module:Name`` or ``path/to/file.py:Name``.

``Name`` may be a class (instantiated without arguments), a function returning a task, or a task
object. What comes back must have the ``rtc.tasks.Task`` attributes; a missing one is named.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Any

from rtc.tasks.base import Task

REQUIRED = ("name", "obs_dim", "action_dim", "max_steps", "action_noise", "reset", "step", "expert")


def _module(where: str) -> Any:
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise ValueError(f"task file {where!r} does not exist")
        name = f"rtc_user_task_{abs(hash(str(path.resolve())))}"
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            raise ValueError(f"cannot import the task file {where!r}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses look their module up while the file executes
        spec.loader.exec_module(module)
        return module
    try:
        return importlib.import_module(where)
    except ImportError as e:
        raise ValueError(f"cannot import task module {where!r}: {e}") from e


def load_task(spec: str) -> Task:
    """The task named by ``spec`` (``module:Name`` or ``file.py:Name``), checked against ``Task``."""
    where, sep, attr = spec.rpartition(":")
    if not sep or not where or not attr:
        raise ValueError(f"task must be 'package.module:Name' or 'path/to/file.py:Name', got {spec!r}")
    module = _module(where)
    if not hasattr(module, attr):
        raise ValueError(f"{where!r} has no attribute {attr!r}")
    obj = getattr(module, attr)
    is_factory = isinstance(obj, type) or (callable(obj) and not hasattr(obj, "reset"))
    task = obj() if is_factory else obj
    missing = [a for a in REQUIRED if not hasattr(task, a)]
    if missing:
        raise ValueError(f"{spec} is not a Task: it lacks {', '.join(missing)} (see rtc.tasks.base.Task)")
    for a in ("obs_dim", "action_dim", "max_steps"):
        if not isinstance(getattr(task, a), int) or getattr(task, a) < 1:
            raise ValueError(f"{spec}: {a} must be a positive int, got {getattr(task, a)!r}")
    return task
