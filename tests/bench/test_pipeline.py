"""`rtc bench --preset smoke` end to end: checkpoints, CSV, figures, summary; a rerun resumes."""

import csv
import dataclasses
import json
from pathlib import Path

import pytest

from rtc import cli
from rtc.bench.presets import CPU, LONG_CHUNK_METHODS, PAPER, PRESETS, SMOKE
from rtc.testing import small_sweep

pytestmark = pytest.mark.heavy  # minutes of CPU: collected first, see tests/conftest.py


@pytest.mark.slow
def test_bench_smoke_end_to_end_and_resume(tmp_path, capsys):
    cli.main(["bench", "--preset", "smoke", "--out", str(tmp_path), "--no-progress"])
    out = capsys.readouterr().out
    rows = list(csv.DictReader((tmp_path / "results-smoke.csv").open()))
    assert len(rows) == len(SMOKE.cells("obstacle")) + len(SMOKE.cells("swingup"))
    assert {r["task"] for r in rows} == {"obstacle", "swingup"}
    assert {r["method"] for r in rows if r["task"] == "swingup"} == set(SMOKE.control_methods)
    for r in rows:
        assert 0.0 <= float(r["ci_low"]) <= float(r["solve_rate"]) <= float(r["ci_high"]) <= 1.0
        assert int(r["rollouts"]) == SMOKE.rollouts
    sync = [r for r in rows if r["method"] == "synchronous" and r["d"] == "2"]
    assert float(sync[0]["pauses_mean"]) > 0  # the world waited
    for name in ("fig5_solve_vs_delay", "fig5_solve_vs_horizon", "fig7_beta", "fig8_schedules", "throughput_vs_delay"):
        assert (tmp_path / f"{name}.png").stat().st_size > 5_000, name
    summary = (tmp_path / "summary-smoke.md").read_text()
    assert "| rtc |" in summary and "rtc bench --preset smoke" in summary
    assert "| obstacle | headline |" in summary and "| swingup | control |" in summary
    assert "(a) RTC >= naive at every d" in summary and "(control) RTC = naive" in summary
    assert "| method |" in out
    assert (
        "## Where this run's time went" in summary and "| obstacle | policy (data, training, budget check) |" in summary
    )
    stages = json.loads((tmp_path / "timings-smoke.json").read_text())["stages"]
    assert {s["task"] for s in stages} == {"obstacle", "swingup"} and all(s["seconds"] >= 0 for s in stages)

    cli.main(["bench", "--preset", "smoke", "--out", str(tmp_path), "--no-progress"])
    again = capsys.readouterr().out
    assert "reusing policy checkpoints" in again and "swept 0 new cells" in again
    assert len(list(csv.DictReader((tmp_path / "results-smoke.csv").open()))) == len(rows)


