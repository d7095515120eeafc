"""Work units for a cluster: a deterministic partition, and a merge that refuses what disagrees."""

import pytest

from rtc.bench.presets import CPU
from rtc.bench.sweep import Cell
from rtc.utils.workunits import MergeError, Shard, merge_rows, select


def test_shards_partition_the_cells_exactly_once_whatever_their_order():
    cells = [c for t in ("obstacle", "catch", "swingup") for c in CPU.cells(t)]
    parts = [select(cells, Shard(i, 4), Cell.key) for i in range(4)]
    assert sorted(c.key() for p in parts for c in p) == sorted(c.key() for c in cells)  # every cell, none twice
    assert all(len(p) > len(cells) / 8 for p in parts)  # and roughly balanced
    assert select(list(reversed(cells)), Shard(2, 4), Cell.key) == list(reversed(parts[2]))  # order-free
    assert select(cells, None, Cell.key) == cells


def test_shard_text_is_checked():
    assert Shard.parse("3/8") == Shard(3, 8) and Shard.parse(" 0 / 1 ").suffix == "shard-0-of-1"
    for bad in ("8/8", "-1/4", "1", "a/b", "0/0"):
        with pytest.raises(ValueError, match="I/N"):
            Shard.parse(bad)


def _row(k: str, rate: str, seconds: str = "1.0") -> dict:
    return {"k": k, "solve_rate": rate, "seconds": seconds}


def test_merge_refuses_disagreement_and_names_what_is_missing():
    key = lambda r: (r["k"],)  # noqa: E731
    parts = {"a.csv": [_row("x", "0.5"), _row("y", "0.1")], "b.csv": [_row("y", "0.1", seconds="9.0"), _row("z", "1")]}
    merged = merge_rows(parts, key, [("z",), ("x",), ("y",)])
    assert [r["k"] for r in merged] == ["z", "x", "y"]  # the expected order; a rerun of y on another machine is fine
    with pytest.raises(MergeError, match=r"unit y differs between a\.csv and c\.csv in \['solve_rate'\]"):
        merge_rows({**parts, "c.csv": [_row("y", "0.2")]}, key)
    with pytest.raises(MergeError, match=r"1 of 4 units are in no file, e\.g\. w"):
        merge_rows(parts, key, [("x",), ("y",), ("z",), ("w",)])


def test_the_cli_hands_the_shard_to_the_sweep_and_refuses_bad_combinations(monkeypatch, tmp_path):
    from rtc import cli
    from rtc.cli import kinetix_command
    from rtc.kinetix import pipeline

    seen = {}
    monkeypatch.setattr(pipeline, "run", lambda *a, **kw: seen.update(kw) or tmp_path)
    monkeypatch.setattr(kinetix_command, "_levels_folder", lambda _dir: tmp_path)  # no level is read: run is replaced
    cli.main(
        ["kinetix", "run", "--preset", "smoke", "--levels-dir", str(tmp_path), "--shard", "1/3", "--out", str(tmp_path)]
    )
    assert seen["shard"] == Shard(1, 3)
    for argv in (
        ["bench", "--shard", "3/3"],
        ["bench", "--shard", "0/2", "--merge"],
        ["bench", "--executor", "ray", "--merge"],
    ):
        with pytest.raises(SystemExit, match=r"shard|merge"):
            cli.main([*argv, "--out", str(tmp_path)])
    with pytest.raises(FileNotFoundError, match="run the shards first"):
        cli.main(["bench", "--preset", "smoke", "--merge", "--out", str(tmp_path)])


def test_ppo_units_are_levels_and_train_expert_runs_only_its_shard(monkeypatch, tmp_path):
    from rtc import cli
    from rtc.cli import kinetix_command
    from rtc.kinetix import LEVELS, ppo_experts
    from rtc.kinetix.presets import PRESETS

    levels = PRESETS["cpu"].levels  # what train-expert trains without --levels
    parts = [ppo_experts.expert_units(levels, Shard(i, 3)) for i in range(3)]
    assert sorted(level for p in parts for level in p) == sorted(levels)  # every level once, none twice
    assert ppo_experts.expert_units(LEVELS, None) == LEVELS
    trained = []
    monkeypatch.setattr(ppo_experts, "experts_for", lambda level, *a, **kw: trained.append(level))
    monkeypatch.setattr(kinetix_command, "_levels_folder", lambda _dir: tmp_path)
    for i in range(3):
        argv = ["kinetix", "train-expert", "--levels-dir", str(tmp_path), "--shard", f"{i}/3", "--out", str(tmp_path)]
        before = len(trained)
        cli.main(argv)
        assert tuple(trained[before:]) == parts[i]
    assert sorted(trained) == sorted(levels)  # the three shards trained every level exactly once
    with pytest.raises(SystemExit, match="shard"):
        cli.main(["kinetix", "train-expert", "--levels-dir", str(tmp_path), "--shard", "3/3"])


def test_the_policy_stage_is_one_unit_per_task_with_every_model_its_cells_need(monkeypatch, tmp_path):
    from rtc import cli
    from rtc.bench import pipeline
    from rtc.bench.presets import SMOKE

    made = {}
    monkeypatch.setattr(pipeline, "policies_for", lambda cfg, task, out, methods, *a: made.update({task.name: methods}))
    owned = [pipeline.train_policies(SMOKE, tmp_path, False, lambda *_: None, shard=Shard(i, 2)) for i in range(2)]
    assert sorted(owned[0] + owned[1]) == sorted((*SMOKE.tasks, *SMOKE.control_tasks))  # each task once
    assert made["obstacle"] == {c.method for c in SMOKE.cells("obstacle")}  # training-time and A2C2 included
    assert {"training_time", "rtc_a2c2"} <= made["obstacle"]
    seen = {}
    monkeypatch.setattr(pipeline, "train_policies", lambda cfg, out, **kw: seen.update(kw))
    cli.main(["bench", "--preset", "smoke", "--policies-only", "--shard", "1/2", "--out", str(tmp_path)])
    assert seen["shard"] == Shard(1, 2)
    with pytest.raises(SystemExit, match="policies-only"):
        cli.main(["bench", "--preset", "smoke", "--policies-only", "--merge", "--out", str(tmp_path)])
