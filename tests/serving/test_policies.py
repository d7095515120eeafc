"""``rtc serve --policy module:factory``: a user's model served with every method."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from rtc.models.analytic import obstacle_field
from rtc.runtime import VelocityPolicy
from rtc.serving import RemotePolicy
from rtc.serving.policies import ServedModel, ServeOptions, build_factory, parse_policy_args
from rtc.serving.server import ServerConfig
from rtc.serving.spec import ArraySpec

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "serve_torch_policy.py"


def factory(horizon: int = 16, name: str = "a-test-policy") -> ServedModel:
    """A factory defined in a test module, as a user's would be."""
    return ServedModel(obstacle_field(horizon), horizon, 2, ArraySpec(()), name)


class EchoPolicy:
    """A plain runtime Policy: returns the previous chunk (or zeros)."""

    horizon, action_dim, method = 4, 1, "naive"

    def infer(self, obs, prev_chunk, inference_delay, execution_horizon):
        return np.zeros((4, 1), np.float32) if prev_chunk is None else prev_chunk


def plain_policy() -> EchoPolicy:
    return EchoPolicy()


def test_a_users_factory_is_served_to_openpi_and_remote_policy_clients():
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    served = build_factory(f"{__file__}:factory", **parse_policy_args(["horizon=16", "name=mine"]))
    assert "rtc" in served.methods and "training_time" not in served.methods
    with served.server(ServerConfig(port=0)) as server:
        client = WebsocketClientPolicy(host="127.0.0.1", port=server.port)
        assert client.get_server_metadata()["model"] == "mine"
        plain = client.infer({"state": np.float32(3.0)})
        assert plain["actions"].shape == (16, 2) and plain["method"] == "naive"
        prev = np.asarray(VelocityPolicy(obstacle_field(16), 16, 2, method="naive").infer(np.float32(0.0), None, 0, 16))
        remote = RemotePolicy(f"ws://127.0.0.1:{server.port}", method="rtc")
        local = VelocityPolicy(obstacle_field(16), 16, 2, method="rtc")
        got = remote.infer(np.float32(5.0), prev, 3, 5)
        want = np.asarray(local.infer(np.float32(5.0), prev, 3, 5))  # the server's first rtc draw, same seed
        np.testing.assert_allclose(got, want, atol=1e-5)
        remote.close()


def test_a_plain_policy_is_served_under_its_own_method():
    served = build_factory(f"{__file__}:plain_policy")
    assert served.methods == ("naive",) and served.horizon == 4
    with served.server(ServerConfig(port=0)) as server:
        remote = RemotePolicy(f"ws://127.0.0.1:{server.port}", method="naive")
        assert remote.infer(np.float32(1.0), None, 0, 4).shape == (4, 1)
        remote.close()


def test_the_torch_example_factory_serves_rtc():
    pytest.importorskip("torch")
    served = ServeOptions(policy=f"{EXAMPLE}:factory", policy_arg=("hidden=32", "seed=1")).build()
    assert served.name == "example-torch-mlp-32" and "bid" in served.methods
    with served.server(ServerConfig(port=0)) as server:
        remote = RemotePolicy(f"ws://127.0.0.1:{server.port}", method="rtc")
        prev = np.ones((8, 2), np.float32)
        chunk = remote.infer(np.zeros(3, np.float32), prev, 2, 3)
        assert chunk.shape == (8, 2) and np.all(np.isfinite(chunk))
        remote.close()


@pytest.mark.parametrize(
    ("policy", "kwargs", "match"),
    [
        ("no_such_module_xyz:factory", {}, "cannot import policy module"),
        (f"{__file__}:missing", {}, "has no attribute 'missing'"),
        (f"{__file__}:EXAMPLE", {}, "must name a callable factory"),
        (f"{__file__}:factory", {"colour": "red"}, "cannot be called with"),
        (f"{__file__}:parse_policy_args", {"items": []}, "must return a rtc.serving.ServedModel or a runtime Policy"),
        ("checkpoint", {"path": "/nonexistent/policy.msgpack"}, "does not exist"),
    ],
)
def test_bad_policies_are_refused_by_name(policy, kwargs, match):
    with pytest.raises(ValueError, match=match):
        build_factory(policy, **kwargs)