@pytest.mark.slow
def test_a_users_task_runs_through_the_same_pipeline(tmp_path, capsys):
    example = Path(__file__).resolve().parents[2] / "examples" / "fork_task.py"
    argv = ["bench", "--preset", "smoke", "--task", f"{example}:Fork", "--out", str(tmp_path), "--no-progress"]
    cli.main(argv)
    rows = list(csv.DictReader((tmp_path / "results-smoke.csv").open()))
    assert {r["task"] for r in rows} == {"fork"} and len(rows) == len(SMOKE.cells("fork"))
    assert all(len(r["outcomes"]) == 2 * SMOKE.rollouts // 8 for r in rows)
    experts = json.loads((tmp_path / "experts-smoke.json").read_text())
    assert set(experts) == {"fork"} and 0.0 <= experts["fork"]["open_loop"] <= 1.0
    summary = (tmp_path / "summary-smoke.md").read_text()
    assert "Headline tasks: fork." in summary and "| fork | headline |" in summary
    assert "(a) RTC >= naive" in summary
    assert (tmp_path / "fig5_solve_vs_delay.png").stat().st_size > 5_000


def test_presets_grids_are_valid():
    for cfg in PRESETS.values():
        for task in cfg.tasks:
            cells = cfg.cells(task)
            assert len(cells) == len(set(cells))
            assert all(max(1, c.d) <= c.s <= cfg.horizon - c.d for c in cells)
    # the paper preset sweeps every valid s for every d
    paper = {(c.method, c.d, c.s) for c in PAPER.cells("obstacle")}
    assert ("rtc", 4, 4) in paper and ("naive", 0, 8) in paper and ("bid_weak", 2, 6) in paper
    # control tasks run their own short method list, over every delay
    control = CPU.cells("swingup")
    assert {c.method for c in control} == set(CPU.control_methods) and {c.d for c in control} == set(CPU.delays)
    # the default job covers every claim: the mask ablations, Diffuser inpainting and the beta sweep
    cpu = {(c.method, c.beta) for c in CPU.cells("obstacle")}
    assert {("linear", 5.0), ("inpaint", 5.0), ("hard", 5.0), ("bid", 5.0), ("rtc", 20.0)} <= cpu
    # the long-chunk presets: every method at s = max(d, 1) and s = H - d, d up to H / 2
    for cfg in (PRESETS["long16"], PRESETS["long30"]):
        h, cells = cfg.horizon, {(c.method, c.d, c.s) for c in cfg.cells("catch")}
        assert cfg.model.horizon == h and max(cfg.delays) == h // 2
        assert {(m, d, s) for m in LONG_CHUNK_METHODS for d in cfg.delays for s in (max(1, d), h - d)} == cells


def test_the_default_job_is_the_headline_a_subset_of_the_cpu_presets_cells_on_its_policies():
    """`rtc bench` (make run) runs the headline preset: the paper's methods and baselines at
    d = 0..4 on the headline tasks, every cell one of the cpu preset's (the committed pages), on
    the same policies (the same data, model and recipe), so its rows are the cpu preset's rows."""
    from rtc.bench.presets import DEFAULT_PRESET, HEADLINE

    assert DEFAULT_PRESET == HEADLINE.name == cli.BenchCommand().preset
    assert HEADLINE.tasks == CPU.tasks and not HEADLINE.control_tasks
    for task in HEADLINE.tasks:
        cells = set(HEADLINE.cells(task))
        assert cells <= set(CPU.cells(task)) and len(cells) < len(CPU.cells(task)) / 2
        assert {(c.method, c.d) for c in cells} == {(m, d) for m in CPU.methods for d in CPU.delays}
    keep = ("model", "train", "budget", "transitions", "rollouts", "seed", "horizon", "num_flow_steps", "bid_samples")
    assert all(getattr(HEADLINE, f) == getattr(CPU, f) for f in keep)


def test_the_sweeps_horizon_and_the_policys_are_one():
    with pytest.raises(ValueError, match=r"horizon must equal model\.horizon .* got 16 and 8"):
        dataclasses.replace(CPU, horizon=16)


def test_long_horizon_methods_also_run_at_s_equal_h_minus_d():
    cfg = dataclasses.replace(
        CPU,
        methods=("naive",),
        horizon_sweep_methods=(),
        schedule_methods=(),
        betas=(5.0,),
        long_horizon_methods=("rtc",),
    )
    cells = {(c.method, c.d, c.s) for c in cfg.cells("obstacle")}
    h = cfg.horizon
    assert {("rtc", d, h - d) for d in cfg.delays} | {("rtc", d, max(1, d)) for d in cfg.delays} <= cells
    assert {c for c in cells if c[0] == "naive"} == {("naive", d, max(1, d)) for d in cfg.delays}


@pytest.mark.slow
def test_two_shards_merged_equal_the_whole_run_cell_for_cell(tmp_path):
    """The smoke sweep (naive and rtc at d = 0, 2) whole, then as 2 shards into another folder
    (the cached policies copied over), merged: the same rows but the wall time; a shard missing or
    a disagreeing cell is refused; shards started after a whole run stopped midway finish it."""
    import shutil

    from rtc.bench.pipeline import merge_shards, run_bench
    from rtc.utils.workunits import MergeError, Shard

    cfg = small_sweep()
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    rows_whole = list(csv.DictReader(run_bench(cfg, whole, progress=False, log=lambda *_: None).open()))
    shutil.copytree(whole / "checkpoints", parts / "checkpoints")
    run_bench(cfg, parts, progress=False, log=lambda *_: None, shard=Shard(0, 2))
    with pytest.raises(MergeError, match="in no file"):
        merge_shards(cfg, parts, log=lambda *_: None)
    run_bench(cfg, parts, progress=False, log=lambda *_: None, shard=Shard(1, 2))
    rows_merged = list(csv.DictReader(merge_shards(cfg, parts, log=lambda *_: None).open()))
    drop = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    assert drop(rows_merged) == drop(rows_whole) and len(rows_whole) == len(cfg.cells("obstacle"))
    shard_csv = next(parts.glob("results-smoke.shard-0-of-2.csv"))
    lines = shard_csv.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[1].split(",")
    cells[header.index("successes")] = "999"
    shard_csv.write_text("\n".join([lines[0], ",".join(cells), *lines[2:]]) + "\n")
    with pytest.raises(MergeError, match="differs between"):
        merge_shards(cfg, parts, log=lambda *_: None)

    # a whole run stopped after its first cell, then split into shards in the same folder: the
    # shards skip that cell and the merge is the whole run again
    midway = tmp_path / "midway"
    shutil.copytree(whole / "checkpoints", midway / "checkpoints")
    lines = (whole / "results-smoke.csv").read_text().splitlines()
    (midway / "results-smoke.csv").write_text("\n".join(lines[:2]) + "\n")
    for index in (0, 1):
        run_bench(cfg, midway, progress=False, log=lambda *_: None, shard=Shard(index, 2))
    in_shards = [r for p in midway.glob("results-smoke.shard-*.csv") for r in csv.DictReader(p.open())]
    assert len(in_shards) == len(rows_whole) - 1
    rows_midway = list(csv.DictReader(merge_shards(cfg, midway, log=lambda *_: None).open()))
    assert drop(rows_midway) == drop(rows_whole)


def test_demonstrations_are_collected_once_and_shared_by_every_training_budget(tmp_path):
    """The second call reads the cached file (the same arrays, no collection); a config that only
    trains differently reads the same file, one that collects differently does not."""
    import numpy as np

    from rtc.bench import pipeline
    from rtc.tasks import get_task

    task = get_task("obstacle")
    cfg = dataclasses.replace(SMOKE, transitions=300)
    said = []
    first = pipeline.demonstrations(cfg, task, tmp_path, said.append)
    again = pipeline.demonstrations(cfg, task, tmp_path, said.append)
    longer = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=cfg.train.steps * 4))
    pipeline.demonstrations(longer, task, tmp_path, said.append)
    assert "collecting" in said[0] and all("reusing 300 expert transitions" in line for line in said[2:])
    for name in ("obs", "chunks", "episode"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    assert (first.expert_success, first.episodes) == (again.expert_success, again.episodes)
    pipeline.demonstrations(dataclasses.replace(cfg, seed=1), task, tmp_path, said.append)
    assert "collecting" in said[-2] and len(list((tmp_path / "demonstrations").glob("obstacle-*.npz"))) == 2


@pytest.mark.slow
def test_a_head_selected_in_closed_loop_is_the_one_its_rule_picks_from_held_out_rollouts(tmp_path):
    """--correction-selection closed_loop: the zero head and the candidate epochs are rolled out
    as a2c2 at every delay of the sweep on held-out episodes, and the kept head is the rule's."""
    from rtc.bench import pipeline
    from rtc.tasks import get_task
    from rtc.training.correction import pick_closed_loop

    task = get_task("obstacle")
    correction = dataclasses.replace(SMOKE.correction, selection="closed_loop", selection_rollouts=16)
    cfg = dataclasses.replace(SMOKE, correction=correction)
    said = []
    strong, _ = pipeline.policy_for(cfg, task, tmp_path, False, said.append)
    pipeline.correction_for(cfg, task, tmp_path, strong, False, said.append)
    (meta_path,) = tmp_path.glob("checkpoints/obstacle-*/correction-*.json")
    meta = json.loads(meta_path.read_text())
    scores = {int(e): {int(d): v for d, v in by_d.items()} for e, by_d in meta["scores"].items()}
    assert 0 in scores and len(scores) >= 2 and all(set(s) == set(cfg.delays) for s in scores.values())
    assert all(0.0 <= v <= 1.0 for s in scores.values() for v in s.values())
    epochs = list(scores)
    assert meta["best_epoch"] == epochs[pick_closed_loop([scores[e] for e in epochs], correction.selection_margin)]
    assert any("head at epoch 0: a2c2 closed loop d=0" in line for line in said)


def test_a_policy_in_a_relative_action_space_trains_on_its_chunks_in_that_space(tmp_path, monkeypatch):
    """--action-space relative: the policy learns each demonstration chunk relative to its own
    observation's action_state entries, normalised; its checkpoint is keyed apart from the robot
    units' one; methods that only run in robot units are refused by name."""
    import numpy as np

    from rtc.action_space import ActionSpace
    from rtc.bench import pipeline
    from rtc.tasks import get_task

    task = get_task("obstacle")
    cfg = dataclasses.replace(SMOKE, transitions=400, methods=("naive", "rtc"), action_space="relative")
    seen = []

    def fake_train(data, *args, **kwargs):
        seen.append(data)
        raise RuntimeError("stop here")

    monkeypatch.setattr(pipeline, "train", fake_train)
    with pytest.raises(RuntimeError, match="stop here"):
        pipeline.policy_for(cfg, task, tmp_path, False, lambda *_: None)
    data = pipeline.demonstrations(cfg, task, tmp_path, lambda *_: None)
    space, state_of = pipeline.action_space_for(cfg, task, tmp_path, lambda *_: None)
    assert space == ActionSpace.fit(data.chunks, data.obs, task.action_state) and space.state_index == (2, 3)
    np.testing.assert_allclose(seen[0].chunks, space.to_model(data.chunks, state_of(data.obs)), rtol=1e-5, atol=1e-6)
    robot = dataclasses.replace(cfg, action_space="robot")
    assert pipeline._fingerprint(cfg, task, cfg.train) != pipeline._fingerprint(robot, task, robot.train)
    before = dataclasses.replace(SMOKE, transitions=400)  # a config from before the action_space field
    assert pipeline._fingerprint(robot, task, robot.train) == pipeline._fingerprint(before, task, before.train)
    with pytest.raises(ValueError, match=r"methods \['a2c2', 'vlash'\] run only in the robot's action space"):
        dataclasses.replace(cfg, methods=("naive", "a2c2", "vlash"))
    with pytest.raises(ValueError, match="task 'swingup' has no action_state"):
        pipeline.action_space_for(cfg, get_task("swingup"), tmp_path)


@pytest.mark.slow
def test_rtc_bench_runs_a_relative_action_space_with_each_anchoring(tmp_path):
    """The whole pipeline in a relative space: the same policy, the sweep converting the prefix at
    the new state, the old one, or not at all (--anchor); naive has no prefix, so it is the same
    under every anchoring and RTC is not."""
    base = ["bench", "--preset", "smoke", "--tasks", "obstacle", "--methods", "naive,rtc", "--betas", "5"]
    base += ["--horizon-sweep-methods", "", "--schedule-methods", "", "--action-space", "relative", "--no-progress"]
    rows = {}
    for anchor in ("new", "none"):
        out = tmp_path / anchor
        cli.main([*base, "--anchor", anchor, "--out", str(out)])
        rows[anchor] = {(r["method"], r["d"]): r for r in csv.DictReader((out / "results-smoke.csv").open())}
    assert len({p.name for p in (tmp_path / "new" / "checkpoints").iterdir()}) == 1
    assert {p.name for p in (tmp_path / "new" / "checkpoints").iterdir()} == {
        p.name for p in (tmp_path / "none" / "checkpoints").iterdir()
    }
    assert rows["new"][("naive", "2")]["outcomes"] == rows["none"][("naive", "2")]["outcomes"]
    assert rows["new"][("rtc", "2")]["jump_mean"] != rows["none"][("rtc", "2")]["jump_mean"]


@pytest.mark.slow
def test_jobs_train_the_tasks_policies_in_processes_and_the_sweep_reads_them(tmp_path, capfd):
    """--jobs 2: the policy stage runs as two `--policies-only --shard I/2` processes (one task
    each), the sweep here loads every checkpoint, and the summary's stage table says so."""
    cli.main(["bench", "--preset", "smoke", "--jobs", "2", "--out", str(tmp_path), "--no-progress"])
    out = capfd.readouterr().out
    assert "training the policies in 2 processes" in out
    assert out.count("policies ready for") == 2  # one line per process
    assert "[obstacle] reusing policy checkpoints" in out and "[swingup] reusing policy checkpoints" in out
    rows = list(csv.DictReader((tmp_path / "results-smoke.csv").open()))
    assert len(rows) == len(SMOKE.cells("obstacle")) + len(SMOKE.cells("swingup"))
    summary = (tmp_path / "summary-smoke.md").read_text()
    assert "| all tasks | policies in 2 processes |" in summary and "--jobs" not in summary
    with pytest.raises(SystemExit, match="--jobs must be >= 1"):
        cli.main(["bench", "--preset", "smoke", "--jobs", "0", "--out", str(tmp_path)])


def test_a2c2_base_chunks_resume_from_the_file_saved_after_each_draw(tmp_path):
    """The pipeline saves the matching's state beside the policy's checkpoint after every draw and
    resumes from it (the same chunks, and a line saying so); a file for other data is recomputed."""
    import jax
    import numpy as np

    from rtc.bench import pipeline
    from rtc.tasks import get_task
    from rtc.training import Dataset

    def sample(obs, key):
        return jax.random.normal(key, (obs.shape[0], 4, 2))

    data = Dataset(np.zeros((40, 3), np.float32), np.ones((40, 4, 2), np.float32), 1.0)
    task, said = get_task("obstacle"), []
    whole = pipeline._matched_base_chunks(sample, data, SMOKE, task, tmp_path, said.append, False)
    (saved,) = tmp_path.glob("base-chunks-n*.npz")
    assert not said
    again = pipeline._matched_base_chunks(sample, data, SMOKE, task, tmp_path, said.append, False)
    np.testing.assert_array_equal(again, whole)
    assert len(said) == 1 and f"from draw {SMOKE.correction.base_samples}" in said[0]
    other = Dataset(np.zeros((30, 3), np.float32), np.ones((30, 4, 2), np.float32), 1.0)
    assert pipeline._matched_base_chunks(sample, other, SMOKE, task, tmp_path, said.append, False).shape == (30, 4, 2)
    assert len(said) == 1  # not resumed from the other data's file
    with np.load(saved) as replaced:
        assert replaced["chunks"].shape == (30, 4, 2)
