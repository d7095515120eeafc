"""Shipped PPO experts: what acting needs survives save/load, and a different level file is refused."""

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

from rtc.cli import main
from rtc.kinetix import pipeline, ppo_experts, shipped
from rtc.kinetix.ppo import RunningStats, acting_params, actor_mean, config_record, init_params

from .test_env import LEVELS_DIR

SMOKE = pipeline.PRESETS["smoke"]
needs_levels = pytest.mark.skipif(not LEVELS_DIR.is_dir(), reason=f"level files not at {LEVELS_DIR}")


def _trained_like(feature_dim: int = 12, action_dim: int = 3, seeds: int = 2, bounds=None) -> dict:
    """Stacked PPO params whose observation statistics are far from the identity."""
    one = init_params(jax.random.key(0), feature_dim, action_dim, 16, bounds)
    stacked = jax.tree.map(lambda p: jnp.stack([p] * seeds), one)
    x = jax.random.normal(jax.random.key(1), (64, feature_dim)) * 3.0 + 5.0
    stats = RunningStats(**jax.tree.map(lambda p: p[0], stacked["obs_norm"])).update(x)
    return {**stacked, "obs_norm": jax.tree.map(lambda p: jnp.stack([p] * seeds), stats._asdict())}


def test_normalisation_statistics_round_trip_through_save_and_load(tmp_path):
    level_file = tmp_path / "level.json"
    level_file.write_text('{"a world": 1}')
    params = _trained_like()
    shipped.save_expert("catapult", acting_params(params), {"note": "x"}, level_file, tmp_path / "experts")
    loaded, meta = shipped.load_expert("catapult", level_file, tmp_path / "experts")
    for key in ("mean", "var", "count"):  # float32 in, float32 out: exact
        np.testing.assert_array_equal(loaded["obs_norm"][key], np.asarray(params["obs_norm"][key]))
    assert not np.allclose(loaded["obs_norm"]["mean"], 0.0)
    assert set(loaded) == {"actor", "obs_norm", "log_std"} and loaded["actor"][0]["w"].dtype == np.float32
    np.testing.assert_array_equal(loaded["log_std"], np.asarray(params["log_std"]))  # sampled demonstrations read it
    x = jax.random.normal(jax.random.key(2), (5, 12)) * 3.0 + 5.0
    seed0 = jax.tree.map(lambda p: p[0], params)
    seed0_loaded = jax.tree.map(lambda p: p[0], loaded)
    np.testing.assert_allclose(actor_mean(seed0_loaded, x), actor_mean(seed0, x), atol=2e-3)  # float16 weights
    assert meta["note"] == "x" and meta["level_sha256"] == shipped.file_sha256(level_file)


def test_a_squashed_expert_keeps_its_bounds_through_save_and_load(tmp_path):
    level_file = tmp_path / "level.json"
    level_file.write_text('{"a world": 1}')
    bounds = ((-1.0, -1.0, 0.0), (1.0, 1.0, 1.0))
    params = _trained_like(bounds=bounds)
    shipped.save_expert("catapult", acting_params(params), {}, level_file, tmp_path)
    loaded, _ = shipped.load_expert("catapult", level_file, tmp_path)
    assert set(loaded) == {"actor", "obs_norm", "squash", "log_std"}
    np.testing.assert_array_equal(loaded["squash"]["low"][0], bounds[0])
    x = jax.random.normal(jax.random.key(2), (5, 12)) * 3.0 + 5.0
    seed0, seed0_loaded = (jax.tree.map(lambda p: p[0], t) for t in (params, loaded))
    np.testing.assert_allclose(actor_mean(seed0_loaded, x), actor_mean(seed0, x), atol=2e-3)


def test_a_shipped_expert_is_refused_against_a_modified_level_file(tmp_path):
    level_file = tmp_path / "level.json"
    level_file.write_text('{"a world": 1}')
    shipped.save_expert("catapult", acting_params(_trained_like()), {}, level_file, tmp_path)
    level_file.write_text('{"a world": 2}')
    with pytest.raises(ValueError, match=r"sha256.*--retrain-experts"):
        shipped.load_expert("catapult", level_file, tmp_path)


