"""The action-space contract: robot units on the wire, the model's space inside, the prefix
re-anchored at the new observation's state."""

import jax.numpy as jnp
import numpy as np
import pytest

from rtc.action_space import EPS, ActionSpace, ActionSpacePolicy

from .runtime.fakes import CountingPolicy

# two joints relative to state entries 2 and 0, a gripper absolute
SPACE = ActionSpace.mean_std([0.5, -1.0, 0.2], [2.0, 0.5, 1.0], state_index=(2, 0, None))


def test_the_normalisations_are_openpis_formulas():
    state = np.array([3.0, 9.0, 1.0])
    chunk = np.array([[5.0, 4.0, 0.7]])
    # joint 0 relative to state[2] = 1, joint 1 to state[0] = 3, the gripper absolute
    want = [(5.0 - 1.0 - 0.5) / (2.0 + EPS), (4.0 - 3.0 + 1.0) / (0.5 + EPS), (0.7 - 0.2) / (1.0 + EPS)]
    np.testing.assert_allclose(SPACE.to_model(chunk, state)[0], want, rtol=1e-12)
    q = ActionSpace.quantile([-1.0], [3.0])
    x = np.array([[[2.5]]])
    np.testing.assert_allclose(q.to_model(x, None), 2 * (2.5 + 1.0) / (4.0 + EPS) - 1, rtol=1e-12)


@pytest.mark.parametrize("xp", [np, jnp])
def test_to_robot_inverts_to_model_for_any_state(xp):
    rng = np.random.default_rng(0)
    chunk, state = xp.asarray(rng.normal(size=(4, 8, 3))), xp.asarray(rng.normal(size=(4, 3)))
    back = SPACE.to_robot(SPACE.to_model(chunk, state, xp=xp), state, xp=xp)
    np.testing.assert_allclose(np.asarray(back), np.asarray(chunk), atol=1e-5 * float(np.max(np.abs(chunk))))


def test_the_prefix_is_re_anchored_at_the_new_state():
    """The previous chunk's rest, converted with the new observation's state, is what the robot
    executes once the new chunk is read back at that state; converted with the old state it is
    off by how far the robot moved, on the relative dimensions only."""
    old, new = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.0, -0.2])
    rest = np.array([[1.0, 2.0, 0.9], [1.1, 2.1, 0.9]])
    np.testing.assert_allclose(SPACE.to_robot(SPACE.to_model(rest, new), new), rest, atol=1e-12)
    stale = SPACE.to_robot(SPACE.to_model(rest, old), new) - rest
    np.testing.assert_allclose(stale, [[-0.2, 0.3, 0.0]] * 2, atol=1e-12)


def test_a_wrapped_policy_guides_in_the_models_space_and_answers_in_robot_units():
    inner = CountingPolicy(horizon=4, action_dim=3)
    policy = ActionSpacePolicy(inner, SPACE, state_of=lambda obs: obs[:3])  # the state's entries of the obs
    obs = np.array([0.3, 0.0, -0.2, 7.0], np.float32)
    prev = np.ones((4, 3), np.float32)
    chunk = policy.infer(obs, prev, 1, 2)
    _, seen_prev, d, s = inner.calls[0]
    np.testing.assert_allclose(seen_prev, SPACE.to_model(prev, obs[:3]), rtol=1e-6)
    np.testing.assert_allclose(chunk, SPACE.to_robot(inner.chunk(0), obs[:3]), rtol=1e-6)
    assert (d, s) == (1, 2) and policy.horizon == 4
    assert policy.infer(obs, None, 0, 4).shape == (4, 3) and inner.calls[1][1] is None


class _Batched(CountingPolicy):
    """Answers a batch as its rows one by one would, and counts the batched calls."""

    batches = 0

    def infer_batch(self, obs, prev_chunks, delays, horizons):
        self.batches += 1
        prevs = prev_chunks or [None] * len(obs)
        return np.stack([self.infer(*row) for row in zip(obs, prevs, delays, horizons, strict=True)])


