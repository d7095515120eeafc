"""``rtc kinetix STAGE``: the paper's Kinetix levels, PPO experts -> data -> flow policy -> sweep,
one subcommand per stage, each with the options it reads and no others."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from rtc.cli.options import (
    HELP,
    OutDir,
    RunOptions,
    ShardOptions,
    command_line_of,
    merging,
    preset_named,
    shard_of,
)
from rtc.utils.flags import add_config_flags, config_from_args


@dataclasses.dataclass(frozen=True)
class KinetixCommand:
    preset: str = "cpu"


@dataclasses.dataclass(frozen=True)
class LevelsDir:
    levels_dir: str | None = None


@dataclasses.dataclass(frozen=True)
class RetrainOption:
    retrain_experts: bool = False


@dataclasses.dataclass(frozen=True)
class SurveyOptions:
    outcomes: int = 0


@dataclasses.dataclass(frozen=True)
class ExpertShard:
    """PPO's work units on a cluster: one per level (``expert_units``); each writes its own cache folder."""

    shard: str = ""


_EXPERT_SHARD_HELP = {
    "shard": "I/N (0 <= I < N): train only the levels of the I-th of N deterministic parts (one unit per level, "
    "its own folder in --out, so nothing to merge): --shard $SLURM_ARRAY_TASK_ID/$N"
}


@dataclasses.dataclass(frozen=True)
class KinetixStage:
    """One ``rtc kinetix`` stage and the options it takes (and no others)."""

    help: str
    options: tuple[type, ...]  # small option dataclasses beside the preset's fields
    skip: tuple[str, ...] = ()  # the preset's fields this stage does not read


_PRESET_SKIP = ("name", "bench.name", "bench.tasks", "bench.control_tasks", "bench.command")
_PPO_ONLY = (*_PRESET_SKIP, "bench", "data")  # stages that read only the levels and PPO's config
# what only the sweep reads: a stage that trains or loads the policy but sweeps nothing skips them
_SWEEP_ONLY = tuple(
    f"bench.{name}"
    for name in (
        "control_methods",
        "methods",
        "delays",
        "full_horizon_grid",
        "horizon_sweep_methods",
        "horizon_sweep_delay",
        "long_horizon_methods",
        "betas",
        "schedule_methods",
        "bid_samples",
        "rollouts",
        "measure_experts",
        "correction",
        "anchor",
    )
)


def kinetix_stages() -> dict[str, KinetixStage]:
    """``rtc kinetix``'s stages (a function: a stage's options may live in a module that imports JAX)."""
    from rtc.kinetix.modes import ModesConfig

    return {
        "run": KinetixStage(
            "every stage, cached and resumable (a shipped expert replaces PPO)",
            (LevelsDir, RetrainOption, ShardOptions, RunOptions),
        ),
        "train-expert": KinetixStage("PPO only", (LevelsDir, ExpertShard, RunOptions), _PPO_ONLY),
        "ship-expert": KinetixStage(
            "copy the experts PPO trained in --out into the package (float16, with the level's sha256)",
            (LevelsDir, OutDir),
            _PPO_ONLY,
        ),
        "survey": KinetixStage(
            "where PPO stands on all 12 levels in --out (learning curves of unfinished runs too)",
            (LevelsDir, SurveyOptions, RunOptions),
            _PPO_ONLY,
        ),
        "report": KinetixStage(
            "the summary and figures of --levels from the results CSV in --out alone (merged or committed rows), "
            "described by the config the sweep recorded there (config-<bench name>.json; the preset's without one)",
            (OutDir,),
            (*_PRESET_SKIP, "ppo", "data", "bench"),
        ),
        "modes": KinetixStage(
            "how many ways of acting the demonstrators and the flow policy have, at the states the demonstrators "
            "visit (rtc.kinetix.modes), into modes-<bench name>.json in --out (the policy is trained or loaded as by run)",
            (LevelsDir, ModesConfig, RunOptions),
            (*_PRESET_SKIP, *_SWEEP_ONLY),
        ),
    }


def add_parser(sub: Any) -> None:
    from rtc.kinetix.presets import PRESETS, KinetixPreset

    kin = sub.add_parser(
        "kinetix",
        help="the paper's Kinetix levels: PPO experts -> data -> flow policy -> sweep",
        description="One subcommand per stage, each with its own options; any field of the preset that the stage "
        "reads is a flag (--levels, --ppo-*, --bench-*, --data-*); presets: "
        f"{', '.join(sorted(PRESETS))} (docs/guides/kinetix.md; measured costs in docs/notes/).",
    )
    stages = kin.add_subparsers(dest="stage", required=True, metavar="STAGE")
    for name, stage in kinetix_stages().items():
        p = stages.add_parser(name, help=stage.help, description=stage.help)
        add_config_flags(p, KinetixCommand, help_of=HELP)
        add_config_flags(p, KinetixPreset, shown=PRESETS["cpu"], shown_as="cpu preset", skip=stage.skip)
        for options in stage.options:
            add_config_flags(p, options, help_of=_EXPERT_SHARD_HELP if options is ExpertShard else HELP)
        p.set_defaults(func=run)


