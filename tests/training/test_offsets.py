"""VLASH's offset-aware examples: the environment as seen, the robot and the target later on."""

import numpy as np
import pytest

from rtc.training.offsets import episode_last_index, offset_examples


def _data():
    # two episodes of 4 and 3 transitions; obs = [robot = 10 * step + episode, env = 100 + index]
    episode = np.array([0, 0, 0, 0, 1, 1, 1])
    step = np.array([0, 1, 2, 3, 0, 1, 2])
    obs = np.stack([10.0 * step + episode, 100.0 + np.arange(7)], axis=1)
    chunks = np.arange(7.0).reshape(7, 1, 1) * np.ones((7, 2, 1))
    return obs, chunks, episode


def test_each_transition_knows_its_episodes_last_index():
    np.testing.assert_array_equal(episode_last_index(_data()[2], 7), [3, 3, 3, 3, 6, 6, 6])
    with pytest.raises(ValueError, match="one contiguous block"):
        episode_last_index(np.array([0, 1, 0]), 3)
    with pytest.raises(ValueError, match="need each transition's episode"):
        episode_last_index(None, 3)


def test_offset_zero_is_the_recorded_example_exactly():
    obs, chunks, episode = _data()
    idx = np.arange(7)
    x, y = offset_examples(obs, chunks, episode_last_index(episode, 7), idx, np.zeros(7, int), (0,))
    np.testing.assert_array_equal(x, obs)
    np.testing.assert_array_equal(y, chunks)


def test_an_offset_moves_the_robot_and_the_target_not_the_environment_and_stops_at_the_episode_end():
    obs, chunks, episode = _data()
    idx = np.array([0, 2, 4, 5])
    x, y = offset_examples(obs, chunks, episode_last_index(episode, 7), idx, np.array([2, 3, 1, 4]), (0,))
    # transition 0 + 2 -> 2; 2 + 3 -> 3 (episode 0 ends at 3); 4 + 1 -> 5; 5 + 4 -> 6 (episode 1 ends)
    np.testing.assert_array_equal(x[:, 0], obs[[2, 3, 5, 6], 0])
    np.testing.assert_array_equal(x[:, 1], obs[idx, 1])
    np.testing.assert_array_equal(y, chunks[[2, 3, 5, 6]])


@pytest.mark.slow
@pytest.mark.heavy  # two trainings: collected first (tests/conftest.py)
def test_offset_aware_training_lowers_the_error_of_delayed_execution():
    """On catch (the paddle is the robot, the falling balls the environment), with d = 4: the
    chunk a VLASH policy samples from the forecast observation is closer to the expert's chunk
    at t + d than the plain policy's chunk from the stale observation, read from index d (what
    naive executes). Same data, recipe and noise for both."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from rtc.jax import roll_forward, sample_flow
    from rtc.models import MixerConfig, as_velocity_fn, bind
    from rtc.tasks import get_task
    from rtc.training import TrainConfig, collect, train

    task, h, d = get_task("catch"), 8, 4
    data = collect(task, jax.random.key(0), h, 20_000)
    model_cfg = MixerConfig(channel_dim=32, channel_hidden_dim=64, token_hidden_dim=16, num_layers=2)
    cfg = TrainConfig(steps=600, batch_size=256)
    base = train(data, task.obs_dim, task.action_dim, model_cfg, cfg, progress=False).model
    vlash_cfg = dataclasses.replace(cfg, vlash_max_offset=d)
    vlash = train(
        data, task.obs_dim, task.action_dim, model_cfg, vlash_cfg, progress=False, robot_obs=task.robot_obs
    ).model

    held_out = collect(task, jax.random.key(1), h, 3000)
    n = len(held_out.obs)
    idx = np.flatnonzero(np.arange(n) + d <= episode_last_index(held_out.episode, n))
    obs, chunks = jnp.asarray(held_out.obs[idx]), jnp.asarray(held_out.chunks[idx])
    target = held_out.chunks[idx + d][:, : h - d]
    noise = jax.random.normal(jax.random.key(2), chunks.shape)

    def error(model, o, start):
        apply, params = as_velocity_fn(model)
        chunk = np.asarray(sample_flow(bind(apply, params), o, noise, 5))[:, start : start + h - d]
        return float(np.mean(np.sum((chunk - target) ** 2, axis=-1)))

    stale = error(base, obs, d)
    forecast = error(vlash, roll_forward(task.robot_step, obs, chunks, d), 0)
    assert forecast < 0.9 * stale, (forecast, stale)