@pytest.mark.parametrize("inner_cls", [_Batched, CountingPolicy])
def test_a_batch_is_converted_row_by_row_with_each_requests_own_state(inner_cls):
    """The server batches concurrent requests through ``infer_batch``: each row enters and leaves
    the model's space at its own observation's state (passing the wrapped policy's batch call
    through would answer in the model's space)."""
    batched = ActionSpacePolicy(inner_cls(horizon=4, action_dim=3), SPACE, state_of=lambda obs: obs[:3])
    single = ActionSpacePolicy(inner_cls(horizon=4, action_dim=3), SPACE, state_of=lambda obs: obs[:3])
    obs = [np.array([0.3, 0.0, -0.2, 7.0]), np.array([-1.0, 2.0, 0.5, 0.0])]
    prevs = [np.ones((4, 3)), np.full((4, 3), 2.0)]
    chunks = batched.infer_batch(obs, prevs, [1, 1], [2, 2])
    expected = [single.infer(o, p, 1, 2) for o, p in zip(obs, prevs, strict=True)]
    np.testing.assert_allclose(chunks, expected, rtol=1e-6)
    for (_, seen, _, _), o, p in zip(batched.policy.calls, obs, prevs, strict=True):
        np.testing.assert_allclose(seen, SPACE.to_model(p, o[:3]), rtol=1e-6)
    assert getattr(batched.policy, "batches", 1) == 1
    assert batched.infer_batch(obs, None, [0, 0], [4, 4]).shape == (2, 4, 3)


def test_a2c2s_head_corrects_robot_units_on_the_robots_side():
    """The head runs in get_action on what the policy answered, after the wrapper's conversion:
    its base action and so its residual are in robot units (the A2C2 guide says so)."""
    import time

    from rtc.runtime import RealTimeController

    seen = []

    def corrector(obs, base, index, delay):
        seen.append((base.copy(), index))
        return base

    inner = CountingPolicy(horizon=4, action_dim=3)
    policy = ActionSpacePolicy(inner, SPACE, state_of=lambda obs: obs[:3])
    obs = np.array([0.3, 0.0, -0.2, 7.0])
    with RealTimeController(policy, method="a2c2", dt=0.002, min_execution_horizon=2, corrector=corrector) as ctrl:
        for _ in range(3):
            ctrl.get_action(obs)
            time.sleep(0.003)
    first = ctrl.steps[0]
    robot_chunk = SPACE.to_robot(inner.chunk(first.chunk_id), obs[:3])
    np.testing.assert_allclose(seen[0][0], robot_chunk[first.index], rtol=1e-6)
    assert not np.allclose(seen[0][0], inner.chunk(first.chunk_id)[first.index])  # not the model's units


def test_a_space_fitted_on_demonstrations_normalises_them_relative_to_their_own_states():
    rng = np.random.default_rng(0)
    states = rng.normal(size=(200, 3))
    chunks = states[:, None, [2, 0]] * [1.0, 0.0] + rng.normal(2.0, 3.0, (200, 4, 2))  # dim 0 follows state 2
    space = ActionSpace.fit(chunks, states, (2, None))
    model = space.to_model(chunks, states)
    np.testing.assert_allclose(model.mean(axis=(0, 1)), 0.0, atol=1e-9)
    np.testing.assert_allclose(model.std(axis=(0, 1)), 1.0, atol=1e-5)
    rel = chunks[..., 0] - states[:, None, 2]
    np.testing.assert_allclose([space.shift[0], space.scale[0]], [rel.mean(), rel.std() + EPS])
    absolute = ActionSpace.fit(chunks)
    np.testing.assert_allclose(absolute.shift, chunks.mean(axis=(0, 1)))
    with pytest.raises(ValueError, match="fitted from the states"):
        ActionSpace.fit(chunks, None, (2, None))


def test_bad_action_spaces_are_refused_by_name():
    with pytest.raises(ValueError, match="scale finite and > 0"):
        ActionSpace((0.0,), (0.0,))
    with pytest.raises(ValueError, match="must each have action_dim = 2 entries"):
        ActionSpace((0.0, 0.0), (1.0,))
    with pytest.raises(ValueError, match="needs state_of"):
        ActionSpacePolicy(CountingPolicy(action_dim=3), SPACE)
    with pytest.raises(ValueError, match="action_space has 3 dimensions, the policy 2"):
        ActionSpacePolicy(CountingPolicy(action_dim=2), SPACE, state_of=lambda o: o)
