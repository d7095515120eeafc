"""PPO-RPO on a toy task with a known optimum (no Kinetix needed): it must learn it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

from rtc.kinetix.ppo import ExpertResult, PPOConfig, actor_mean, survivors, train_experts
from rtc.testing import Reach


def test_ppo_learns_a_goal_conditioned_action():
    task = Reach()
    cfg = PPOConfig(
        seeds=2, num_envs=16, rollout_steps=32, total_steps=16 * 32 * 60, minibatches=4, width=32, eval_window=3
    )
    result = train_experts(task, cfg, progress=False)
    assert result.history.shape == (60, 2)
    goals = jnp.array([[0.3, -0.2], [-0.4, 0.1]])
    for seed in range(2):
        params = jax.tree.map(lambda p, seed=seed: p[seed], result.best_params)
        err = float(jnp.abs(jax.vmap(lambda g, params=params: actor_mean(params, g))(goals) - goals).max())
        assert err < 0.15, (seed, err)
    assert float(result.best_params["log_std"].mean()) < -0.5  # it grew surer than at init
    assert np.nanmean(result.history[-5:]) > np.nanmean(result.history[:5])  # it learned


def test_survivors_keep_the_seeds_over_threshold():
    params = {"w": jnp.arange(3.0)}
    kept, idx = survivors(ExpertResult(params, np.array([0.2, 0.7, 0.9]), np.zeros((1, 3))), 0.5)
    assert idx.tolist() == [1, 2] and kept["w"].tolist() == [1.0, 2.0]


def test_bad_minibatch_split_is_refused():
    with pytest.raises(ValueError, match="minibatches"):
        PPOConfig(num_envs=3, rollout_steps=5, minibatches=4)


def test_a_killed_run_resumes_to_the_uninterrupted_result(tmp_path):
    task = Reach()
    cfg = PPOConfig(seeds=2, num_envs=8, rollout_steps=16, total_steps=8 * 16 * 12, minibatches=2, width=16)
    whole = train_experts(task, cfg, progress=False)
    ckpt = tmp_path / "ppo.msgpack"
    part = train_experts(task, cfg, progress=False, checkpoint=ckpt, checkpoint_every=2, until=5)
    assert part.history.shape == (5, 2) and ckpt.exists()
    resumed = train_experts(task, cfg, progress=False, checkpoint=ckpt, checkpoint_every=2)
    np.testing.assert_array_equal(resumed.history, whole.history)
    np.testing.assert_array_equal(resumed.best_solve_rate, whole.best_solve_rate)
    for a, b in zip(jax.tree.leaves(resumed.best_params), jax.tree.leaves(whole.best_params), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
    # ... and it did read the checkpoint (a fresh run would give the same numbers): a planted best
    # solve rate no real update can beat survives the resumed run.
    raw = serialization.msgpack_restore(ckpt.read_bytes())
    raw["best_rate"] = np.full(2, 2.0)
    ckpt.write_bytes(serialization.msgpack_serialize(raw))
    planted = train_experts(task, cfg, progress=False, checkpoint=ckpt)
    assert planted.best_solve_rate.tolist() == [2.0, 2.0]


def test_bad_checkpoint_arguments_are_refused(tmp_path):
    cfg = PPOConfig(num_envs=8, rollout_steps=16, total_steps=8 * 16 * 4, minibatches=2, width=16)
    with pytest.raises(ValueError, match="until"):
        train_experts(Reach(), cfg, progress=False, until=5)
    with pytest.raises(ValueError, match="checkpoint_every"):
        train_experts(Reach(), cfg, progress=False, checkpoint=tmp_path / "c", checkpoint_every=0)
