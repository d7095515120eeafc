"""Objects named by import path: ``package.module:Name`` or ``path/to/file.py:Name``.

One loader for everything a user plugs in by name (``rtc bench --task``, ``rtc serve --policy``).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Any


def _module(where: str, what: str) -> Any:
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise ValueError(f"{what} file {where!r} does not exist")
        name = f"rtc_user_{what}_{abs(hash(str(path.resolve())))}"
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            raise ValueError(f"cannot import the {what} file {where!r}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses look their module up while the file executes
        spec.loader.exec_module(module)
        return module
    try:
        return importlib.import_module(where)
    except ImportError as e:
        raise ValueError(f"cannot import {what} module {where!r}: {e}") from e


def load_object(spec: str, what: str) -> Any:
    """The attribute ``Name`` of the module or file ``spec`` names; ``what`` ("task", "policy")
    words the errors."""
    where, sep, attr = spec.rpartition(":")
    if not sep or not where or not attr:
        raise ValueError(f"{what} must be 'package.module:Name' or 'path/to/file.py:Name', got {spec!r}")
    module = _module(where, what)
    if not hasattr(module, attr):
        raise ValueError(f"{where!r} has no attribute {attr!r}")
    return getattr(module, attr)
