"""The JAX engine reproduces the runtime's simulated clock exactly, and its statistics are right."""

import flax.nnx as nnx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtc.action_space import ActionSpace, ActionSpacePolicy
from rtc.bench.engine import make_rollout_fn, shift_chunk
from rtc.jax import sample_chunk
from rtc.methods import METHODS, get_method
from rtc.models import FlowMixer, MixerConfig, as_velocity_fn
from rtc.models.correction import CorrectionConfig, CorrectionHead, as_correction_fn, correct
from rtc.runtime import simulate
from rtc.runtime.forecast import forecaster
from rtc.tasks import Obstacle
from rtc.testing import chunk_atol, perturb
from rtc.timeline import first_start, inference_interval

pytestmark = pytest.mark.heavy  # minutes of CPU: collected first, see tests/conftest.py

H = 8
TASK = Obstacle(max_steps=30)


@pytest.fixture(scope="module")
def policy():
    model = FlowMixer(TASK.obs_dim, TASK.action_dim, MixerConfig(32, 64, 16, 2, H), rngs=nnx.Rngs(0))
    apply, params = as_velocity_fn(model)
    return apply, perturb(params, seed=1, scale=0.3)


class EngineNoisePolicy:
    """A runtime policy that draws the engine's noise: inference at step t uses fold_in(k_policy, t)."""

    def __init__(self, apply, params, k_policy, every, method):
        self.horizon, self.action_dim = H, TASK.action_dim
        self.apply, self.params, self.k_policy, self.every = apply, params, k_policy, every
        self.spec, self.calls = get_method(method), 0
        self.first = first_start(self.spec.dense, every)  # the engine's first inference after step 0

    def infer(self, obs, prev, d, s):
        t = 0 if self.calls == 0 else self.first + (self.calls - 1) * self.every
        self.calls += 1
        field = lambda o, x, tt: self.apply(self.params, o, x, tt)  # noqa: E731
        key = jax.random.fold_in(self.k_policy, t)
        prev = None if prev is None else jnp.asarray(prev)[None]
        shape = (1, H, self.action_dim)
        # the engine's own s for the guidance mask: every s steps (te_dense: every max(d, 1))
        obs = jnp.asarray(obs)[None]
        chunk = sample_chunk(
            self.spec, field, obs, key, prev, d, self.every, 5, shape, bid_samples=4, weak_velocity_fn=field
        )
        return np.asarray(chunk[0])


def engine_world(key):
    """The engine's first observation, its world stepped with the engine's keys
    (``env_step(action) -> obs``), and its policy key, for the runtime's simulated clock."""
    k_reset, k_policy, k_env = jax.random.split(key, 3)
    state, obs = TASK.reset(jax.random.split(k_reset, 1)[0])
    box = {"state": state, "t": 0}

    def env_step(action):
        k = jax.random.split(jax.random.fold_in(k_env, box["t"]), 1)[0]
        box["state"], o, _, _ = TASK.step(k, box["state"], jnp.asarray(action))
        box["t"] += 1
        return np.asarray(o)

    return obs, env_step, k_policy


# every method, and the corner cases of the schedule: d = 0, d = s, s = H - d
CASES = [(m, 2, 3) for m in METHODS] + [("rtc", 0, 1), ("hard", 3, 4), ("rtc", 3, 5), ("te_dense", 0, 1)]


@pytest.fixture(scope="module")
def head():
    """A correction head with non-zero weights (an untrained one adds exactly nothing)."""
    return perturb_head(CorrectionHead(TASK.obs_dim, TASK.action_dim, H, CorrectionConfig(16, 1), rngs=nnx.Rngs(3)))


def perturb_head(h: CorrectionHead) -> CorrectionHead:
    nnx.update(h, perturb(nnx.state(h, nnx.Param), seed=4, scale=0.3))  # weights only, not the obs statistics
    return h


