"""A2C2's correction head: its inputs are the paper's, a zero head is its base method, and it
learns what a stale chunk gets wrong from the latest observation."""

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.models.correction import (
    CorrectionConfig,
    CorrectionHead,
    as_correction_fn,
    correct,
    corrector,
    features,
    time_features,
)
from rtc.training import Dataset
from rtc.training.correction import (
    CorrectionTrainConfig,
    correction_record,
    delayed_examples,
    pick_closed_loop,
    train_correction,
)

H = 8


def test_the_head_reads_position_and_delay_as_the_paper_does():
    f = time_features(np.array([0, 2]), np.array([0, 1]), H)
    np.testing.assert_allclose(f[0], [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(f[1], [0.0, 1.0, 2 / H, 1 / H], atol=1e-12)  # cos, sin of 2 pi k / H; k / H; d / H
    x = features(np.ones((2, 3)), np.full((2, 2), 5.0), np.array([0, 2]), np.array([0, 1]), H)
    assert x.shape == (2, 3 + 2 + 4)
    np.testing.assert_allclose(x[1], [1, 1, 1, 5, 5, 0, 1, 2 / H, 1 / H], atol=1e-12)  # obs, base action, time
    np.testing.assert_allclose(
        np.asarray(features(jnp.ones((2, 3)), jnp.full((2, 2), 5.0), jnp.array([0, 2]), jnp.array([0, 1]), H, xp=jnp)),
        x,
        atol=1e-6,
    )


def test_an_untrained_head_is_its_base_method_exactly():
    head = CorrectionHead(3, 2, H, CorrectionConfig(16, 2), rngs=nnx.Rngs(0))
    apply, params = as_correction_fn(head)
    obs, base = jnp.ones((5, 3)) * 7.0, jnp.linspace(-1, 1, 10).reshape(5, 2)
    out = correct(apply, params, obs, base, jnp.arange(5), jnp.full(5, 2))
    np.testing.assert_array_equal(np.asarray(out), np.asarray(base))


def _stale_chunks(episodes=60, length=40, seed=0):
    """The expert acts on the latest observation (a random walk); the 'base' chunk planned at t
    repeats the action of step t: right at k = 0, staler at every later k."""
    rng = np.random.default_rng(seed)
    obs = np.cumsum(rng.normal(0, 0.3, (episodes, length, 2)), axis=1)
    act = np.tanh(obs)
    t = np.arange(length)
    idx = np.minimum(t[:, None] + np.arange(H)[None], length - 1)
    chunks = act[:, idx]  # [E, T, H, 2]: the commanded actions t .. t+H-1
    base = np.repeat(act[:, :, None], H, axis=2)  # [E, T, H, 2]
    episode = np.repeat(np.arange(episodes)[:, None], length, axis=1)
    data = Dataset(obs.reshape(-1, 2), chunks.reshape(-1, H, 2), 1.0, episode.reshape(-1), episodes)
    return data, base.reshape(-1, H, 2)


def test_delayed_examples_stay_inside_their_episode_and_executed_positions():
    data, _ = _stale_chunks()
    ex = delayed_examples(data, np.arange(len(data.obs)), H, 4, seed=0)
    assert len(ex.transition) > 0.8 * len(data.obs)  # only positions past an episode's end are dropped
    assert (ex.delay >= 0).all() and (ex.delay <= 4).all() and (ex.index >= ex.delay).all() and (ex.index < H).all()
    assert (data.episode[ex.transition + ex.index] == data.episode[ex.transition]).all()
    # the target (the chunk's action k) is the expert's action at the step the latest observation is from
    np.testing.assert_array_equal(data.chunks[ex.transition, ex.index], data.chunks[ex.transition + ex.index, 0])
    assert set(np.unique(ex.delay)) == {0, 1, 2, 3, 4}


def test_the_head_learns_what_a_stale_chunk_misses_on_held_out_episodes():
    data, base = _stale_chunks()
    cfg = CorrectionTrainConfig(head=CorrectionConfig(64, 2), steps=300, batch_size=128, learning_rate=3e-3)
    result = train_correction(data, base, H, 4, cfg, progress=False)
    assert result.best_epoch > 0 and len(result.val_losses) > 2
    assert min(result.val_losses) < 0.3 * result.base_val_loss, result.val_losses  # most of the staleness corrected
    with pytest.raises(ValueError, match="base must be"):
        train_correction(data, base[:, :4], H, 4, cfg, progress=False)
    with pytest.raises(ValueError, match="max_delay"):
        train_correction(data, base, H, -1, cfg, progress=False)


def test_closed_loop_selection_keeps_the_best_mean_not_behind_no_correction_anywhere():
    """By hand: candidate 1 is best on average (0.875) but 0.10 behind the zero head at d = 0 (margin
    0.05): refused; candidate 3 (0.75) is behind at d = 0 too; of 0 (0.60) and 2 (0.74), 2."""
    scores = [{0: 0.9, 1: 0.3}, {0: 0.8, 1: 0.95}, {0: 0.88, 1: 0.6}, {0: 0.5, 1: 1.0}]
    assert pick_closed_loop(scores, margin=0.05) == 2
    assert pick_closed_loop(scores, margin=0.5) == 1  # nothing refused: the best mean (0.875)
    assert pick_closed_loop([{0: 0.5}, {0: 0.5}], margin=0.05) == 0  # a tie keeps no correction
    with pytest.raises(ValueError, match="same delays"):
        pick_closed_loop([{0: 0.5}, {1: 0.5}], margin=0.05)


def test_closed_loop_selection_rolls_out_the_zero_head_and_evenly_spaced_epochs():
    """The score (a closed loop, here a stand-in that reads the head's size) decides which
    head is kept, whatever the validation loss says; a harmful head is never kept."""
    data, base = _stale_chunks()
    cfg = CorrectionTrainConfig(head=CorrectionConfig(16, 1), steps=200, batch_size=128, selection="closed_loop")

    def size(head):
        return float(sum(np.abs(np.asarray(v)).sum() for v in jax.tree.leaves(nnx.state(head, nnx.Param))))

    prefers_none = train_correction(data, base, H, 4, cfg, progress=False, score=lambda h: {0: -size(h), 2: 0.0})
    epochs = len(prefers_none.val_losses) - 1
    assert sorted(prefers_none.scores) == sorted({0, *np.linspace(1, epochs, 4).round().astype(int).tolist()})
    assert prefers_none.best_epoch == 0 and prefers_none.val_losses[-1] < prefers_none.base_val_loss
    apply, params = as_correction_fn(prefers_none.head)
    obs, actions = jnp.ones((3, 2)), jnp.ones((3, 2))
    np.testing.assert_array_equal(correct(apply, params, obs, actions, jnp.arange(3), jnp.ones(3, int)), actions)
    prefers_last = train_correction(data, base, H, 4, cfg, progress=False, score=lambda h: {0: size(h)})
    assert prefers_last.best_epoch == epochs
    with pytest.raises(ValueError, match="needs score"):
        train_correction(data, base, H, 4, cfg, progress=False)


def test_a_heads_cache_key_is_unchanged_by_the_selection_switches_at_their_defaults():
    record = correction_record(CorrectionTrainConfig())
    assert "selection" not in record and record["base_samples"] == 8
    assert correction_record(CorrectionTrainConfig(selection="closed_loop"))["selection"] == "closed_loop"


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="width and depth"):
        CorrectionConfig(0, 2)
    with pytest.raises(ValueError, match="validation_fraction"):
        CorrectionTrainConfig(validation_fraction=0.0)
    with pytest.raises(ValueError, match="selection must be"):
        CorrectionTrainConfig(selection="loss")
    with pytest.raises(ValueError, match="selection_candidates and selection_rollouts"):
        CorrectionTrainConfig(selection_rollouts=0)


def test_the_numpy_forward_pass_equals_the_flax_head():
    """The runtime's corrector runs the head in NumPy (no JAX dispatch per control step)."""
    from rtc.models.correction import apply_weights, head_weights
    from rtc.testing import perturb

    head = CorrectionHead(3, 2, H, CorrectionConfig(16, 2), rngs=nnx.Rngs(0))
    nnx.update(head, perturb(nnx.state(head, nnx.Param), seed=2, scale=0.5))
    head.obs_mean.set_value(jnp.array([1.0, -2.0, 0.5]))
    rng = np.random.default_rng(1)
    obs, base = rng.normal(size=(32, 3)).astype(np.float32), rng.normal(size=(32, 2)).astype(np.float32)
    index, delay = rng.integers(0, H, 32), rng.integers(0, 5, 32)
    want = np.asarray(head(jnp.asarray(obs), jnp.asarray(base), jnp.asarray(index), jnp.asarray(delay)))
    assert np.abs(want).max() > 0.1
    np.testing.assert_allclose(apply_weights(head_weights(head), obs, base, index, delay), want, rtol=1e-5, atol=1e-5)
    step = corrector(head)
    np.testing.assert_allclose(step(obs[3], base[3], int(index[3]), int(delay[3])), base[3] + want[3], atol=1e-5)


def test_the_base_chunk_of_a_pair_is_the_sample_nearest_the_experts_chunk():
    """Two modes (+1 and -1 everywhere), drawn by the key; the expert took +1 on the even rows
    and -1 on the odd ones: the matched pairs agree with the expert on every row, one draw does
    not."""
    import jax

    from rtc.training.correction import base_chunks, matched_base_chunks

    def sample(obs, key):  # a per-row random mode
        sign = jnp.where(jax.random.bernoulli(key, 0.5, (obs.shape[0], 1, 1)), 1.0, -1.0)
        return jnp.ones((obs.shape[0], 4, 1)) * sign

    n = 64
    expert = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)[:, None, None] * np.ones((n, 4, 1))
    data = Dataset(np.zeros((n, 2), np.float32), expert.astype(np.float32), 1.0)
    one = base_chunks(sample, data.obs, batch=16)
    assert 0.2 < np.mean(one[:, 0, 0] == expert[:, 0, 0]) < 0.8
    matched = matched_base_chunks(sample, data, samples=16, batch=16)
    np.testing.assert_array_equal(matched, expert)  # 16 fair draws all miss a row's mode with p = 2^-16
    with pytest.raises(ValueError, match="base_samples must be >= 1"):
        CorrectionTrainConfig(base_samples=0)


def test_matching_resumed_after_any_draw_equals_an_uninterrupted_run():
    """The state saved after each draw, handed back as ``start``, gives the same chunks as one
    uninterrupted call; a state of another shape is refused."""
    import jax

    from rtc.training.correction import Matched, matched_base_chunks

    def sample(obs, key):
        return jax.random.normal(key, (obs.shape[0], 4, 2))

    data = Dataset(np.zeros((40, 3), np.float32), np.ones((40, 4, 2), np.float32), 1.0)
    saved: list[Matched] = []

    def keep(state: Matched) -> None:
        saved.append(Matched(state.draws, state.chunks.copy(), state.dist.copy()))

    whole = matched_base_chunks(sample, data, samples=5, batch=16, after_draw=keep)
    assert [state.draws for state in saved] == [1, 2, 3, 4, 5]
    assert np.all(np.diff([state.dist.sum() for state in saved]) <= 0)  # nearer or equal after every draw
    for state in saved:
        resumed = matched_base_chunks(sample, data, samples=5, batch=16, start=state)
        np.testing.assert_array_equal(resumed, whole)
    with pytest.raises(ValueError, match="start"):
        matched_base_chunks(sample, data, samples=2, batch=16, start=saved[-1])
