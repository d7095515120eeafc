"""Episode outcomes: how first episodes end, counted by hand and on a real level."""

import jax
import numpy as np
import pytest

from rtc.kinetix.env import MAX_STEPS
from rtc.kinetix.outcomes import EpisodeOutcomes, classify

from .test_env import LEVELS_DIR

pytestmark = pytest.mark.heavy  # minutes of CPU: collected first, see tests/conftest.py


def test_classify_counts_solved_died_and_timed_out_by_hand():
    end_step = np.array([MAX_STEPS, 40, 100, 1])
    solved = np.array([False, False, True, False])
    first = np.array([4.0, 4.0, 4.0, -1.0])  # the last episode ended on its first step
    closest = np.array([1.0, 3.0, 0.5, np.inf])
    o = classify(end_step, solved, first, closest)
    assert (o.solved, o.died, o.timed_out) == (0.25, 0.5, 0.25)
    assert o.start_distance == pytest.approx(3.0) and o.closest == pytest.approx(1.125)
    assert o.approach == pytest.approx(1 - 1.125 / 3.0)
    # a goal reached on the last step counts as solved, not as a time-out
    assert classify(np.array([MAX_STEPS]), np.array([True]), np.array([2.0]), np.array([1.0])).solved == 1.0
    assert np.isnan(EpisodeOutcomes(0, 0, 1, 0.0, 0.0).approach)


@pytest.mark.slow
@pytest.mark.skipif(not LEVELS_DIR.is_dir(), reason=f"level files not at {LEVELS_DIR}")
def test_the_shipped_expert_solves_where_random_actions_do_not_with_one_compilation():
    pytest.importorskip("kinetix")
    from rtc.kinetix import shipped
    from rtc.kinetix.env import KinetixTask, load_level
    from rtc.kinetix.levels import level_path
    from rtc.kinetix.outcomes import OutcomeProbe

    task = KinetixTask("hard_lunar_lander", LEVELS_DIR)
    params, _ = shipped.load_expert("hard_lunar_lander", level_path("hard_lunar_lander", LEVELS_DIR))
    expert = jax.tree.map(lambda p: p[0], params)
    probe = OutcomeProbe(task, episodes=8)
    key = jax.random.key(0)
    good = probe(task.start, expert, key)
    noise = probe(task.start, probe.zero_actor(expert), key, scale=1.0)
    other = probe(load_level("catapult", LEVELS_DIR), probe.zero_actor(expert), key, scale=1.0)
    assert good.solved >= 7 / 8 and good.approach > 0.5
    assert noise.solved <= 2 / 8 and noise.approach < good.approach
    for o in (good, noise, other):
        assert o.solved + o.died + o.timed_out == pytest.approx(1.0)
    assert other.start_distance != pytest.approx(noise.start_distance)  # catapult's own start state
    assert probe._run._cache_size() == 1  # levels and policies are arguments: one compilation
