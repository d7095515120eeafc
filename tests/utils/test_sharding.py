"""Splitting rollouts (sweep), seeds or one seed's environments (PPO) over devices changes no result.

Two CPU devices need ``XLA_FLAGS`` before JAX starts, so the comparison runs in a subprocess.
"""

import os
import subprocess
import sys
import textwrap

import jax
import pytest

from rtc.utils.sharding import batch_mesh, put_leading, split_leading

pytestmark = pytest.mark.heavy  # minutes of CPU: collected first, see tests/conftest.py

SCRIPT = textwrap.dedent(
    """
    import flax.nnx as nnx, jax, numpy as np
    from rtc.bench.engine import make_rollout_fn
    from rtc.kinetix.ppo import Carry, PPOConfig, RunningStats, init_params, make_update, ppo_mesh, train_experts
    from rtc.models import FlowMixer, MixerConfig, as_velocity_fn
    from rtc.utils.sharding import batch_mesh, put_leading
    from rtc.tasks import Obstacle
    from rtc.testing import Reach, perturb

    assert jax.local_device_count() == 2, jax.devices()
    task = Obstacle(max_steps=30)
    model = FlowMixer(task.obs_dim, task.action_dim, MixerConfig(32, 64, 16, 2, 8), rngs=nnx.Rngs(0))
    apply, params = as_velocity_fn(model)
    params = perturb(params, seed=1, scale=0.3)
    mesh = batch_mesh("rollouts", 8)
    assert mesh is not None and mesh.size == 2
    logged = []
    assert batch_mesh("seeds", 3, log=logged.append) is None and "using 1" in logged[0]  # gcd(2, 3) = 1
    try:
        make_rollout_fn(task, apply, "rtc", 8, task.action_dim, 7, mesh=mesh)
        raise AssertionError("7 rollouts on 2 devices were accepted")
    except ValueError as e:
        assert "num_rollouts (7) must be divisible" in str(e), e
    for method in ("rtc", "bid"):
        args = (params, params, jax.random.key(3), 2, 3, 5.0, 5)
        one = make_rollout_fn(task, apply, method, 8, task.action_dim, 8, bid_samples=4)(*args)
        split = make_rollout_fn(task, apply, method, 8, task.action_dim, 8, bid_samples=4, mesh=mesh)(*args)
        assert len(split.success.sharding.device_set) == 2, split.success.sharding  # it did split
        np.testing.assert_array_equal(split.success, one.success)
        np.testing.assert_array_equal(split.elapsed, one.elapsed)
        # a float diagnostic summed over a rollout (values ~50): XLA picks other matmul kernels for 4
        # rows per device than for 8, so it agrees to float32 rounding (relative), not bit for bit
        np.testing.assert_allclose(split.jump_mean, one.jump_mean, rtol=1e-5, atol=1e-4)
    # the compacted engine keeps its shrinking batch a multiple of the devices and changes no result
    args = (params, params, jax.random.key(3), 1, 2, 5.0, 5)
    long = Obstacle()  # its 60-step limit: the episodes end at very different times
    whole = make_rollout_fn(long, apply, "rtc", 8, long.action_dim, 64)(*args)
    compacted = make_rollout_fn(long, apply, "rtc", 8, long.action_dim, 64, mesh=mesh, compact=True)(*args)
    assert np.mean(whole.elapsed) < 0.5 * np.max(whole.elapsed)  # most episodes end early: the batch shrinks
    np.testing.assert_array_equal(compacted.success, whole.success)
    np.testing.assert_array_equal(compacted.elapsed, whole.elapsed)
    cfg = PPOConfig(seeds=2, num_envs=8, rollout_steps=16, total_steps=8 * 16 * 6, minibatches=2, width=16)
    whole = train_experts(Reach(), cfg, progress=False)
    split = train_experts(Reach(), cfg, progress=False, mesh=batch_mesh("seeds", 2))
    np.testing.assert_array_equal(split.history, whole.history)
    for a, b in zip(jax.tree.leaves(split.best_params), jax.tree.leaves(whole.best_params), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5)
    # one seed: its 8 environments are split instead, and the updates are the one-device updates
    one_seed = PPOConfig(seeds=1, num_envs=8, rollout_steps=16, total_steps=8 * 16 * 6, minibatches=2, width=16)
    env_mesh = ppo_mesh(one_seed)
    assert env_mesh.axis_names == ("envs",) and env_mesh.size == 2, env_mesh
    assert ppo_mesh(cfg).axis_names == ("seeds",)
    whole = train_experts(Reach(), one_seed, progress=False)
    split = train_experts(Reach(), one_seed, progress=False, mesh=env_mesh)
    assert np.nanmax(whole.history) > 0  # something was solved, so the comparison can tell
    np.testing.assert_array_equal(split.history, whole.history)
    for a, b in zip(jax.tree.leaves(split.best_params), jax.tree.leaves(whole.best_params), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5)
    # and the rollout really ran split: the environments leave an update still on both devices
    update, tx = make_update(Reach(), one_seed, env_mesh)
    params = init_params(jax.random.key(0), Reach().feature_dim, Reach().action_dim, 16)
    env, _ = jax.vmap(Reach().reset)(jax.random.split(jax.random.key(1), 8))
    zeros = jax.numpy.zeros(8)
    carry = Carry(put_leading(env, env_mesh), zeros, RunningStats.init(()), zeros)
    _, _, carry, _ = jax.jit(update)(params, tx.init(params), carry, jax.random.key(2))
    for leaf in jax.tree.leaves(carry.env):
        assert len(leaf.sharding.device_set) == 2 and not leaf.sharding.is_fully_replicated, leaf.sharding
    print("SHARDED OK")
    """
)


@pytest.mark.slow
def test_two_devices_give_the_one_device_results():
    env = os.environ | {"XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and "SHARDED OK" in out.stdout, out.stderr[-3000:]


def test_one_device_means_no_mesh_and_no_op():
    assert jax.local_device_count() == 1  # the test process is a plain CPU
    assert batch_mesh("rollouts", 256) is None
    tree = {"x": jax.numpy.ones(4)}
    assert split_leading(tree, None) is tree and put_leading(tree, None) is tree


def test_bad_device_counts_are_refused():
    with pytest.raises(ValueError, match="devices must be in"):
        batch_mesh("rollouts", 8, devices=5)
    with pytest.raises(ValueError, match="batch must be"):
        batch_mesh("rollouts", 0)
