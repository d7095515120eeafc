"""Dynamic batching: concurrent requests share one sampler call and each gets its own reply."""

import threading

import jax.numpy as jnp
import numpy as np
import pytest

from rtc.action_space import ActionSpace
from rtc.serving import RemotePolicy
from rtc.serving.policies import ServedModel, as_served
from rtc.serving.server import ServerConfig
from rtc.serving.spec import ArraySpec

H, A = 8, 2


def lands_on_the_phase(obs, x_t, t):
    """Euler on this field ends exactly at ``obs * ones`` whatever the noise: replies say whose they are."""
    target = jnp.broadcast_to(jnp.asarray(obs, jnp.float32)[:, None, None], x_t.shape)
    return (target - x_t) / (1.0 - t)[:, None, None]


def _clients(port, n, method, prev=None, failing=()):
    """n clients at once, 3 requests each; ``failing``: those whose requests are expected to fail."""
    replies, errors = {}, []
    start = threading.Barrier(n)

    def client(k):
        try:
            policy = RemotePolicy(f"ws://127.0.0.1:{port}", method=method)
            start.wait()
            try:
                out = [policy.infer(np.float32(k), prev, 2, 3) for _ in range(3)]
                replies[k] = (out, [t.server for t in policy.timings])
            finally:
                policy.close()
        except Exception as exc:
            errors.append((k, exc))

    threads = [threading.Thread(target=client, args=(k,), daemon=True) for k in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert sorted(k for k, _ in errors) == sorted(failing), errors
    return replies


def test_concurrent_requests_are_batched_and_scattered_back_in_order():
    served = ServedModel(lands_on_the_phase, H, A, ArraySpec(()), "phase")
    config = ServerConfig(port=0, max_batch=8, batch_window_ms=50, default_method="naive")
    with as_served(served, "test").server(config) as server:
        assert server.metadata()["batching"] == {"max_batch": 8, "batch_window_ms": 50}
        replies = _clients(server.port, 6, "naive")
        for k, (chunks, timings) in replies.items():
            for chunk in chunks:
                np.testing.assert_allclose(chunk, np.full((H, A), float(k)), atol=1e-5)
            assert all(t["batch_wait_ms"] <= t["queue_ms"] + 1e-6 for t in timings)
        sizes = [t["batch_size"] for _, timings in replies.values() for t in timings]
        assert max(sizes) > 1 and max(sizes) <= 8
        guided = _clients(server.port, 4, "rtc", prev=np.zeros((H, A), np.float32))
        assert max(t["batch_size"] for _, timings in guided.values() for t in timings) > 1
        assert all(np.all(np.isfinite(c)) for chunks, _ in guided.values() for c in chunks)


def test_without_batching_every_call_is_alone():
    served = ServedModel(lands_on_the_phase, H, A, ArraySpec(()), "phase")
    with as_served(served, "test").server(ServerConfig(port=0, default_method="naive")) as server:
        replies = _clients(server.port, 3, "naive")
    assert {t["batch_size"] for _, timings in replies.values() for t in timings} == {1}


def test_a_batch_in_an_action_space_answers_each_robot_in_robot_units():
    """Batched requests to a policy in its own action space are converted like single ones."""
    space = ActionSpace(shift=(1.0, -1.0), scale=(2.0, 0.5))
    served = ServedModel(lands_on_the_phase, H, A, ArraySpec(()), "phase", action_space=space)
    config = ServerConfig(port=0, max_batch=8, batch_window_ms=50, default_method="naive")
    with as_served(served, "test").server(config) as server:
        replies = _clients(server.port, 6, "naive")
    for k, (chunks, _) in replies.items():
        for chunk in chunks:
            np.testing.assert_allclose(chunk, np.broadcast_to([2.0 * k + 1.0, 0.5 * k - 1.0], (H, A)), atol=1e-4)
    assert max(t["batch_size"] for _, timings in replies.values() for t in timings) > 1


def test_one_robots_input_that_fails_the_model_fails_only_its_own_requests():
    """A batched call that raises is answered one request at a time: the robot whose observation
    the model cannot take gets an error, every other robot in the batch its chunk."""

    def state_of(obs):
        if float(obs) == 3.0:
            raise ValueError("this robot's state cannot be read")
        return np.zeros(1)

    space = ActionSpace(shift=(0.0, 0.0), scale=(1.0, 1.0))
    served = ServedModel(lands_on_the_phase, H, A, ArraySpec(()), "phase", action_space=space, state_of=state_of)
    config = ServerConfig(port=0, max_batch=8, batch_window_ms=50, default_method="naive")
    with as_served(served, "test").server(config) as server:
        replies = _clients(server.port, 6, "naive", failing=[3])
    assert sorted(replies) == [0, 1, 2, 4, 5]
    for k, (chunks, _) in replies.items():
        np.testing.assert_allclose(chunks[0], np.full((H, A), float(k)), atol=1e-5)
    assert max(t["batch_size"] for _, timings in replies.values() for t in timings) > 1


@pytest.mark.parametrize(
    ("kwargs", "match"), [({"max_batch": 0}, "max_batch must be >= 1"), ({"batch_window_ms": -1}, "batch_window_ms")]
)
def test_bad_batching_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ServerConfig(**kwargs)
