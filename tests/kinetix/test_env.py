"""The Kinetix levels: the paper's engine semantics re-created on kinetix-env 3.0.2, and the Task."""

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.kinetix import LEVELS, levels_dir

pytestmark = pytest.mark.heavy  # minutes of CPU: collected first, see tests/conftest.py

pytest.importorskip("kinetix", reason="needs the kinetix extra: pip install -e '.[kinetix]'")

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
LEVELS_DIR = Path(os.environ.get("RTC_KINETIX_LEVELS", SHARED / "kinetix_levels"))
REFERENCE = SHARED / "kinetix_reference" / "official_rollouts.npz"
needs_data = pytest.mark.skipif(
    not (LEVELS_DIR.is_dir() and REFERENCE.is_file()), reason=f"level files / reference rollouts not at {SHARED}"
)


@pytest.fixture(scope="module")
def env():
    from rtc.kinetix.env import make_env

    return make_env()


def _rollout(step, actions):
    """``jit(state -> (rewards, dones, GoalR))``; compiled once, reused for every level (same shapes)."""

    def body(s, a):
        s, _, reward, done, info = step(s, a)
        return s, (reward, done, info["GoalR"])

    return jax.jit(lambda s: jax.lax.scan(body, s, actions)[1])


@pytest.mark.slow
@needs_data
def test_reference_rollouts_match_the_papers_engine(env):
    """All 12 levels, the reference action sequence: rewards, dones and GoalR are exact through the
    first episode end (all that evaluation reads); the start observation agrees to 1e-5.

    After an episode has ended the raw engine keeps integrating a finished world; there two levels
    drift apart on this CPU after 100+ steps (float chaos, as the reference README says of later
    observations), so the full 256 steps are required to agree on 95% of steps, not all."""
    from rtc.kinetix.env import load_level, paper_step

    environment, params, _ = env
    ref = np.load(REFERENCE)
    rollout = _rollout(lambda s, a: paper_step(environment, params, s, a), jnp.asarray(ref["actions"]))
    for level in LEVELS:
        obs0, state = environment.reset_env(
            jax.random.key(0), params, override_reset_state=load_level(level, LEVELS_DIR)
        )
        np.testing.assert_allclose(np.asarray(obs0), ref[f"{level}__obs0"], atol=1e-5, err_msg=level)
        r, d, g = (np.asarray(x) for x in rollout(state))
        first = int(np.argmax(ref[f"{level}__d"])) if ref[f"{level}__d"].any() else len(d) - 1
        for got, key in ((r, "r"), (d, "d"), (g, "g")):
            np.testing.assert_array_equal(
                got[: first + 1], ref[f"{level}__{key}"][: first + 1], err_msg=f"{level} {key}"
            )
            assert np.mean(got == ref[f"{level}__{key}"]) >= 0.95, (level, key)


@pytest.mark.slow
@needs_data
def test_the_packages_own_step_would_not_match(env):
    """The check has teeth: kinetix-env 3.0.2's native step (dense reward, first-done reward) differs."""
    from rtc.kinetix.env import load_level

    environment, params, _ = env
    ref = np.load(REFERENCE)
    _, state = environment.reset_env(
        jax.random.key(0), params, override_reset_state=load_level("car_launch", LEVELS_DIR)
    )

    def native_step(s, a):  # 3.0.2 returns (obs, state, reward, done, info)
        obs, s, reward, done, info = environment.step_env(jax.random.key(0), s, a, params)
        return s, obs, reward, done, info

    rewards = np.asarray(_rollout(native_step, jnp.asarray(ref["actions"]))(state)[0])
    assert np.sum(rewards != ref["car_launch__r"]) > 10


