"""The paper's data protocol: checkpoint eligibility, sampled actions, experts drawn per episode."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.kinetix import pipeline, ppo_experts
from rtc.kinetix.ppo import Snapshots, acting_params, actor_mean, init_params, sample_action
from rtc.kinetix.protocol import PAPER_ELIGIBLE_SOLVE_RATE, DataProtocol, choose_checkpoints, demonstrators

from .test_env import LEVELS_DIR

needs_levels = pytest.mark.skipif(not LEVELS_DIR.is_dir(), reason=f"level files not at {LEVELS_DIR}")
NAN = np.nan


def test_a_random_eligible_snapshot_per_seed_and_the_argmax_masked_where_none_is():
    # [snapshots, seeds]: seed 0 is eligible at snapshots 1 and 3, seed 1 never (best: snapshot 2),
    # seed 2 only at snapshot 0; NaN (no episode ended) reads as 0, so it is eligible only at a threshold of 0
    rates = np.array([[0.1, 0.2, 0.7], [0.7, 0.3, 0.1], [0.5, 0.6, NAN], [0.9, NAN, 0.2]])
    picks = []
    for seed in range(200):
        index, eligible = choose_checkpoints(rates, 0.65, np.random.default_rng(seed))
        assert eligible.tolist() == [True, False, True]
        assert index[1] == 2 and index[2] == 0
        picks.append(index[0])
    assert set(picks) == {1, 3}  # at random among the eligible, not the best (3) every time
    assert 0.35 < np.mean(np.array(picks) == 1) < 0.65
    assert choose_checkpoints(rates, 0.0, np.random.default_rng(0))[1].all()  # a threshold of 0 keeps every seed
    again = choose_checkpoints(rates, 0.65, np.random.default_rng(7))
    np.testing.assert_array_equal(again[0], choose_checkpoints(rates, 0.65, np.random.default_rng(7))[0])
    with pytest.raises(ValueError, match="snapshots >= 1"):
        choose_checkpoints(np.zeros((0, 3)), 0.65, np.random.default_rng(0))


def test_the_cpu_paper_data_preset_stops_ppo_once_two_seeds_can_demonstrate():
    """The preset's early stop and the protocol's choice agree: when PPO stops, ``stop_eligible``
    seeds have an eligible snapshot, and a straggler without one is masked out."""
    from rtc.kinetix.ppo import stops_early

    ppo = pipeline.PRESETS["cpu-paper-data"].ppo
    assert ppo.stop_eligible == 2 < ppo.seeds and ppo.stop_solve_rate == PAPER_ELIGIBLE_SOLVE_RATE
    rates = np.array([[0.3, 0.1, 0.5], [0.6, 0.2, 0.7], [0.5, 0.3, 0.9], [0.66, 0.4, 0.8]])  # [snapshots, seeds]
    stop = next(n for n in range(1, len(rates) + 1) if stops_early(np.zeros((0, 3)), rates[:n], ppo))
    assert stop == 4  # seed 2 from the second snapshot on, seed 0 only at the fourth
    _, eligible = choose_checkpoints(rates[:stop], PAPER_ELIGIBLE_SOLVE_RATE, np.random.default_rng(0))
    assert eligible.tolist() == [True, False, True]


def _snapshots(rates: np.ndarray) -> Snapshots:
    """Snapshots whose actor bias encodes (snapshot, seed) as 10 * snapshot + seed."""
    n, seeds = rates.shape
    one = acting_params(init_params(jax.random.key(0), 4, 2, 8), np.float32)
    params = jax.tree.map(lambda p: np.broadcast_to(p, (n, seeds, *p.shape)).copy(), one)
    params["actor"][-1]["b"][:] = (10 * np.arange(n)[:, None] + np.arange(seeds)[None])[..., None]
    return Snapshots(params, rates, 25 * np.arange(1, n + 1))


def test_demonstrators_are_the_chosen_snapshots_of_the_unmasked_seeds():
    rates = np.array([[0.9, 0.1, 0.8], [0.1, 0.2, 0.3]])
    params, record = demonstrators(_snapshots(rates), DataProtocol.paper())
    assert record["eligible"] == [True, False, True] and record["kept"] == [0, 2]
    assert record["chosen_update"] == [25, 50, 25] and record["chosen_solve_rate"] == [0.9, 0.2, 0.8]
    assert params["actor"][-1]["b"][:, 0].tolist() == [0.0, 2.0]  # snapshot 0 of seeds 0 and 2
    masked, record = demonstrators(_snapshots(np.full((2, 2), 0.1)), DataProtocol.paper())
    assert masked is None and record["kept"] == []
    with pytest.raises(ValueError, match="snapshots"):
        demonstrators(Snapshots.empty(2), DataProtocol.paper())


def test_bad_protocols_are_refused_by_field():
    with pytest.raises(ValueError, match="actions"):
        DataProtocol(actions="noisy")
    with pytest.raises(ValueError, match="checkpoints"):
        DataProtocol(checkpoints="last")
    with pytest.raises(ValueError, match="action_sample_std needs actions='sampled'"):
        DataProtocol(action_sample_std=0.3)
    with pytest.raises(ValueError, match="action_sample_std must be > 0"):
        DataProtocol(actions="sampled", action_sample_std=0.0)
    with pytest.raises(ValueError, match=r"eligible_solve_rate must be in \[0, 1\]"):
        DataProtocol(eligible_solve_rate=1.5)
    assert DataProtocol().tag() == "" and DataProtocol.paper().tag() != DataProtocol.paper(0.3).tag()


def test_clipping_is_a_protocol_of_its_own_and_older_protocols_keep_their_cache_keys():
    # the tags the paper's protocol had before clip_actions existed (its caches must stay found)
    assert (DataProtocol.paper().tag(), DataProtocol.paper(0.3).tag()) == ("0ba3cc17", "57b2a751")
    clipped = DataProtocol(clip_actions=True)
    assert not clipped.is_default and clipped.tag() not in ("", DataProtocol.paper().tag())


@needs_levels
def test_a_clipped_expert_records_only_what_the_engine_executes():
    from rtc.kinetix.env import KinetixTask

    bare = KinetixTask("mjc_swimmer", LEVELS_DIR)
    one = init_params(jax.random.key(0), bare.feature_dim, bare.action_dim, 16)
    one["actor"][-1]["b"] = one["actor"][-1]["b"] + jnp.array([8.0, -8.0, 0.0, 0.5, 3.0, -3.0])  # far outside
    stacked = jax.tree.map(lambda p: p[None], one)
    state, _ = bare.reset(jax.random.key(0))
    raw = KinetixTask("mjc_swimmer", LEVELS_DIR, expert_params=stacked).expert(jax.random.key(1), state)
    clipped = KinetixTask("mjc_swimmer", LEVELS_DIR, expert_params=stacked, expert_clip=True)
    action = clipped.expert(jax.random.key(1), state)
    low, high = (np.asarray(b) for b in bare.action_bounds)
    assert np.abs(np.asarray(raw)).max() > 2  # the unbounded mean
    np.testing.assert_array_equal(np.asarray(action), np.clip(np.asarray(raw), low, high))
    assert np.all(np.asarray(action) >= low) and np.all(np.asarray(action) <= high)


@pytest.mark.parametrize("std", [None, 0.3])
def test_sampled_actions_spread_as_the_experts_gaussian(std):
    params = init_params(jax.random.key(0), 4, 2, 8)
    params["log_std"] = jnp.log(jnp.array([0.2, 0.5]))
    features = jnp.array([0.3, -0.1, 0.2, 0.05])
    keys = jax.random.split(jax.random.key(1), 20_000)
    draws = jax.vmap(lambda k: sample_action(params, features, k, std))(keys)
    expected = np.array([0.2, 0.5]) if std is None else np.array([0.3, 0.3])
    # the sample std of 20k normal draws is within 2% of the true one (5 standard errors)
    np.testing.assert_allclose(np.std(np.asarray(draws), axis=0), expected, rtol=0.02)
    np.testing.assert_allclose(np.mean(np.asarray(draws), axis=0), actor_mean(params, features), atol=0.02)
    no_std = {k: v for k, v in params.items() if k != "log_std"}
    if std is None:
        with pytest.raises(ValueError, match="action_sample_std"):
            sample_action(no_std, features, keys[0])


def test_squashed_samples_stay_inside_the_bounds():
    params = init_params(jax.random.key(0), 4, 2, 8, bounds=((-1.0, 0.0), (1.0, 1.0)))
    params["log_std"] = jnp.full(2, 1.0)  # wide: an unsquashed draw would leave the bounds often
    draws = np.asarray(
        jax.vmap(lambda k: sample_action(params, jnp.zeros(4), k))(jax.random.split(jax.random.key(1), 5000))
    )
    assert draws[:, 0].min() >= -1.0 and draws[:, 0].max() <= 1.0 and draws[:, 1].min() >= 0.0
    assert draws[:, 0].std() > 0.5  # and they do spread


@pytest.mark.slow
@needs_levels
def test_a_kinetix_expert_samples_apart_from_the_execution_noise_and_is_drawn_per_episode():
    from rtc.kinetix.env import KinetixTask

    bare = KinetixTask("mjc_swimmer", LEVELS_DIR)
    one = init_params(jax.random.key(0), bare.feature_dim, bare.action_dim, 16)
    stacked = jax.tree.map(
        lambda *p: jnp.stack(p), *[{**one, "log_std": jnp.full(6, np.log(s))} for s in (0.1, 0.4, 0.9)]
    )
    task = KinetixTask("mjc_swimmer", LEVELS_DIR, expert_params=stacked, expert_actions="sampled")
    states, _ = jax.vmap(task.reset)(jax.random.split(jax.random.key(0), 600))
    counts = np.bincount(np.asarray(states.expert), minlength=3)
    assert counts.min() > 150, counts  # uniform over the three experts at every reset
    state = jax.tree.map(lambda x: x[0], states)
    keys = jax.random.split(jax.random.key(1), 4000)
    sampled = jax.vmap(lambda k: task.expert(k, state))(keys)
    mean = KinetixTask("mjc_swimmer", LEVELS_DIR, expert_params=stacked).expert(keys[0], state)  # mean actions
    z_sample = np.asarray(sampled - mean)
    z_exec = np.asarray(jax.vmap(lambda k: jax.random.normal(k, (6,)))(keys))  # the execution noise of the same key
    spread = {0: 0.1, 1: 0.4, 2: 0.9}[int(state.expert)]
    np.testing.assert_allclose(z_sample.std(axis=0), spread, rtol=0.06)
    assert abs(np.corrcoef(z_sample[:, 0], z_exec[:, 0])[0, 1]) < 0.1  # independent draws


@needs_levels
def test_experts_for_draws_the_demonstrators_from_the_ppo_snapshots(tmp_path, monkeypatch):
    # nothing here may train: a refusal that regressed would otherwise run the cpu preset's PPO for hours
    monkeypatch.setattr(ppo_experts, "train_experts", lambda *a, **kw: (_ for _ in ()).throw(AssertionError("PPO ran")))
    preset = dataclasses.replace(pipeline.PRESETS["smoke"], levels=("mjc_swimmer",), data=DataProtocol.paper())
    folder, fingerprint = pipeline.cache_folder("mjc_swimmer", preset, tmp_path)
    folder.mkdir(parents=True)
    rates = np.array([[0.9, 0.1], [0.7, 0.2]])
    pipeline.save_snapshots(folder / pipeline.SNAPSHOTS, _snapshots(rates))
    (folder / "experts.json").write_text(json.dumps({"survivors": [0, 1], "best_solve_rate": [0.9, 0.2]}))
    params, found, meta = pipeline.experts_for("mjc_swimmer", preset, LEVELS_DIR, tmp_path, log=lambda *_: None)
    assert meta["demonstrators"]["kept"] == [0] and params["actor"][-1]["b"].shape == (1, 2)
    assert params["actor"][-1]["b"][0, 0] in (0.0, 10.0)  # seed 0 at snapshot 0 or 1
    assert found.startswith(fingerprint + "-data") and found != fingerprint  # the protocol keys the data cache
    with pytest.raises(ValueError, match="--retrain-experts"):  # the shipped expert keeps no snapshots
        cpu = dataclasses.replace(pipeline.PRESETS["cpu"], data=DataProtocol.paper())
        pipeline.experts_for("mjc_swimmer", cpu, LEVELS_DIR, tmp_path, log=lambda *_: None)
