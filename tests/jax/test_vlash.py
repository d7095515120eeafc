"""VLASH's sampling side: the robot roll-forward, the prefix placement, the sampler."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.jax import roll_forward, sample_chunk, sample_flow, sample_vlash
from rtc.jax.vlash import after_prefix
from rtc.methods import get_method
from rtc.models.analytic import NonlinearField
from rtc.tasks import SUITE
from rtc.tasks.base import noise_free, robot_model
from rtc.testing import chunk_atol


@pytest.mark.parametrize("name", sorted(SUITE))
def test_the_roll_forward_is_the_tasks_own_noise_free_dynamics(name):
    """Every suite task: k noise-free steps of the task move the robot's entries exactly as the
    robot model's roll-forward does, which leaves the environment's entries as observed."""
    task = SUITE[name]
    clean = noise_free(task)
    actions = jax.random.uniform(jax.random.key(1), (2, 8, task.action_dim), minval=-1.5, maxval=1.5)
    states, obs = jax.vmap(task.reset)(jax.random.split(jax.random.key(0), 2))
    for k in (0, 1, 3):
        s, seen = states, obs
        for i in range(k):
            s, seen, _, _ = jax.vmap(clean.step)(jax.random.split(jax.random.key(i), 2), s, actions[:, i])
        rolled = roll_forward(task.robot_step, obs, actions, k)
        robot = list(task.robot_obs)
        env = [i for i in range(task.obs_dim) if i not in task.robot_obs]
        np.testing.assert_allclose(rolled[:, robot], seen[:, robot], atol=chunk_atol(seen, max(k, 1)))
        np.testing.assert_array_equal(rolled[:, env], obs[:, env])
        traced = jax.jit(lambda d: roll_forward(task.robot_step, obs, actions, d))(jnp.int32(k))
        np.testing.assert_allclose(traced, rolled, atol=chunk_atol(rolled, max(k, 1)))


def test_a_task_without_a_robot_model_is_refused_by_name():
    class Arm:
        name, obs_dim = "arm", 3

    with pytest.raises(ValueError, match="task 'arm' has no robot model"):
        robot_model(Arm())
    Arm.robot_obs, Arm.robot_step = (0, 3), staticmethod(lambda o, a: o)
    with pytest.raises(ValueError, match=r"robot_obs must be indices in \[0, obs_dim = 3\)"):
        robot_model(Arm())


def test_the_new_chunk_is_placed_after_the_committed_prefix():
    new = 10.0 + jnp.arange(8.0).reshape(1, 8, 1)
    prev = jnp.arange(8.0).reshape(1, 8, 1)
    np.testing.assert_array_equal(after_prefix(new, prev, 3)[0, :, 0], [0, 1, 2, 10, 11, 12, 13, 14])
    np.testing.assert_array_equal(after_prefix(new, prev, 0), new)


def test_vlash_samples_the_plain_flow_from_the_forecast_and_keeps_the_prefix():
    field = NonlinearField.random(0, 8, 2, 3)
    k = jax.random.split(jax.random.key(0), 3)
    obs, noise, prev = (
        jax.random.normal(k[0], (4, 3)),
        jax.random.normal(k[1], (4, 8, 2)),
        jax.random.normal(k[2], (4, 8, 2)),
    )
    plain = sample_flow(field, obs, noise, 5)
    np.testing.assert_allclose(sample_vlash(field, obs, noise, prev, 0, 5), plain, atol=chunk_atol(plain, 5))
    got = sample_vlash(field, obs, noise, prev, 2, 5)
    np.testing.assert_array_equal(got[:, :2], prev[:, :2])
    np.testing.assert_allclose(got[:, 2:], plain[:, :6], atol=chunk_atol(plain, 5))
    via_registry = sample_chunk(get_method("vlash"), field, obs, k[1], prev, 2, 2, 5, (4, 8, 2))
    np.testing.assert_array_equal(via_registry[:, :2], prev[:, :2])
    with pytest.raises(ValueError, match="inference_delay must satisfy 0 <= d <= horizon = 8"):
        sample_vlash(field, obs, noise, prev, 9, 5)
