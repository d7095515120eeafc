"""``rtc kinetix survey`` reads finished, unfinished and shipped PPO runs from the cache."""

import dataclasses
import json

import jax
import numpy as np
import pytest
from flax import serialization

from rtc.kinetix import pipeline
from rtc.kinetix.outcomes import EpisodeOutcomes
from rtc.kinetix.ppo import config_record
from rtc.kinetix.survey import format_survey, policy_to_probe, survey_rows

from .test_env import LEVELS_DIR

SMOKE = pipeline.PRESETS["smoke"]


def test_survey_of_finished_unfinished_and_shipped_runs(tmp_path):
    done, _ = pipeline.cache_folder("catapult", SMOKE, tmp_path)
    done.mkdir(parents=True)
    meta = {"history": [[0.1, 0.2], [0.5, -1]], "best_solve_rate": [0.5, 0.2], "updates": 2, "stopped_early": True}
    (done / "experts.json").write_text(json.dumps(meta))
    running, _ = pipeline.cache_folder("trampoline", SMOKE, tmp_path)
    running.mkdir(parents=True)
    history = np.array([[0.0, np.nan], [0.25, 0.1], [0.125, 0.0]])
    raw = {"update": 3, "history": history, "returns": np.zeros((3, 2))}
    (running / "ppo-checkpoint.msgpack").write_bytes(serialization.msgpack_serialize(raw))
    ships = tmp_path / "experts"
    ships.mkdir()
    known = {
        "ppo": config_record(SMOKE.ppo),
        "mean_action_solve_rate": {"float16": 0.75},
        "updates": 9,
        "best_solve_rate": [0.9],
    }
    (ships / "car_launch.json").write_text(json.dumps(known))

    rows = {r["level"]: r for r in survey_rows(SMOKE, tmp_path, ships)}
    per_update = SMOKE.ppo.num_envs * SMOKE.ppo.rollout_steps
    assert rows["catapult"]["state"] == "stopped early"
    assert rows["catapult"]["best"] == 0.5 and rows["catapult"]["last"] == 0.5
    assert rows["trampoline"]["state"] == "in progress" and rows["trampoline"]["best"] == 0.25
    assert rows["trampoline"]["env_steps"] == 3 * per_update and (running / "learning_curve.png").exists()
    assert rows["car_launch"]["state"] == "shipped" and rows["car_launch"]["mean_action"] == 0.75
    assert rows["mjc_walker"]["state"] == "not tried"
    other = dataclasses.replace(SMOKE, ppo=dataclasses.replace(SMOKE.ppo, total_steps=999))
    assert {r["state"] for r in survey_rows(other, tmp_path, ships)} == {"not tried"}  # another config's cache
    table = format_survey(list(rows.values()))
    assert "| trampoline | in progress | 3 |" in table and "| car_launch | shipped | 9 |" in table


def test_the_table_says_how_episodes_end_when_outcomes_were_run():
    rows = [
        {"level": "catapult", "state": "in progress", "updates": 3, "env_steps": 12, "best": 0.0, "last": 0.0},
        {"level": "trampoline", "state": "not tried", "updates": 0, "env_steps": 0, "best": None, "last": None},
    ]
    assert "random actions" not in format_survey(rows)
    rows[0] |= {"random": EpisodeOutcomes(0.0, 0.75, 0.25, 4.0, 3.0), "policy_of": "latest"}
    rows[0]["policy"] = EpisodeOutcomes(0.5, 0.25, 0.25, 4.0, 1.0)
    rows[1]["random"] = EpisodeOutcomes(0.0, 0.0, 1.0, 2.0, 2.0)
    lines = format_survey(rows).splitlines()
    assert lines[0].count("|") == lines[1].count("|") == lines[2].count("|") == lines[3].count("|")
    assert lines[2].endswith("| 0.00 / 0.75 / 0.25, +25% | 0.50 / 0.25 / 0.25, +75% (latest) |")
    assert lines[3].endswith("| 0.00 / 0.00 / 1.00, +0% | - |")


@pytest.mark.slow
@pytest.mark.skipif(not LEVELS_DIR.is_dir(), reason=f"level files not at {LEVELS_DIR}")
def test_the_probed_policy_is_the_best_survivor_else_the_latest_seed_that_does_best(tmp_path):
    from rtc.kinetix.env import KinetixTask
    from rtc.kinetix.ppo import init_params

    task = KinetixTask("catapult", LEVELS_DIR)
    folder, _ = pipeline.cache_folder("catapult", SMOKE, tmp_path)
    folder.mkdir(parents=True)
    assert policy_to_probe("catapult", SMOKE, tmp_path, task, LEVELS_DIR, tmp_path) is None
    seeds = [init_params(jax.random.key(i), task.feature_dim, task.action_dim, SMOKE.ppo.width) for i in range(2)]
    stacked = jax.tree.map(lambda *p: np.stack(p), *seeds)
    history = np.array([[0.1, 0.0], [0.2, 0.4]])  # seed 1 does best at the end
    raw = {"update": 2, "history": history, "returns": np.zeros((2, 2)), "params": stacked}
    (folder / pipeline.FINAL).write_bytes(serialization.msgpack_serialize(serialization.to_state_dict(raw)))
    which, actor = policy_to_probe("catapult", SMOKE, tmp_path, task, LEVELS_DIR, tmp_path)
    assert which == "latest"
    np.testing.assert_array_equal(actor["actor"][0]["w"], seeds[1]["actor"][0]["w"])
    (folder / "experts.json").write_text(json.dumps({"survivors": [0]}))
    (folder / "experts.msgpack").write_bytes(serialization.to_bytes(jax.tree.map(lambda p: p[:1], stacked)))
    which, actor = policy_to_probe("catapult", SMOKE, tmp_path, task, LEVELS_DIR, tmp_path)
    assert which == "best"
    np.testing.assert_array_equal(actor["actor"][0]["w"], seeds[0]["actor"][0]["w"])
