"""Config dataclasses as flags: every subcommand's options, presets overridden field by field."""

import dataclasses
from typing import Literal

import pytest

from rtc import cli
from rtc.bench.presets import PRESETS
from rtc.utils.flags import add_config_flags, command_line, config_from_args, without_flags


@dataclasses.dataclass(frozen=True)
class Inner:
    steps: int = 10
    rate: float = 0.5


@dataclasses.dataclass(frozen=True)
class Outer:
    name: str = "a"
    fast: bool = False
    delays: tuple[int, ...] = (0, 1)
    mode: Literal["x", "y"] = "x"
    folder: str | None = None
    inner: Inner = dataclasses.field(default_factory=Inner)


def _parse(argv, base=Outer()):
    import argparse

    parser = argparse.ArgumentParser()
    add_config_flags(parser, Outer)
    return config_from_args(base, parser.parse_args(argv))


def test_flags_replace_only_the_fields_given():
    base = Outer(name="preset", delays=(4,))
    assert _parse([], base) is base  # nothing given: the preset itself
    got = _parse(["--fast", "--delays", "1,2,3", "--mode", "y", "--inner-steps", "7", "--folder", "f"], base)
    assert got == Outer("preset", True, (1, 2, 3), "y", "f", Inner(7, 0.5))
    assert _parse(["--no-fast", "--delays", ""], Outer(fast=True)) == Outer(fast=False, delays=())


def test_bad_values_name_the_flag(capsys):
    with pytest.raises(SystemExit):
        _parse(["--mode", "z"])
    assert "--mode" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _parse(["--inner-steps", "many"])
    assert "--inner-steps" in capsys.readouterr().err


def test_every_subcommand_builds_its_config_from_flags():
    parser = cli.build_parser()
    args = parser.parse_args(["bench", "--rollouts", "64", "--methods", "naive,rtc_identity", "--train-steps", "9"])
    cfg = config_from_args(PRESETS["cpu"], args)
    assert (cfg.rollouts, cfg.methods, cfg.train.steps) == (64, ("naive", "rtc_identity"), 9)
    assert cfg.delays == PRESETS["cpu"].delays  # untouched fields keep the preset's value
    args = parser.parse_args(["realtime", "--latencies-ms", "0,50", "--remote", "--seed", "3"])
    from rtc.wallclock import WallClockConfig

    rt = config_from_args(WallClockConfig(), args)
    assert (rt.latencies_ms, rt.remote, rt.seed) == ((0.0, 50.0), True, 3)
    args = parser.parse_args(["kinetix", "train-expert", "--levels", "catapult", "--ppo-total-steps", "1000"])
    from rtc.kinetix.pipeline import PRESETS as KINETIX

    kp = config_from_args(KINETIX["cpu"], args)
    assert kp.levels == ("catapult",) and kp.ppo.total_steps == 1000
    args = parser.parse_args(["serve", "--policy", "checkpoint", "--port", "9"])
    assert (args.cfg__policy, args.cfg__port) == ("checkpoint", 9)


def test_a_config_field_without_a_command_line_form_is_refused():
    import argparse

    @dataclasses.dataclass(frozen=True)
    class Odd:
        table: dict = dataclasses.field(default_factory=dict)

    with pytest.raises(TypeError, match="no command-line form"):
        add_config_flags(argparse.ArgumentParser(), Odd)


def test_a_recorded_command_names_paths_relative_to_the_checkout(tmp_path):
    """A reproduce line must read the same on every machine: absolute paths become relative to
    ``start``, other words (flags, values, relative paths) stay as typed and quoted for a shell."""
    argv = ["kinetix", "run", "--levels-dir", str(tmp_path / "shared" / "levels"), "--out", "runs/x", "--tasks", ""]
    line = command_line(argv, start=tmp_path / "repo")
    assert line == "rtc kinetix run --levels-dir ../shared/levels --out runs/x --tasks ''"


def test_a_recorded_command_leaves_out_how_the_work_was_split():
    """A merge's rows are the whole run's, so its reproduce line is the whole run's command."""
    argv = [
        "kinetix",
        "run",
        "--shard",
        "0/2",
        "--out",
        "x",
        "--merge",
        "--no-policies-only",
        "--shard=1/2",
        "--seed",
        "3",
    ]
    assert without_flags(argv, cli.ShardOptions) == ["kinetix", "run", "--out", "x", "--seed", "3"]


def test_a_recorded_config_comes_back_as_the_config_that_ran(tmp_path):
    """``config_from_record`` inverts ``dataclasses.asdict`` through JSON (tuples, nested configs, None), a
    field the record lacks keeps the base's value, and ``recorded_config`` reads a sweep's record."""
    import dataclasses
    import json

    from rtc.bench.pipeline import config_path, recorded_config
    from rtc.bench.presets import CPU, SMOKE
    from rtc.utils.flags import config_from_record

    ran = dataclasses.replace(
        CPU,
        rollouts=17,
        methods=("naive", "a2c2"),
        delays=(1, 3),
        train=dataclasses.replace(CPU.train, steps=123),
        command="rtc bench --rollouts 17",
    )
    record = json.loads(json.dumps(dataclasses.asdict(ran)))
    assert config_from_record(SMOKE, record) == ran
    del record["rollouts"]
    assert config_from_record(SMOKE, record).rollouts == SMOKE.rollouts
    assert recorded_config(ran, tmp_path) == ran  # nothing recorded: the config given
    config_path(ran, tmp_path).write_text(json.dumps({"config": dataclasses.asdict(ran)}))
    assert recorded_config(CPU, tmp_path) == ran