@pytest.mark.slow
@pytest.mark.parametrize(("method", "d", "s"), CASES)
def test_engine_matches_runtime_simulated_clock(policy, head, method, d, s):
    apply, params = policy
    key = jax.random.key(42)
    corrected = get_method(method).corrected
    head_apply, head_params = as_correction_fn(head)
    fn = make_rollout_fn(
        TASK, apply, method, H, TASK.action_dim, 1, bid_samples=4, record_actions=True, correction=head_apply
    )
    _, actions, running = fn(params, params, key, d, s, 5.0, 5, head_params if corrected else None)
    engine_actions = np.asarray(actions[:, 0])[np.asarray(running[:, 0])]

    obs, env_step, k_policy = engine_world(key)

    every = int(inference_interval(get_method(method).dense, d, s))
    rt_policy = EngineNoisePolicy(apply, params, k_policy, every, method)
    # the head through XLA as in the engine (the NumPy corrector equals it to float precision:
    # tests/models/test_correction.py), so that the closed loop compares the protocol, not two float paths
    jitted = jax.jit(lambda o, a, k, dd: correct(head_apply, head_params, jnp.ravel(o), a, k, dd))
    fix = (lambda o, a, k, dd: np.asarray(jitted(jnp.asarray(o), a, k, dd))) if corrected else None
    forecast = forecaster(TASK) if get_method(method).forecasts else None  # VLASH: the runtime's own roll-forward
    run = simulate(
        rt_policy, method, np.asarray(obs), env_step, len(engine_actions), d, s, corrector=fix, forecaster=forecast
    )
    # same executed actions up to float32 rounding (one is compiled batched, the other per call); a
    # corrected method feeds every action's rounding back through the head and the world at every
    # step, so its tolerance grows with the steps and the actions' size (rtc.testing.chunk_atol)
    atol = chunk_atol(engine_actions, len(engine_actions), per_step=1e-5) if corrected else 1e-4
    np.testing.assert_allclose(run.actions, engine_actions, rtol=1e-4, atol=atol)
    assert len(engine_actions) >= 10


@pytest.mark.slow
def test_engine_statistics_are_consistent(policy):
    apply, params = policy
    fn = make_rollout_fn(TASK, apply, "synchronous", H, TASK.action_dim, 8, record_actions=True)
    stats, actions, running = fn(params, params, jax.random.key(0), 2, 3, 5.0, 5)
    n_steps = np.asarray(running).sum(0)
    # synchronous: 2 pause periods per inference after the first (every 3 executed actions)
    inferences = (n_steps - 1) // 3
    np.testing.assert_allclose(np.asarray(stats.pauses), 2 * inferences)
    np.testing.assert_allclose(np.asarray(stats.elapsed), n_steps + 2 * inferences)
    a = np.asarray(actions[:, 0])[np.asarray(running[:, 0])]
    vel = np.linalg.norm(np.diff(a, axis=0), axis=-1)
    acc = np.linalg.norm(np.diff(a, n=2, axis=0), axis=-1)
    assert float(stats.vel_max[0]) == pytest.approx(vel.max(), rel=1e-5)
    assert float(stats.acc_rms[0]) == pytest.approx(np.sqrt(np.mean(acc**2)), rel=1e-5)


def test_shift_chunk_pads_with_last_action():
    chunk = jnp.arange(8.0)[None, :, None]
    np.testing.assert_array_equal(shift_chunk(chunk, 3)[0, :, 0], [3, 4, 5, 6, 7, 7, 7, 7])


def test_unknown_method(policy):
    apply, _ = policy
    with pytest.raises(ValueError, match="method must be one of"):
        make_rollout_fn(TASK, apply, "fast", H, 2, 4)


def test_accumulate_counts_only_running_rollouts():
    from rtc.bench.engine import Stats, accumulate
    from rtc.metrics import Smoothness

    z = jnp.zeros(2)
    stats = Stats(Smoothness.init(2, 1, xp=jnp), z, z, z, z, z)
    running, switched = jnp.array([True, False]), jnp.array([True, True])
    out = accumulate(stats, jnp.ones((2, 1)), jnp.int32(1), running, switched, jnp.array([0.5, 9.0]), jnp.float32(2))
    assert out.elapsed.tolist() == [3.0, 0.0] and out.pauses.tolist() == [2.0, 0.0]
    assert out.jump_max.tolist() == [0.5, 0.0] and out.jump_count.tolist() == [1.0, 0.0]