def test_a_damaged_or_oversized_expert_is_refused(tmp_path, monkeypatch):
    level_file = tmp_path / "level.json"
    level_file.write_text("{}")
    for seeds, name in ((1, "catapult.msgpack"), (2, "catapult.seed-1.msgpack")):
        shipped.save_expert("catapult", acting_params(_trained_like(seeds=seeds)), {}, level_file, tmp_path)
        path = tmp_path / name
        path.write_bytes(path.read_bytes()[:-1] + b"\x00")
        with pytest.raises(ValueError, match=f"{name} does not match"):
            shipped.load_expert("catapult", level_file, tmp_path)
    monkeypatch.setattr(shipped, "MAX_BYTES", 1000)
    with pytest.raises(ValueError, match="over the 1,000"):
        shipped.save_expert("catapult", acting_params(_trained_like()), {}, level_file, tmp_path)


def test_several_seeds_ship_one_file_each_and_load_back_stacked(tmp_path, monkeypatch):
    level_file = tmp_path / "level.json"
    level_file.write_text("{}")
    params = acting_params(_trained_like(seeds=3))
    one = len(serialization.to_bytes(jax.tree.map(lambda p: p[:1], params)))
    monkeypatch.setattr(shipped, "MAX_BYTES", one + 100)  # three seeds in one file would be refused
    shipped.save_expert("catapult", params, {}, level_file, tmp_path)
    files = sorted(p.name for p in tmp_path.glob("catapult*.msgpack"))
    assert files == [f"catapult.seed-{k}.msgpack" for k in range(3)]
    loaded, meta = shipped.load_expert("catapult", level_file, tmp_path)
    assert len(meta["params_sha256"]) == 3
    for got, want in zip(jax.tree.leaves(loaded), jax.tree.leaves(shipped.as_float32(params)), strict=True):
        np.testing.assert_array_equal(got, want)
    shipped.save_expert("catapult", acting_params(_trained_like(seeds=1)), {}, level_file, tmp_path)  # reshipped
    assert sorted(p.name for p in tmp_path.glob("catapult*.msgpack")) == ["catapult.msgpack"]  # no stale seeds


def test_an_expert_serves_only_the_protocol_that_chose_its_parameters():
    from rtc.kinetix.protocol import DataProtocol

    paper, default = DataProtocol.paper(), DataProtocol()
    chosen = shipped.protocol_record(paper)
    assert chosen == {"checkpoints": "eligible", "eligible_solve_rate": 0.65, "protocol_seed": 0}
    assert shipped.serves({}, default) and not shipped.serves({}, paper)  # older experts: each seed's best
    assert shipped.serves(chosen, paper) and not shipped.serves(chosen, default)
    assert shipped.serves(chosen, DataProtocol.paper(action_sample_std=0.3))  # how actions are drawn: the data's
    assert not shipped.serves(chosen, dataclasses.replace(paper, seed=1))  # another draw of the snapshots


class FakeTask:
    """Stands in for ``KinetixTask`` where only its sizes are read (no simulator compiles)."""

    feature_dim, action_dim = 12, 3

    def __init__(self, level, levels_dir, expert_params=None, fingerprint=""):
        self.level, self.expert_params = level, expert_params


def _ship_fake(level: str, levels_dir, folder, ppo=SMOKE.ppo, extra=None, data=None, seeds=2) -> None:
    meta = {
        "ppo": config_record(ppo),
        "survivors": list(range(seeds)),
        "env_steps": 4096,
        "mean_action_solve_rate": {"float16": 0.7},
        **(extra or {}),
    }
    params = acting_params(_trained_like(seeds=seeds))
    shipped.save_expert(level, params, meta, levels_dir / f"{level}.json", folder, data)


@needs_levels
def test_a_shipped_expert_replaces_ppo_for_its_config_only(tmp_path, monkeypatch):
    def no_ppo(*args, **kwargs):
        raise AssertionError("PPO ran")

    monkeypatch.setattr(ppo_experts, "train_experts", no_ppo)
    logs = []
    _ship_fake("cartpole_thrust", LEVELS_DIR, tmp_path / "experts")
    params, fingerprint, _ = pipeline.experts_for(
        "cartpole_thrust", SMOKE, LEVELS_DIR, tmp_path, log=logs.append, shipped_dir=tmp_path / "experts"
    )
    assert fingerprint.startswith("shipped-") and "using the shipped expert" in logs[0]
    assert params["actor"][0]["w"].shape[0] == 2  # both seeds
    import rtc.kinetix.env

    monkeypatch.setattr(rtc.kinetix.env, "KinetixTask", FakeTask)
    other = dataclasses.replace(SMOKE, ppo=dataclasses.replace(SMOKE.ppo, total_steps=512))
    squashed = dataclasses.replace(SMOKE, ppo=dataclasses.replace(SMOKE.ppo, squash=True))  # a later switch, on
    # --retrain-experts, or another PPO config
    for preset, retrain in ((SMOKE, True), (other, False), (squashed, False)):
        with pytest.raises(AssertionError, match="PPO ran"):
            pipeline.experts_for(
                "cartpole_thrust", preset, LEVELS_DIR, tmp_path, retrain=retrain, shipped_dir=tmp_path / "experts"
            )


