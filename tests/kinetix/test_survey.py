"""``rtc kinetix survey`` reads finished, unfinished and shipped PPO runs from the cache."""

import dataclasses
import json

import numpy as np
from flax import serialization

from rtc.kinetix import pipeline
from rtc.kinetix.survey import format_survey, survey_rows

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
    _, fingerprint = pipeline.cache_folder("car_launch", SMOKE, tmp_path)
    ships = tmp_path / "experts"
    ships.mkdir()
    known = {
        "trained_as": fingerprint,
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