class ShortEpisodes:
    """Every episode ends by step 5 of 20 (on its own step 3, 4 or 5, drawn at reset); each call
    of ``step`` is counted through a host callback, so a test can see whether the physics ran."""

    name, obs_dim, action_dim, max_steps, action_noise = "short", TASK.obs_dim, TASK.action_dim, 20, 0.0

    def __init__(self):
        self.calls = 0

    def _count(self, _):
        self.calls += 1

    def reset(self, key):
        life = 3 + jax.random.randint(key, (), 0, 3)
        return (jnp.int32(0), life), jnp.zeros(self.obs_dim)

    def step(self, key, state, action):
        jax.debug.callback(self._count, action)
        t, life = state
        t = t + 1
        return (t, life), jnp.full(self.obs_dim, jnp.sum(action)), t >= life, action[0] > 0

    def expert(self, key, state):
        return jnp.zeros(self.action_dim)


@pytest.mark.slow
def test_engine_skips_the_steps_after_every_rollout_has_ended(policy):
    apply, params = policy
    results, calls = {}, {}
    for skip in (True, False):
        task = ShortEpisodes()
        fn = make_rollout_fn(task, apply, "rtc", H, task.action_dim, 4, skip_finished=skip)
        results[skip] = jax.block_until_ready(fn(params, params, jax.random.key(3), 1, 2, 5.0, 5))
        calls[skip] = task.calls
    for name, value in results[True]._asdict().items():
        np.testing.assert_array_equal(value, getattr(results[False], name), err_msg=name)
    per_step = calls[False] / ShortEpisodes.max_steps
    assert per_step >= 1
    assert calls[True] == per_step * int(np.max(results[True].elapsed)) < calls[False]


class UnevenEpisodes(ShortEpisodes):
    """One rollout in eight lives to step 40 of 48, the others end by step 5: most of a batch
    has ended long before its last rollout, as on Kinetix."""

    max_steps = 48

    def reset(self, key):
        k_long, k_life = jax.random.split(key)
        life = jnp.where(jax.random.uniform(k_long) < 0.125, 40, 3 + jax.random.randint(k_life, (), 0, 3))
        return (jnp.int32(0), life), jnp.zeros(self.obs_dim)


@pytest.mark.slow
def test_a_compacted_run_has_the_whole_batchs_statistics_and_steps_fewer_rollouts(policy):
    """Dropping finished rollouts from the batch changes no rollout's result (each keeps its own
    noise and keys) and steps only the rollouts still running, halving the batch as they end."""
    apply, params = policy
    for method in ("rtc", "bid", "synchronous"):
        results, calls = {}, {}
        for compact in (False, True):
            task = UnevenEpisodes()
            fn = make_rollout_fn(task, apply, method, H, task.action_dim, 64, bid_samples=4, compact=compact)
            results[compact] = jax.block_until_ready(fn(params, params, jax.random.key(5), 1, 2, 5.0, 5))
            calls[compact] = task.calls
        whole, compacted = results[False], results[True]
        assert 0 < int(np.sum(whole.elapsed >= 40)) < 16  # a few long episodes: the batch can shrink
        np.testing.assert_array_equal(compacted.success, whole.success, err_msg=method)
        np.testing.assert_array_equal(compacted.elapsed, whole.elapsed, err_msg=method)
        for name in ("vel_rms", "acc_max", "jerk_rms", "jump_max", "jump_mean"):
            # summed over up to 40 control steps of 5 flow steps each: float rounding, not bits
            # (XLA may pick other matmul kernels for 16 rows than for 64)
            value, expected = getattr(compacted, name), getattr(whole, name)
            np.testing.assert_allclose(value, expected, atol=chunk_atol(expected, 40 * 5), err_msg=name)
        # the whole batch steps 64 rollouts to the longest episode's end; the compacted one 64 for
        # the first segment, then at most 16 (the smallest batch), so well under half
        assert calls[True] < calls[False] / 2, (method, calls)


def test_compact_refuses_what_it_cannot_do(policy):
    apply, _ = policy
    with pytest.raises(ValueError, match="compact needs"):
        make_rollout_fn(TASK, apply, "rtc", H, TASK.action_dim, 4, record_actions=True, compact=True)


