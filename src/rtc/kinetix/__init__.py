"""The paper's 12 dynamic Kinetix levels behind the benchmark's ``Task`` interface.

Needs the ``kinetix`` extra (``kinetix-env==3.0.2``); imported lazily so that the rest of ``rtc``
does not. The level files are read from a user-given folder (``rtc.kinetix.levels``)."""

from rtc.kinetix.levels import ENV_VAR, LEVELS, level_path, levels_dir

__all__ = ["ENV_VAR", "LEVELS", "KinetixTask", "level_path", "levels_dir", "make_env", "paper_step"]


def __getattr__(name: str):  # the env module imports kinetix (heavy): only on first use
    if name in ("KinetixTask", "make_env", "paper_step"):
        from rtc.kinetix import env

        return getattr(env, name)
    raise AttributeError(name)