def test_policy_args_are_typed_and_checked():
    assert parse_policy_args(["a=1", "b=2.5", "c=true", "d=none", "e=x.msgpack"]) == {
        "a": 1,
        "b": 2.5,
        "c": True,
        "d": None,
        "e": "x.msgpack",
    }
    with pytest.raises(ValueError, match="key=value"):
        parse_policy_args(["novalue"])
    with pytest.raises(ValueError, match="--checkpoint is required"):
        ServeOptions(policy="checkpoint").build()
    with pytest.raises(ValueError, match="horizon must be a positive int"):
        ServedModel(obstacle_field(16), 0, 2)


def test_the_methods_allow_list_is_what_the_server_offers_and_warms():
    served = build_factory("obstacle")
    server = served.server(ServerConfig(port=0, methods=("naive",)))
    assert server.methods == ("naive",) and server.config.default_method == "naive"
    with pytest.raises(ValueError, match=r"methods \['training_time'\] cannot be served by this model"):
        served.server(ServerConfig(port=0, methods=("naive", "training_time")))


def test_a_model_serves_the_trained_methods_it_was_trained_for_and_no_other():
    field = lambda obs, x, t: x  # noqa: E731
    base, vlash = ServedModel(field, 8, 2), ServedModel(field, 8, 2, trained_for="vlash")
    assert "vlash" not in base.methods and "training_time" not in base.methods
    assert "vlash" in vlash.methods and "training_time" not in vlash.methods and "rtc" in vlash.methods


def _state_of(obs):
    return np.full(1, obs)  # the scalar observation is the robot state here


def relative_factory() -> ServedModel:
    from rtc.action_space import ActionSpace

    space = ActionSpace.mean_std([0.1, -0.2], [2.0, 0.5], state_index=(None, 0))
    return dataclasses.replace(factory(16), action_space=space, state_of=_state_of)


def test_a_served_action_space_keeps_the_wire_in_robot_units():
    """The robot sends its previous chunk and gets its chunk in robot units; the server converts
    both once, relative to the new observation's state, as a local wrapped policy does."""
    from rtc.action_space import ActionSpacePolicy

    served = build_factory(f"{__file__}:relative_factory")
    prev = np.linspace(-1.0, 1.0, 32, dtype=np.float32).reshape(16, 2)
    with served.server(ServerConfig(port=0, methods=("rtc",))) as server:  # one method to warm up
        remote = RemotePolicy(f"ws://127.0.0.1:{server.port}", method="rtc")
        got = remote.infer(np.float32(0.7), prev, 3, 5)
        remote.close()
    space = relative_factory().action_space
    local = ActionSpacePolicy(VelocityPolicy(obstacle_field(16), 16, 2, method="rtc"), space, _state_of)
    np.testing.assert_allclose(got, local.infer(np.float32(0.7), prev, 3, 5), atol=1e-5)
    with pytest.raises(ValueError, match="relative action_space needs state_of"):
        dataclasses.replace(factory(16), action_space=space)


def test_the_unmodified_openpi_client_gets_robot_units_from_a_relative_policy():
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    from rtc.action_space import ActionSpacePolicy

    served = build_factory(f"{__file__}:relative_factory")
    with served.server(ServerConfig(port=0, methods=("naive",), default_method="naive")) as server:
        got = WebsocketClientPolicy(host="127.0.0.1", port=server.port).infer({"state": np.float32(0.7)})["actions"]
    space = relative_factory().action_space
    local = ActionSpacePolicy(VelocityPolicy(obstacle_field(16), 16, 2, method="naive"), space, _state_of)
    np.testing.assert_allclose(got, local.infer(np.float32(0.7), None, 0, 16), atol=1e-5)
