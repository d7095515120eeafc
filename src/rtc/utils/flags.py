"""Config dataclasses as command-line flags: every field of a frozen config is ``--field-name``.

One convention for every ``rtc`` subcommand (``rtc.cli``): the flags come from the config
dataclass, a preset is a named instance of it, and a flag given on the command line replaces
that field of the preset (flags not given keep the preset's value, so the help shows each
preset's default once instead of duplicating it). Types, from the dataclass's annotations:

- ``int``, ``float``, ``str``: as is; ``X | None``: as ``X``;
- ``bool``: ``--field`` / ``--no-field``;
- ``tuple[X, ...]``: comma-separated (``--delays 0,1,2``; ``--tasks ""`` is the empty tuple);
- ``Literal[...]``: one of its values;
- a nested config dataclass: its fields under the field's name (``--train-steps``, ``--ppo-seeds``).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import types
import typing
from collections.abc import Callable, Iterable
from typing import Any


def _parse_tuple(item: Callable[[str], Any]) -> Callable[[str], tuple[Any, ...]]:
    def parse(text: str) -> tuple[Any, ...]:
        return tuple(item(x.strip()) for x in text.split(",") if x.strip())

    parse.__name__ = f"comma-separated {getattr(item, '__name__', 'value')}s"
    return parse


def _strip_optional(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _argument(tp: Any) -> dict[str, Any]:
    """``add_argument`` keywords for a field type."""
    tp = _strip_optional(tp)
    origin = typing.get_origin(tp)
    if tp is bool:
        return {"action": argparse.BooleanOptionalAction}
    if origin is typing.Literal:
        return {"choices": typing.get_args(tp)}
    if origin is tuple:
        (item, *_rest) = typing.get_args(tp)
        return {"type": _parse_tuple(_strip_optional(item)), "metavar": "A,B,..."}
    if tp in (int, float, str):
        return {"type": tp, "metavar": tp.__name__.upper()}
    raise TypeError(f"no command-line form for a field of type {tp!r}")


def _flag(dotted: str) -> str:
    """``bench.train_steps`` -> ``--bench-train-steps``."""
    return "--" + dotted.replace(".", "-").replace("_", "-")


def _dest(prefix: str, name: str) -> str:
    return f"cfg__{prefix}{name}"


def add_config_flags(
    parser: argparse.ArgumentParser,
    config_cls: type,
    *,
    shown: Any = None,
    shown_as: str = "default",
    skip: Iterable[str] = (),
    help_of: dict[str, str] | None = None,
    _prefix: str = "",
) -> None:
    """Add ``--field-name`` for every field of ``config_cls`` (recursing into nested configs).
    ``shown``: the instance whose values the help lists, as ``(<shown_as>: value)`` (default: the
    class's defaults); ``skip``: dotted field names the subcommand sets itself; ``help_of``: a
    description per dotted name."""
    skip, help_of = set(skip), help_of or {}
    hints = typing.get_type_hints(config_cls)
    for field in dataclasses.fields(config_cls):
        dotted = f"{_prefix}{field.name}"
        if dotted in skip:
            continue
        tp = hints[field.name]
        value = _shown_value(shown, field)
        if dataclasses.is_dataclass(tp):
            add_config_flags(
                parser, tp, shown=value, shown_as=shown_as, skip=skip, help_of=help_of, _prefix=f"{dotted}."
            )
            continue
        flag = _flag(dotted)
        text = " ".join(x for x in (help_of.get(dotted), f"({shown_as}: {_format(value)})") if x)
        parser.add_argument(flag, dest=_dest(_prefix, field.name), default=None, help=text, **_argument(tp))


def _shown_value(shown: Any, field: dataclasses.Field) -> Any:
    if shown is not None:
        return getattr(shown, field.name)
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return None


def _format(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value) or '""'
    return str(value).replace("%", "%%")  # argparse formats help with %


def config_from_args(base: Any, args: argparse.Namespace, _prefix: str = "") -> Any:
    """``base`` with every field given on the command line replaced (nested configs included)."""
    changes = {}
    for field in dataclasses.fields(base):
        value = getattr(base, field.name)
        if dataclasses.is_dataclass(value):
            nested = config_from_args(value, args, f"{_prefix}{field.name}.")
            if nested is not value:
                changes[field.name] = nested
            continue
        given = getattr(args, _dest(_prefix, field.name), None)
        if given is not None:
            changes[field.name] = given
    return dataclasses.replace(base, **changes) if changes else base


def config_from_record(base: Any, record: dict[str, Any]) -> Any:
    """``base`` with the fields a ``dataclasses.asdict`` record holds (a run's ``config-*.json``),
    nested configs included and JSON lists back as tuples; a field the record lacks (it predates
    the field) keeps ``base``'s value, and a key ``base`` lacks is ignored."""
    changes = {}
    for field in dataclasses.fields(base):
        if field.name not in record:
            continue
        value, given = getattr(base, field.name), record[field.name]
        if dataclasses.is_dataclass(value) and isinstance(given, dict):
            changes[field.name] = config_from_record(value, given)
        else:
            changes[field.name] = _tuples(given)
    return dataclasses.replace(base, **changes)


def _tuples(value: Any) -> Any:
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def command_line(argv: Iterable[str], start: str | os.PathLike[str] | None = None) -> str:
    """``rtc <argv>`` as a shell line, every absolute path relative to ``start`` (default: the
    working directory), so a recorded command reads the same on every machine's checkout
    (``--levels-dir ../shared/kinetix_levels``, not one machine's ``/work/...``)."""
    words = [os.path.relpath(w, start) if os.path.isabs(w) else w for w in argv]
    return shlex.join(["rtc", *words])


def without_flags(argv: Iterable[str], config_cls: type) -> list[str]:
    """``argv`` less the flags ``add_config_flags`` makes for ``config_cls`` (and their values):
    a recorded command keeps what made the rows, not how the work was split (``--shard 0/2``,
    ``--merge``), since every split of a sweep writes the same rows."""
    hints = typing.get_type_hints(config_cls)
    flags: dict[str, bool] = {}  # flag -> takes a value
    for field in dataclasses.fields(config_cls):
        flag = _flag(field.name)
        is_bool = _strip_optional(hints[field.name]) is bool
        flags[flag] = not is_bool
        if is_bool:
            flags["--no-" + flag[2:]] = False
    words, kept = list(argv), []
    i = 0
    while i < len(words):
        flag, inline = words[i].split("=", 1)[0], "=" in words[i]
        if flag in flags:
            i += 2 if flags[flag] and not inline else 1
            continue
        kept.append(words[i])
        i += 1
    return kept