@pytest.mark.slow
@needs_data
def test_task_interface_noise_and_success():
    from rtc.kinetix import KinetixTask

    task = KinetixTask("cartpole_thrust", LEVELS_DIR)
    quiet = KinetixTask("cartpole_thrust", LEVELS_DIR, action_noise=0.0)
    assert (task.obs_dim, task.action_dim, task.max_steps, task.name) == (679, 6, 256, "kinetix-cartpole_thrust")
    keys = jax.random.split(jax.random.key(1), 4)
    state, obs = jax.vmap(task.reset)(keys)
    assert obs.shape == (4, 679)
    np.testing.assert_array_equal(obs[0], obs[1])  # one start state per level
    action = jnp.tile(jnp.array([0.5, -0.5, 0.2, 0.0, 0.3, 0.0]), (4, 1))
    step = jax.jit(jax.vmap(task.step))
    _, noisy_obs, done, success = step(keys, state, action)
    assert noisy_obs.shape == (4, 679) and done.dtype == jnp.bool_ and success.dtype == jnp.bool_
    assert not np.allclose(noisy_obs[0], noisy_obs[1])  # N(0, 0.1) on every executed action
    _, quiet_obs, _, _ = jax.jit(jax.vmap(quiet.step))(keys, state, action)
    np.testing.assert_array_equal(quiet_obs[0], quiet_obs[1])
    assert not np.any(success & ~done)  # success only when the episode ends
    with pytest.raises(NotImplementedError, match="PPO"):
        task.expert(keys[0], state)


def test_the_distance_penalty_by_hand():
    """distance / 6 / 256 per step; an unsolved end before the limit is charged for the unlived steps."""
    from rtc.kinetix.env import distance_penalty

    dist, t = jnp.array([3.0, 3.0, 3.0, 3.0, jnp.nan]), jnp.array([10, 10, 10, 256, 10])
    done = jnp.array([False, True, True, True, False])
    solved = jnp.array([False, False, True, False, False])
    per_step = 3.0 / 6.0 / 256.0  # 0.001953125
    expected = [-per_step, -per_step * (1 + 246), -per_step, -per_step, 0.0]
    np.testing.assert_allclose(distance_penalty(dist, t, done, solved), expected, rtol=1e-6)


@pytest.mark.slow
@needs_data
def test_the_training_reward_is_the_chosen_shaping():
    """From the start state, ``progress`` adds nothing on the first step (no distance closed yet) and
    ``distance_penalty`` adds the step's penalty; the dynamics are the same. Bad names are refused."""
    from rtc.kinetix import KinetixTask
    from rtc.kinetix.env import distance_penalty

    progress = KinetixTask("hard_lunar_lander", LEVELS_DIR)
    penalised = progress.with_shaping("distance_penalty")
    assert (progress.shaping, penalised.shaping) == ("progress", "distance_penalty")
    key = jax.random.key(3)
    state, _ = progress.reset(key)
    action = jnp.array([0.0, 0.0, 0.0, 0.0, 0.5, 0.5])
    s1, obs1, r1, done, _ = jax.jit(progress.transition)(key, state, action)
    _, obs2, r2, _, _ = jax.jit(penalised.transition)(key, state, action)
    np.testing.assert_array_equal(obs1, obs2)
    assert not bool(done) and float(s1.last_distance) > 0
    penalty = distance_penalty(s1.last_distance, jnp.int32(1), done, jnp.bool_(False))
    np.testing.assert_allclose(float(r2 - r1), float(penalty), rtol=1e-5)
    assert float(penalty) < 0
    with pytest.raises(ValueError, match="shaping must be one of"):
        progress.with_shaping("curiosity")


def test_level_folder_errors_say_where_the_files_are(tmp_path, monkeypatch):
    monkeypatch.delenv("RTC_KINETIX_LEVELS", raising=False)
    with pytest.raises(FileNotFoundError, match=r"--levels-dir.*real-time-chunking-kinetix"):
        levels_dir()
    with pytest.raises(FileNotFoundError, match=r"does not exist.*worlds/l"):
        levels_dir(tmp_path / "nowhere")
    (tmp_path / "car_launch.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match=r"lacks the level files cartpole_thrust\.json"):
        levels_dir(tmp_path)
    monkeypatch.setenv("RTC_KINETIX_LEVELS", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="lacks"):
        levels_dir()
    from rtc.kinetix import level_path

    with pytest.raises(ValueError, match=r"^level must be among the paper.s.*; got moon_lander"):
        level_path("moon_lander", tmp_path)
    from rtc.kinetix import pipeline

    # the API refuses before any stage
    with pytest.raises(ValueError, match=r"^levels must be among.*; got moon_lander, sun"):
        pipeline.run(pipeline.PRESETS["smoke"], tmp_path, tmp_path, ("catapult", "moon_lander", "sun"))
