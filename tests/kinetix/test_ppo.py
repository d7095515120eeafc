"""PPO-RPO on a toy task with a known optimum (no Kinetix needed): it must learn it."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

from rtc.kinetix.ppo import (
    Carry,
    ExpertResult,
    PPOConfig,
    RunningStats,
    actor_mean,
    config_record,
    held_above,
    init_params,
    make_update,
    squash,
    stops_early,
    survivors,
    train_experts,
)
from rtc.testing import Reach

pytestmark = pytest.mark.heavy  # minutes of CPU: collected first, see tests/conftest.py


@pytest.mark.slow
@pytest.mark.parametrize("squashed", [False, True])
def test_ppo_learns_a_goal_conditioned_action(squashed):
    task = Reach()
    cfg = PPOConfig(
        seeds=2,
        num_envs=16,
        rollout_steps=32,
        total_steps=16 * 32 * 60,
        minibatches=4,
        width=32,
        eval_window=3,
        squash=squashed,
    )
    result = train_experts(task, cfg, progress=False)
    assert result.history.shape == (60, 2)
    goals = jnp.array([[0.3, -0.2], [-0.4, 0.1]])
    for seed in range(2):
        params = jax.tree.map(lambda p, seed=seed: p[seed], result.best_params)
        err = float(jnp.abs(jax.vmap(lambda g, params=params: actor_mean(params, g))(goals) - goals).max())
        # squashed, the mean action overshoots the goal by design: the optimal pre-squash mean of
        # E[(tanh(m + noise) - goal)^2] lies beyond atanh(goal) (an untrained actor's error: ~0.4)
        assert err < (0.25 if squashed else 0.15), (seed, err)
    assert float(result.best_params["log_std"].mean()) < -0.5  # it grew surer than at init
    assert np.nanmean(result.history[-5:]) > np.nanmean(result.history[:5])  # it learned


def test_survivors_keep_the_seeds_over_threshold():
    params = {"w": jnp.arange(3.0)}
    kept, idx = survivors(ExpertResult(params, np.array([0.2, 0.7, 0.9]), np.zeros((1, 3)), np.zeros((1, 3))), 0.5)
    assert idx.tolist() == [1, 2] and kept["w"].tolist() == [1.0, 2.0]


def test_bad_minibatch_split_is_refused():
    with pytest.raises(ValueError, match="minibatches"):
        PPOConfig(num_envs=3, rollout_steps=5, minibatches=4)


@pytest.mark.slow
def test_a_killed_run_resumes_to_the_uninterrupted_result(tmp_path):
    task = Reach()
    cfg = PPOConfig(seeds=2, num_envs=8, rollout_steps=16, total_steps=8 * 16 * 12, minibatches=2, width=16)
    whole = train_experts(task, cfg, progress=False, snapshot_every=3)
    ckpt = tmp_path / "ppo.msgpack"
    part = train_experts(task, cfg, progress=False, checkpoint=ckpt, checkpoint_every=2, until=5, snapshot_every=3)
    assert part.history.shape == (5, 2) and ckpt.exists()
    assert part.snapshots.update.tolist() == [3]  # a time-sliced run (until) has not ended: no last snapshot
    first = float(serialization.msgpack_restore(ckpt.read_bytes())["seconds"])
    resumed = train_experts(task, cfg, progress=False, checkpoint=ckpt, checkpoint_every=2, snapshot_every=3)
    np.testing.assert_array_equal(resumed.history, whole.history)
    # its time counts both segments, from update 0
    assert 0 < part.seconds == pytest.approx(first, abs=0.5) and resumed.seconds > first
    assert resumed.seconds_from_update == 0 and whole.seconds > 0
    np.testing.assert_array_equal(resumed.best_solve_rate, whole.best_solve_rate)
    for a, b in zip(jax.tree.leaves(resumed.best_params), jax.tree.leaves(whole.best_params), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
    # the snapshots (every 3 updates: 3, 6, 9, 12) survive the interruption too
    assert resumed.snapshots.update.tolist() == whole.snapshots.update.tolist() == [3, 6, 9, 12]
    assert train_experts(task, cfg, progress=False, snapshot_every=5).snapshots.update.tolist() == [5, 10, 12]
    np.testing.assert_array_equal(resumed.snapshots.solve_rate, whole.snapshots.solve_rate)
    np.testing.assert_array_equal(whole.snapshots.solve_rate, whole.history[[2, 5, 8, 11]])
    assert whole.snapshots.params["actor"][0]["w"].shape == (4, 2, Reach.feature_dim, 16)  # [snapshots, seeds, ...]
    assert whole.snapshots.params["actor"][0]["w"].dtype == np.float16 and "critic" not in whole.snapshots.params
    for a, b in zip(jax.tree.leaves(resumed.snapshots.params), jax.tree.leaves(whole.snapshots.params), strict=True):
        np.testing.assert_allclose(np.asarray(a, np.float32), np.asarray(b, np.float32), rtol=0, atol=1e-3)
    # ... and it did read the checkpoint (a fresh run would give the same numbers): a planted best
    # solve rate no real update can beat survives the resumed run.
    raw = serialization.msgpack_restore(ckpt.read_bytes())
    raw["best_rate"] = np.full(2, 2.0)
    del raw["seconds"], raw["seconds_from_update"]  # as checkpoints written before the time was kept
    ckpt.write_bytes(serialization.msgpack_serialize(raw))
    planted = train_experts(task, cfg, progress=False, checkpoint=ckpt)
    assert planted.best_solve_rate.tolist() == [2.0, 2.0]
    assert planted.seconds_from_update == 12  # its time counts from the resume on, and says so


def test_bad_checkpoint_arguments_are_refused(tmp_path):
    cfg = PPOConfig(num_envs=8, rollout_steps=16, total_steps=8 * 16 * 4, minibatches=2, width=16)
    with pytest.raises(ValueError, match="until"):
        train_experts(Reach(), cfg, progress=False, until=5)
    with pytest.raises(ValueError, match="checkpoint_every"):
        train_experts(Reach(), cfg, progress=False, checkpoint=tmp_path / "c", checkpoint_every=0)


def test_running_stats_of_two_batches_are_the_stats_of_both():
    rng = np.random.default_rng(0)
    a, b = rng.normal(3.0, 2.0, (50, 4)), rng.normal(-1.0, 0.5, (70, 4))
    stats = RunningStats(jnp.zeros(4), jnp.zeros(4), jnp.float32(0.0)).update(jnp.asarray(a)).update(jnp.asarray(b))
    both = np.concatenate([a, b])
    np.testing.assert_allclose(stats.mean, both.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats.var, both.var(0), rtol=1e-4)
    assert float(stats.count) == 120


@pytest.mark.slow
def test_the_actor_reads_its_own_normalisation():
    """A consumer passes raw features; the statistics inside the parameters do the rest."""
    params = init_params(jax.random.key(0), 3, 2, 8)
    x = jnp.array([0.3, -1.0, 2.0])
    shifted = {**params, "obs_norm": {"mean": jnp.full(3, 100.0), "var": jnp.full(3, 4.0), "count": jnp.float32(1)}}
    np.testing.assert_allclose(actor_mean(shifted, 100.0 + 2.0 * x), actor_mean(params, x), atol=1e-5)
    far = actor_mean(params, jnp.array([1e6, 0.0, 0.0]))  # clipped to 10, not 1e6
    np.testing.assert_allclose(far, actor_mean(params, jnp.array([10.0, 0.0, 0.0])), atol=1e-6)


def test_a_squashed_actor_stays_in_its_bounds():
    bounds = ((-1.0, 0.0), (1.0, 1.0))
    params = init_params(jax.random.key(0), 3, 2, 8, bounds)
    big = {**params, "actor": jax.tree.map(lambda p: 1e3 * p, params["actor"])}  # pre-squash outputs in the 100s
    x = jax.random.normal(jax.random.key(1), (256, 3)) * 5.0
    a = np.asarray(actor_mean(big, x))
    assert (a[:, 0] >= -1).all() and (a[:, 0] <= 1).all() and (a[:, 1] >= 0).all() and (a[:, 1] <= 1).all()
    assert a[:, 0].min() < -0.99 and a[:, 0].max() > 0.99  # it reaches both ends, not a shrunk range
    zero = {**params, "actor": jax.tree.map(jnp.zeros_like, params["actor"])}
    np.testing.assert_allclose(actor_mean(zero, x[:1]), [[0.0, 0.5]], atol=1e-6)  # the middle of each range
    plain = init_params(jax.random.key(0), 3, 2, 8)
    assert "squash" not in plain  # an unsquashed actor's output is its action
    y = 3.0 * x[:, :2]
    np.testing.assert_array_equal(squash(plain, y), y)


def test_squash_bounds_are_checked():
    with pytest.raises(ValueError, match="low < high"):
        init_params(jax.random.key(0), 3, 2, 8, ((1.0, 0.0), (-1.0, 1.0)))
    with pytest.raises(ValueError, match="2 values"):
        init_params(jax.random.key(0), 3, 2, 8, ((0.0,), (1.0,)))

    class Unbounded:
        name, feature_dim, action_dim = "unbounded", 2, 2

    cfg = PPOConfig(num_envs=8, rollout_steps=8, minibatches=2, width=16, squash=True)
    with pytest.raises(ValueError, match="action_bounds"):
        train_experts(Unbounded(), cfg, progress=False)  # type: ignore[arg-type]


@pytest.mark.slow
def test_a_squashed_update_never_trains_the_bounds():
    task = Reach()
    cfg = PPOConfig(num_envs=8, rollout_steps=8, total_steps=8 * 8 * 2, minibatches=2, width=16, squash=True)
    update, tx = make_update(task, cfg)
    params = init_params(jax.random.key(1), task.feature_dim, task.action_dim, cfg.width, task.action_bounds)
    env, _ = jax.vmap(task.reset)(jax.random.split(jax.random.key(2), cfg.num_envs))
    carry = Carry(env, jnp.zeros(8), RunningStats.init(()), jnp.zeros(8))
    new, *_ = jax.jit(update)(params, tx.init(params), carry, jax.random.key(3))
    np.testing.assert_array_equal(new["squash"]["low"], params["squash"]["low"])
    np.testing.assert_array_equal(new["squash"]["high"], params["squash"]["high"])
    assert not np.allclose(new["actor"][0]["w"], params["actor"][0]["w"])  # the actor did train


def test_the_config_record_leaves_later_switches_out_at_their_old_value():
    """So the experts cached and shipped before a switch existed keep their fingerprints."""
    import dataclasses

    record = config_record(PPOConfig())
    later = {"squash", "shaping", "stop_eligible"}
    assert not later & set(record)
    assert record == {k: v for k, v in dataclasses.asdict(PPOConfig()).items() if k not in later}
    assert config_record(PPOConfig(squash=True))["squash"] is True
    assert config_record(PPOConfig(shaping="distance_penalty"))["shaping"] == "distance_penalty"
    assert config_record(PPOConfig(seeds=3, stop_eligible=2))["stop_eligible"] == 2


def test_a_shaping_the_task_does_not_offer_is_refused():
    """Reach has one reward; asking PPO for another must fail loudly, not train on the default."""
    from rtc.kinetix.ppo import shaped

    task = Reach()
    assert shaped(task, None) is task
    with pytest.raises(ValueError, match=r"shaping='distance_penalty'.*one reward of its own"):
        make_update(task, PPOConfig(num_envs=4, rollout_steps=8, minibatches=2, shaping="distance_penalty"))


@pytest.mark.slow
def test_an_update_tracks_the_features_and_leaves_them_untrained():
    task = Reach()
    # 8 steps: exactly one Reach episode, so the rollout's features are the first goals
    cfg = PPOConfig(
        num_envs=8, rollout_steps=8, total_steps=8 * 8 * 2, minibatches=2, width=16, obs_norm=True, reward_scaling=True
    )
    update, tx = make_update(task, cfg)

    params = init_params(jax.random.key(1), task.feature_dim, task.action_dim, cfg.width)
    env, _ = jax.vmap(task.reset)(jax.random.split(jax.random.key(2), cfg.num_envs))
    carry = Carry(env, jnp.zeros(8), RunningStats.init(()), jnp.zeros(8))
    new, _, carry, _ = jax.jit(update)(params, tx.init(params), carry, jax.random.key(3))
    goals = np.asarray(env.goal)  # Reach's features are the goal
    np.testing.assert_allclose(new["obs_norm"]["mean"], goals.mean(0), atol=1e-4)
    np.testing.assert_allclose(new["obs_norm"]["var"], goals.var(0), rtol=1e-3)
    assert float(new["obs_norm"]["count"]) == pytest.approx(8 * 8, abs=1e-3)
    assert float(carry.reward_stats.count) == pytest.approx(8 * 8, abs=1e-3)
    off = PPOConfig(**{**cfg.__dict__, "obs_norm": False})
    update_off, _ = make_update(task, off)
    same, *_ = jax.jit(update_off)(params, tx.init(params), carry, jax.random.key(3))
    np.testing.assert_array_equal(same["obs_norm"]["mean"], params["obs_norm"]["mean"])


def test_held_above_needs_every_update_of_the_window():
    h = np.array([[0.95, 0.5], [0.92, 0.95], [np.nan, 0.96], [0.91, 0.97]])
    assert held_above(h, 0.9, 2).tolist() == [False, True]  # NaN breaks the streak
    assert held_above(h[[0, 1, 3]], 0.9, 3).tolist() == [True, False]
    assert held_above(h, 0.9, 0).tolist() == [False, False] and held_above(h, 0.9, 9).tolist() == [False, False]


@pytest.mark.slow
def test_a_run_stops_early_once_every_seed_held_the_rate():
    cfg = PPOConfig(
        seeds=2,
        num_envs=8,
        rollout_steps=16,
        total_steps=8 * 16 * 20,
        minibatches=2,
        width=16,
        stop_solve_rate=0.0,
        stop_window=3,
    )
    result = train_experts(Reach(), cfg, progress=False)
    assert result.history.shape == (3, 2) and result.returns.shape == (3, 2)
    assert np.all(result.returns < 0)  # Reach's rewards are -||a - goal||^2


def test_the_early_stop_can_ask_for_eligible_snapshots_of_some_seeds():
    cfg = PPOConfig(seeds=3, stop_solve_rate=0.65, stop_eligible=2)
    held = np.full((30, 3), 0.9)  # every seed held the rate: the default rule would stop
    snapshots = np.array([[0.1, 0.0, 0.2], [0.648, 0.3, 0.663], [0.598, np.nan, 0.849]])  # [snapshots, seeds]
    assert stops_early(held, snapshots, dataclasses.replace(cfg, stop_eligible=None))
    assert not stops_early(held, snapshots, cfg)  # one seed has a snapshot >= 0.65 (0.648 is not)
    assert stops_early(held, np.vstack([snapshots, [0.7, 0.1, 0.5]]), cfg)  # a second one: stop
    assert not stops_early(held, np.zeros((0, 3)), cfg)  # no snapshot yet
    assert "stop_eligible" not in config_record(PPOConfig())  # older configs keep their cache keys
    for bad in (0, 4):
        with pytest.raises(ValueError, match=r"stop_eligible must be in \[1, seeds = 3\]"):
            PPOConfig(seeds=3, stop_eligible=bad)


@pytest.mark.parametrize("bounds", [None, ((-1.0, 0.0), (1.0, 1.0))])
def test_fresh_parameters_have_the_types_an_update_returns(bounds):
    """A weakly typed leaf (``jnp.full(n, -0.5)``) comes back strongly typed from the first update,
    so the second update compiles again: half an hour on a Kinetix level on CPU."""
    params = init_params(jax.random.key(0), 3, 2, 8, bounds)
    weak = [jax.tree_util.keystr(p) for p, leaf in jax.tree_util.tree_leaves_with_path(params) if leaf.weak_type]
    assert not weak, f"weakly typed parameters: {weak}"
    assert not [leaf for leaf in jax.tree.leaves(RunningStats.init((3,))) if leaf.weak_type]