@needs_levels
def test_a_paper_protocol_expert_is_shipped_with_its_choice_and_serves_that_protocol_only(tmp_path, monkeypatch):
    from rtc.kinetix.protocol import DataProtocol

    monkeypatch.setattr(ppo_experts, "train_experts", lambda *a, **kw: (_ for _ in ()).throw(AssertionError("PPO ran")))
    paper = dataclasses.replace(SMOKE, data=DataProtocol.paper())
    choice = {"kept": [0, 1], "chosen_update": [25, 50], "eligible": [True, True]}
    extra = shipped.protocol_record(paper.data) | {"demonstrators": choice}
    folder = tmp_path / "experts"
    _ship_fake("cartpole_thrust", LEVELS_DIR, folder, extra=extra, data=paper.data, seeds=3)
    _ship_fake("cartpole_thrust", LEVELS_DIR, folder, seeds=1)  # the default protocol's, beside it
    assert sorted(p.name for p in folder.iterdir()) == [
        "cartpole_thrust.eligible.json",
        *(f"cartpole_thrust.eligible.seed-{k}.msgpack" for k in range(3)),
        "cartpole_thrust.json",
        "cartpole_thrust.msgpack",
    ]
    params, fingerprint, meta = pipeline.experts_for(
        "cartpole_thrust", paper, LEVELS_DIR, tmp_path, log=lambda *_: None, shipped_dir=folder
    )
    assert fingerprint.startswith("shipped-") and meta["demonstrators"] == choice
    assert params["actor"][0]["w"].shape[0] == 3  # each seed's chosen snapshot, one file each
    params, _, meta = pipeline.experts_for(
        "cartpole_thrust", SMOKE, LEVELS_DIR, tmp_path, log=print, shipped_dir=folder
    )
    assert params["actor"][0]["w"].shape[0] == 1 and "demonstrators" not in meta  # each its own
    # a file under the default's name that holds another protocol's choice is refused, not used
    shipped.save_expert(
        "cartpole_thrust",
        acting_params(_trained_like()),
        {"ppo": config_record(SMOKE.ppo), **extra},
        LEVELS_DIR / "cartpole_thrust.json",
        folder,
    )
    with pytest.raises(ValueError, match="another data protocol"):  # the default wants each seed's best
        pipeline.experts_for("cartpole_thrust", SMOKE, LEVELS_DIR, tmp_path, shipped_dir=folder)


@needs_levels
def test_an_expert_shipped_under_one_protocol_is_refused_for_the_other_not_trained_over(tmp_path, monkeypatch):
    from rtc.kinetix.protocol import DataProtocol

    monkeypatch.setattr(ppo_experts, "train_experts", lambda *a, **kw: (_ for _ in ()).throw(AssertionError("PPO ran")))
    paper = dataclasses.replace(SMOKE, data=DataProtocol.paper())
    extra = shipped.protocol_record(paper.data) | {"demonstrators": {"kept": [0, 1]}}
    for have, want, named in ((SMOKE, paper, "best"), (paper, SMOKE, "eligible")):  # each protocol's own file
        folder = tmp_path / named
        _ship_fake("cartpole_thrust", LEVELS_DIR, folder, data=have.data, extra=extra if have is paper else None)
        assert shipped.shipped_for("cartpole_thrust", want.ppo, folder, want.data) is None
        assert shipped.serving_another_protocol("cartpole_thrust", want.ppo, folder, want.data) is not None
        with pytest.raises(ValueError, match=f"another data protocol.*checkpoints': '{named}'.*--retrain-experts"):
            pipeline.experts_for("cartpole_thrust", want, LEVELS_DIR, tmp_path, log=lambda *_: None, shipped_dir=folder)
    other = dataclasses.replace(SMOKE.ppo, total_steps=512)  # another PPO config: nothing to refuse, PPO trains
    assert shipped.serving_another_protocol("cartpole_thrust", other, tmp_path / "best", paper.data) is None


