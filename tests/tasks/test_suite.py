"""Each task of the fast suite: jittable, vmappable, the expert solves it, noise punishes open loop."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.tasks import SUITE, get_task
from rtc.tasks.base import expert_solve_rate, noise_free
from rtc.training import collect


# measured with 512 episodes (seed 0): at the default noise N(0, 0.1) every expert solves 1.000 closed
# loop and 0.988 / 1.000 / 1.000 open loop for a whole chunk (H = 8); at noise 0.5 open loop fails
@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SUITE))
def test_expert_solves_and_open_loop_suffers_under_noise(name):
    task = get_task(name)
    key = jax.random.key(0)
    assert task.action_noise == 0.1
    assert expert_solve_rate(dataclasses.replace(task, action_noise=0.0), key, 200, 1) >= 0.98
    assert expert_solve_rate(task, key, 400, 1) >= 0.95
    noisy = dataclasses.replace(task, action_noise=0.5)
    closed, open_loop = expert_solve_rate(noisy, key, 400, 1), expert_solve_rate(noisy, key, 400, 8)
    assert closed >= 0.85
    assert open_loop < closed - 0.1, (closed, open_loop)


def test_noise_free_copies_any_task_object():
    class Plain:
        action_noise = 0.3

    clean = noise_free(Plain())
    assert clean.action_noise == 0.0 and Plain.action_noise == 0.3
    assert noise_free(get_task("catch")).action_noise == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SUITE))
def test_expert_is_multimodal(name):
    """Two experts started from the same state but with their hidden choice flipped act differently."""
    task = get_task(name)
    states, _ = jax.vmap(task.reset)(jax.random.split(jax.random.key(1), 64))
    field = {"obstacle": "side", "catch": "target", "swingup": "first_push"}[name]
    choice = getattr(states, field)
    flipped = states._replace(**{field: (1 - choice) if name == "catch" else -choice})

    def run(s):
        def body(s, k):
            a = task.expert(k, s)
            return task.step(k, s, a)[0], a

        return jax.lax.scan(body, s, jax.random.split(jax.random.key(2), task.max_steps // 2))[1]

    a, b = jax.vmap(run)(states), jax.vmap(run)(flipped)
    gap = jnp.mean(jnp.abs(a - b))
    assert float(gap) > 0.1


def test_collect_builds_chunks_from_the_next_actions():
    task = get_task("catch")
    data = collect(task, jax.random.key(0), horizon=8, transitions=200, round_episodes=8)
    assert data.obs.shape[1] == task.obs_dim and data.chunks.shape[1:] == (8, 1)
    assert 0.0 <= data.expert_success <= 1.0 and len(data.obs) >= 200 and data.episodes % 8 == 0
    assert data.episode is not None and len(data.episode) == len(data.obs)
    # consecutive rows of an episode: chunk[t+1][:-1] == chunk[t][1:]
    np.testing.assert_allclose(data.chunks[1, :-1], data.chunks[0, 1:])


def test_unknown_task():
    with pytest.raises(ValueError, match="task must be one of"):
        get_task("pong")


def _one_episode(task, key, replan_every=1):
    """The reference: one episode stepped in Python, with the keys ``collect`` and
    ``expert_solve_rate`` give it (``split(key)``: reset, then one key per step). Returns
    ``(obs, actions, success)`` of its steps up to and including the one that ended it."""
    k_reset, k_run = jax.random.split(key)
    state, obs = task.reset(k_reset)
    clean, observed, actions, plan = noise_free(task), [], [], None
    for i, k in enumerate(jax.random.split(k_run, task.max_steps)):
        if i % replan_every == 0:  # the expert plans on a noise-free copy of the world
            s, plan = state, []
            for kp in jax.random.split(jax.random.key(0), replan_every):
                plan.append(task.expert(kp, s))
                s = clean.step(kp, s, plan[-1])[0]
        action = task.expert(k, state) if replan_every == 1 else plan[i % replan_every]
        observed.append(obs)
        actions.append(action)
        state, obs, done, success = task.step(k, state, action)
        if done:
            return np.stack(observed), np.stack(actions), bool(success)
    return np.stack(observed), np.stack(actions), False


@pytest.mark.slow
@pytest.mark.parametrize("name", ["catch", "obstacle"])
def test_collect_and_expert_solve_rate_match_episodes_stepped_one_by_one(name):
    """The batched rollouts (all episodes step together; the steps after the last one ended are
    skipped) give every episode exactly what stepping it alone gives."""
    task = dataclasses.replace(get_task(name), action_noise=0.3)  # some episodes fail, lengths differ
    key = jax.random.key(5)
    data = collect(task, key, horizon=4, transitions=1, round_episodes=6)
    episodes = [_one_episode(task, k) for k in jax.random.split(jax.random.fold_in(key, 0), 6)]
    lengths = [len(obs) for obs, _, _ in episodes]
    assert len(set(lengths)) > 1 and max(lengths) < task.max_steps  # the skip is exercised
    for e, (obs, actions, _) in enumerate(episodes):
        rows = data.episode == e
        np.testing.assert_allclose(data.obs[rows], obs, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(data.chunks[rows][:, 0], actions, rtol=1e-5, atol=1e-6)
    assert data.expert_success == pytest.approx(np.mean([ok for *_, ok in episodes]))
    for replan_every in (1, 3):
        reference = [_one_episode(task, k, replan_every)[2] for k in jax.random.split(key, 6)]
        assert expert_solve_rate(task, key, 6, replan_every) == pytest.approx(np.mean(reference))


def test_an_interrupted_collection_resumes_to_the_uninterrupted_dataset(tmp_path, monkeypatch):
    """Round k draws from fold_in(key, k): a collection that stopped after some rounds and was
    rerun returns the same dataset as one that ran through, and reads the finished rounds from
    disk instead of rolling them out again."""
    import rtc.training.data as data_module

    task, key = get_task("catch"), jax.random.key(3)
    whole = collect(task, key, horizon=4, transitions=300, round_episodes=4)
    rounds = tmp_path / "rounds"
    collect(task, key, horizon=4, transitions=300, round_episodes=4, rounds_dir=rounds)
    files = sorted(rounds.glob("round-*.npz"))
    assert len(files) >= 3  # several rounds, so there is a middle to stop in
    for f in files[2:]:  # "killed" after two rounds
        f.unlink()
    rolled = []
    real_round = data_module._round
    monkeypatch.setattr(data_module, "_round", lambda *a: rolled.append(a[-1]) or real_round(*a))
    resumed = collect(task, key, horizon=4, transitions=300, round_episodes=4, rounds_dir=rounds)
    assert rolled == list(range(2, len(files)))
    for field in ("obs", "chunks", "episode"):
        np.testing.assert_array_equal(getattr(resumed, field), getattr(whole, field))
    assert (resumed.expert_success, resumed.episodes) == (whole.expert_success, whole.episodes)


class UnevenEpisodes:
    """One episode in eight lives to step 40 of 48, the others end by step 5; the expert's action
    is a fresh draw from its key, each step of the physics is counted (a host callback per row)."""

    name, obs_dim, action_dim, max_steps, action_noise = "uneven", 2, 1, 48, 0.0

    def __init__(self, compact_batches: bool):
        self.compact_batches, self.calls = compact_batches, 0

    def _count(self, _):
        self.calls += 1

    def reset(self, key):
        k_long, k_life = jax.random.split(key)
        life = jnp.where(jax.random.uniform(k_long) < 0.125, 40, 3 + jax.random.randint(k_life, (), 0, 3))
        return (jnp.int32(0), life, jnp.float32(0)), jnp.zeros(self.obs_dim)

    def step(self, key, state, action):
        jax.debug.callback(self._count, action)
        t, life, total = state
        t, total = t + 1, total + action[0]
        return (t, life, total), jnp.stack([t.astype(jnp.float32), total]), t >= life, total > 0

    def expert(self, key, state):
        return jax.random.normal(key, (self.action_dim,))


@pytest.mark.slow
def test_a_compacted_collection_collects_the_same_episodes_stepping_fewer():
    """A task with ``compact_batches`` has its finished episodes dropped from the round's batch
    as they end (``rtc.tasks.base.compacts``): the same dataset, far fewer steps of the physics."""
    datasets, calls = {}, {}
    for compact in (False, True):
        task = UnevenEpisodes(compact)
        datasets[compact] = collect(task, jax.random.key(2), horizon=4, transitions=1, round_episodes=64)
        calls[compact] = task.calls
    whole, compacted = datasets[False], datasets[True]
    assert whole.episodes == compacted.episodes == 64 and len(whole.obs) == len(compacted.obs)
    assert np.max(whole.obs[:, 0]) >= 39  # some episode lived long: the batch could shrink
    for field in ("obs", "chunks", "episode"):
        np.testing.assert_array_equal(getattr(compacted, field), getattr(whole, field), err_msg=field)
    assert compacted.expert_success == whole.expert_success
    assert calls[True] < calls[False] / 2, calls