def _levels_folder(path: str | None) -> Path:
    """The Kinetix level folder, or a one-line refusal saying where the files come from."""
    from rtc.kinetix import levels_dir

    try:
        return levels_dir(path)
    except FileNotFoundError as exc:
        raise SystemExit(f"rtc kinetix: {exc}") from exc


def run(args: argparse.Namespace) -> None:
    from rtc.kinetix import pipeline
    from rtc.kinetix.levels import check_levels
    from rtc.kinetix.presets import PRESETS

    cmd, opts = config_from_args(KinetixCommand(), args), config_from_args(RunOptions(), args)
    levels_dir = config_from_args(LevelsDir(), args).levels_dir
    base = preset_named(PRESETS, cmd.preset)
    preset = config_from_args(base, args)
    if preset != base:
        line = command_line_of(args, {"report": "run"})  # a report's rows came from the sweep with its flags
        preset = dataclasses.replace(preset, bench=dataclasses.replace(preset.bench, command=line))
    try:
        check_levels(preset.levels, param="--levels")
    except ValueError as exc:
        raise SystemExit(f"rtc kinetix: {exc}") from exc
    out = Path(opts.out)
    if args.stage == "survey":
        _survey(preset, out, levels_dir, config_from_args(SurveyOptions(), args), opts)
    elif args.stage == "report":
        try:
            pipeline.report(preset, out)
        except ValueError as exc:
            raise SystemExit(f"rtc kinetix report: {exc}") from exc
    elif args.stage == "modes":
        _modes(args, preset, out, _levels_folder(levels_dir), opts)
    elif args.stage == "train-expert":
        _train_experts(args, preset, out, _levels_folder(levels_dir), opts)
    elif args.stage == "ship-expert":
        _ship_experts(preset, out, _levels_folder(levels_dir))
    else:
        _run(preset, out, _levels_folder(levels_dir), config_from_args(ShardOptions(), args), args, opts)


def _survey(preset: Any, out: Path, levels_dir: str | None, survey: SurveyOptions, opts: RunOptions) -> None:
    from rtc.kinetix.survey import add_outcomes, format_survey, survey_rows

    if survey.outcomes < 0:
        raise SystemExit(f"--outcomes must be >= 0 (episodes per level; 0 = skip), got {survey.outcomes}")
    rows = survey_rows(preset, out)
    if survey.outcomes:
        add_outcomes(rows, preset, out, _levels_folder(levels_dir), survey.outcomes, progress=opts.progress)
    print(format_survey(rows))


def _modes(args: argparse.Namespace, preset: Any, out: Path, folder: Path, opts: RunOptions) -> None:
    from rtc.kinetix import pipeline
    from rtc.kinetix.modes import ModesConfig

    try:
        modes_cfg = config_from_args(ModesConfig(), args)
        for level in preset.levels:
            pipeline.measure_modes(level, preset, folder, out, modes_cfg, opts.progress)
    except ValueError as exc:
        raise SystemExit(f"rtc kinetix modes: {exc}") from exc


def _train_experts(args: argparse.Namespace, preset: Any, out: Path, folder: Path, opts: RunOptions) -> None:
    from rtc.kinetix import ppo_experts

    levels = ppo_experts.expert_units(preset.levels, shard_of(config_from_args(ExpertShard(), args).shard))
    if not levels:
        print("this shard owns none of the levels: nothing to train")
    for level in levels:
        ppo_experts.experts_for(level, preset, folder, out, opts.progress, devices=opts.devices, retrain=True)


def _ship_experts(preset: Any, out: Path, folder: Path) -> None:
    from rtc.kinetix import ppo_experts

    for level in preset.levels:
        try:
            ppo_experts.ship(level, preset, folder, out)
        except (ValueError, FileNotFoundError) as exc:  # a refusal (nothing trained, too weak): one line
            raise SystemExit(f"rtc kinetix ship-expert: {exc}") from exc


def _run(preset: Any, out: Path, folder: Path, units: ShardOptions, args: argparse.Namespace, opts: RunOptions) -> None:
    from rtc.kinetix import pipeline

    if merging(units):
        from rtc.bench.pipeline import merge_shards
        from rtc.kinetix.levels import task_name

        names = tuple(task_name(level) for level in preset.levels)
        merge_shards(dataclasses.replace(preset.bench, tasks=names, control_tasks=()), out)
        return
    made = pipeline.run(
        preset,
        folder,
        out,
        preset.levels,
        opts.progress,
        devices=opts.devices,
        retrain=config_from_args(RetrainOption(), args).retrain_experts,
        shard=shard_of(units.shard),
        policies_only=units.policies_only,
    )
    if made is None:
        raise SystemExit("no level reached an expert at this preset: nothing to sweep")