@needs_levels
def test_run_refuses_a_shipped_expert_on_an_edited_level(tmp_path):
    levels = tmp_path / "levels"
    shutil.copytree(LEVELS_DIR, levels)
    _ship_fake("cartpole_thrust", levels, tmp_path / "experts")
    edited = levels / "cartpole_thrust.json"
    edited.chmod(0o644)
    edited.write_text(edited.read_text() + " ")
    with pytest.raises(ValueError, match="sha256"):
        pipeline.experts_for("cartpole_thrust", SMOKE, levels, tmp_path, shipped_dir=tmp_path / "experts")


@needs_levels
def test_ship_refuses_when_float16_changes_the_solve_rate_or_the_expert_is_weak(tmp_path, monkeypatch):
    import rtc.kinetix.env
    import rtc.tasks.base

    monkeypatch.setattr(rtc.kinetix.env, "KinetixTask", FakeTask)
    folder, _ = pipeline.cache_folder("cartpole_thrust", SMOKE, tmp_path)
    folder.mkdir(parents=True)
    meta = {k: 0 for k in ("best_solve_rate", "updates", "env_steps", "stopped_early", "seconds", "versions")}
    (folder / "experts.json").write_text(json.dumps({**meta, "ppo": config_record(SMOKE.ppo), "survivors": [0]}))
    one = init_params(jax.random.key(0), FakeTask.feature_dim, FakeTask.action_dim, SMOKE.ppo.width)
    (folder / "experts.msgpack").write_bytes(serialization.to_bytes(jax.tree.map(lambda p: p[None], one)))

    rates = iter([0.5, 0.5, 0.5, 0.4, 0.45, 0.45])  # float32 then float16, three times
    monkeypatch.setattr(rtc.tasks.base, "expert_solve_rate", lambda *a: next(rates))
    path = pipeline.ship("cartpole_thrust", SMOKE, LEVELS_DIR, tmp_path, episodes=4, log=print, folder=tmp_path / "x")
    written = json.loads(path.with_suffix(".json").read_text())
    assert written["mean_action_solve_rate"] == {"float32": 0.5, "float16": 0.5} and path.stat().st_size < 2_000_000
    with pytest.raises(ValueError, match="float16 changes"):
        pipeline.ship("cartpole_thrust", SMOKE, LEVELS_DIR, tmp_path, episodes=4, folder=tmp_path / "y")
    with pytest.raises(ValueError, match=r"solves 0.450 of episodes, under the 0.5"):
        pipeline.ship("cartpole_thrust", SMOKE, LEVELS_DIR, tmp_path, episodes=4, folder=tmp_path / "w")
    with pytest.raises(FileNotFoundError, match="train-expert"):
        pipeline.ship("catapult", SMOKE, LEVELS_DIR, tmp_path, folder=tmp_path / "z")


@needs_levels
def test_the_cli_says_why_it_refuses_to_ship_in_one_line(tmp_path):
    """Nothing trained: the message names the command to run, no traceback."""
    args = ["kinetix", "ship-expert", "--preset", "smoke", "--levels", "catapult", "--out", str(tmp_path)]
    with pytest.raises(SystemExit, match=r"ship-expert: no trained experts .* run `rtc kinetix train-expert`"):
        main([*args, "--levels-dir", str(LEVELS_DIR)])


@pytest.mark.skipif(not shipped.SHIPPED_DIR.is_dir(), reason="no experts shipped yet")
@needs_levels
def test_the_shipped_experts_match_the_papers_level_files():
    for meta_path in sorted(shipped.SHIPPED_DIR.glob("*.json")):
        level = meta_path.stem.split(".")[0]
        # run --preset cpu uses an expert named for its level; cpu-paper-data the one named <level>.eligible
        preset = pipeline.PRESETS["cpu" if meta_path.stem == level else "cpu-paper-data"]
        assert meta_path.stem == shipped.stem(level, preset.data)
        params, meta = shipped.load_expert(level, LEVELS_DIR / f"{level}.json", data=preset.data)
        assert meta["mean_action_solve_rate"]["float16"] >= 0.5
        assert meta["ppo"] == config_record(preset.ppo) and shipped.serves(meta, preset.data)
        n, _, width = params["actor"][0]["w"].shape  # [seeds, features, width]
        acting = meta["demonstrators"]["kept"] if "demonstrators" in meta else meta["survivors"]
        assert n == len(acting) and width == meta["ppo"]["width"]


def test_the_cpu_presets_default_levels_are_the_shipped_ones():
    """``rtc kinetix run --preset cpu`` with no --levels must not start hours of PPO on a fresh clone."""
    cpu = pipeline.PRESETS["cpu"]
    for level in cpu.levels:
        assert shipped.shipped_for(level, cpu.ppo) is not None, f"{level}: no shipped expert"