def test_the_mask_horizon_decouples_the_soft_region_from_the_execution_horizon(policy):
    """``mask_horizon = s`` is the paper's coupling (the default), exactly; ``mask_horizon = H - d``
    leaves no soft region, so RTC's exponential mask is the hard mask: ``hard``'s actions, exactly;
    anything between executes other actions (the pull of the overlap changes the chunks)."""
    apply, params = policy
    d, s = 1, 1  # s >= d: the engine executes max(d, s) per chunk otherwise

    def actions(method: str, mask_horizon=None) -> np.ndarray:
        fn = make_rollout_fn(TASK, apply, method, H, TASK.action_dim, 4, record_actions=True)
        return np.asarray(fn(params, params, jax.random.key(7), d, s, 5.0, 5, None, mask_horizon)[1])

    paper = actions("rtc")
    np.testing.assert_array_equal(actions("rtc", s), paper)
    np.testing.assert_array_equal(actions("rtc", H - d), actions("hard"))
    assert not np.array_equal(actions("rtc", H - d - 2), paper)


@pytest.mark.slow
def test_a_corrected_method_with_an_untrained_head_is_its_base_method(policy):
    """A2C2's head starts at zero: a2c2 executes exactly naive's actions, rtc_a2c2 exactly rtc's."""
    apply, params = policy
    head_apply, head_params = as_correction_fn(
        CorrectionHead(TASK.obs_dim, TASK.action_dim, H, CorrectionConfig(16, 1), rngs=nnx.Rngs(0))
    )
    for corrected, base in (("a2c2", "naive"), ("rtc_a2c2", "rtc")):
        runs = []
        for method in (corrected, base):
            fn = make_rollout_fn(TASK, apply, method, H, TASK.action_dim, 4, record_actions=True, correction=head_apply)
            runs.append(np.asarray(fn(params, params, jax.random.key(7), 2, 3, 5.0, 5, head_params)[1]))
        np.testing.assert_array_equal(*runs)
    with pytest.raises(ValueError, match="needs correction"):
        make_rollout_fn(TASK, apply, "a2c2", H, TASK.action_dim, 4)


def test_vlash_on_a_task_without_a_robot_model_is_refused_by_name(policy):
    class Level:  # a Kinetix level has no robot model: its physics engine moves everything
        name, obs_dim, action_dim, max_steps = "kinetix-level", 4, 2, 10

    with pytest.raises(ValueError, match="task 'kinetix-level' has no robot model"):
        make_rollout_fn(Level(), policy[0], "vlash", H, 2, 1)


SPACE = ActionSpace.mean_std([0.1, -0.2], [0.7, 1.3], state_index=(0, 1))  # forces relative to the velocity


def _velocity(obs):
    return obs[2:4]


@pytest.mark.slow
def test_an_action_space_in_the_engine_is_the_runtimes_wrapped_policy(policy):
    """The policy samples in a relative, normalised space; the engine converts the prefix at the
    new observation's state and the chunk back, as ``ActionSpacePolicy`` does on the runtime's
    simulated clock: the same executed actions."""
    apply, params = policy
    key, d, s = jax.random.key(7), 2, 3
    fn = make_rollout_fn(TASK, apply, "rtc", H, 2, 1, record_actions=True, action_space=SPACE, state_of=_velocity)
    _, actions, running = fn(params, params, key, d, s, 5.0, 5)
    engine_actions = np.asarray(actions[:, 0])[np.asarray(running[:, 0])]
    obs, env_step, k_policy = engine_world(key)

    wrapped = ActionSpacePolicy(EngineNoisePolicy(apply, params, k_policy, s, "rtc"), SPACE, _velocity)
    run = simulate(wrapped, "rtc", np.asarray(obs), env_step, len(engine_actions), d, s)
    # the conversion feeds each chunk's rounding back through the world's velocity into the next
    # (float64 in the wrapper, float32 in the engine): a tolerance growing with the steps
    atol = chunk_atol(engine_actions, len(engine_actions), per_step=1e-5)
    np.testing.assert_allclose(run.actions, engine_actions, rtol=1e-4, atol=atol)
    other = {
        a: np.asarray(
            make_rollout_fn(
                TASK, apply, "rtc", H, 2, 1, record_actions=True, action_space=SPACE, state_of=_velocity, anchor=a
            )(params, params, key, d, s, 5.0, 5)[1][:, 0]
        )
        for a in ("old", "none")
    }
    assert all(not np.allclose(o[: len(engine_actions)], engine_actions, atol=1e-3) for o in other.values())
    with pytest.raises(ValueError, match="anchor must be 'new', 'old' or 'none'"):
        make_rollout_fn(TASK, apply, "rtc", H, 2, 1, action_space=SPACE, state_of=_velocity, anchor="start")
