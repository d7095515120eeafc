"""Server and client over loopback: RTC fields, openpi-client compatibility, errors, many clients."""

import json
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
from websockets.sync.client import connect

from rtc.runtime import RealTimeController
from rtc.serving import RemoteDropped, RemotePolicy, RemoteTimeout, timing_table, wire
from rtc.serving.policies import build_factory
from rtc.serving.server import PolicyServer, ServerConfig
from rtc.serving.spec import ArraySpec

H, A = 16, 2


def _server(**kw):
    return build_factory("obstacle").server(ServerConfig(port=0, **kw)).start()


@pytest.fixture(scope="module")
def server():
    srv = _server()
    yield srv
    srv.stop()


# The first reply includes the server's JIT compile of the policy (seconds on an idle core, more
# on a loaded CI machine): these tests check what comes back, not how soon.
FIRST_REPLY_TIMEOUT_S = 120.0


def _url(srv):
    return f"ws://127.0.0.1:{srv.port}"


def test_wire_round_trip_and_refusals():
    msg = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.int64(3), "c": [1, "x"], "d": np.zeros((0, 2))}
    back = wire.unpackb(wire.packb(msg))
    np.testing.assert_array_equal(back["a"], msg["a"])
    assert back["a"].dtype == np.float32 and back["b"] == 3 and back["c"] == [1, "x"] and back["d"].shape == (0, 2)
    with pytest.raises(wire.WireError, match="unsupported dtype"):
        wire.packb({"x": np.array([object()])})
    with pytest.raises(wire.WireError, match="malformed"):
        wire.unpackb(b"\xc1\xff\x00")


def test_remote_rtc_continues_the_previous_chunk(server):
    policy = RemotePolicy(_url(server), request_timeout_s=FIRST_REPLY_TIMEOUT_S)
    assert (policy.horizon, policy.action_dim) == (H, A)
    first = policy.infer(np.float32(4.0), None, 0, H)
    assert first.shape == (H, A)
    prev = np.concatenate([first[5:], np.repeat(first[-1:], 5, axis=0)])
    chunk = policy.infer(np.float32(9.0), prev, 3, 5)
    assert np.linalg.norm(chunk[:3] - prev[:3], axis=-1).mean() < 0.2  # frozen prefix honoured
    t = policy.timings[-1]
    assert t.round_trip_ms >= t.server["infer_ms"] > 0
    assert "Model" in timing_table(policy.timings)
    policy.close()


def test_round_trip_equals_in_process_for_the_same_noise():
    """A fresh server and a fresh in-process policy draw the same noise: the chunks must agree."""
    from rtc.models.analytic import obstacle_field
    from rtc.runtime.policy import VelocityPolicy

    with _server() as srv:
        remote = RemotePolicy(_url(srv), method="rtc", request_timeout_s=FIRST_REPLY_TIMEOUT_S)
        got_plain = remote.infer(np.float32(4.0), None, 0, H)
        prev = np.concatenate([got_plain[5:], np.repeat(got_plain[-1:], 5, axis=0)])
        got_rtc = remote.infer(np.float32(9.0), prev, 3, 5)
        remote.close()
    field = obstacle_field(16)
    want_plain = VelocityPolicy(field, H, A, method="naive").infer(np.float32(4.0), None, 0, H)
    want_rtc = VelocityPolicy(field, H, A, method="rtc").infer(np.float32(9.0), prev, 3, 5)
    np.testing.assert_allclose(got_plain, want_plain, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(got_rtc, want_rtc, rtol=1e-6, atol=1e-6)
    assert not np.allclose(
        got_rtc, VelocityPolicy(field, H, A, method="naive", seed=1).infer(np.float32(9.0), None, 0, H)
    )


def test_unmodified_openpi_client_gets_plain_chunks(server):
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    client = WebsocketClientPolicy(host="127.0.0.1", port=server.port)
    meta = client.get_server_metadata()
    assert meta["horizon"] == H and "rtc" in meta["methods"]
    out = client.infer({"state": np.float32(2.0)})
    assert out["actions"].shape == (H, A) and out["method"] == "naive"


def _nested(depth):
    tree = np.float32(1.0)
    for _ in range(depth):
        tree = {"x": tree}
    return tree


_RTC = {"prev_chunk": np.zeros((H, A), np.float32), "inference_delay": 1, "execution_horizon": 4}
_BAD = [  # (request, what the error text must say); each once dropped the connection or leaked internals
    ({"state": np.float32(1.0), "rtc": _RTC | {"inference_delay": "abc"}}, "inference_delay must be an integer"),
    ({"state": np.float32(1.0), "rtc": _RTC | {"inference_delay": 2.5}}, "inference_delay must be an integer"),
    ({"state": np.float32(1.0), "rtc": _RTC | {"execution_horizon": "3"}}, "execution_horizon must be an integer"),
    ({"state": np.float32(1.0), "rtc": _RTC | {"inference_delay": None}}, "inference_delay must be an integer"),
    ({"state": np.float32(1.0), "rtc": _RTC | {"inference_delay": True}}, "inference_delay must be an integer"),
    ({"state": np.float32(1.0), "rtc": _RTC | {"method": "training_time"}}, "what this model can run"),
    ({"state": np.float32("nan")}, "state contains NaN"),  # a NumPy scalar, not a Python float
    ({"state": np.float32(1e30)}, "NaN or inf actions"),  # the reply itself is checked
    ({"state": np.float64(1e300)}, "too large for float32"),
    ({"state": _nested(40)}, r"shape \(\) and dtype float32, got dict"),
    ({"state": "abc"}, r"shape \(\) and dtype float32, got str"),
    ({"state": {}}, "got dict"),
    ({"state": 2**64 - 1}, "integer out of range"),
    ({"state": np.ones(5, np.float32)}, r"got shape \(5,\)"),  # no JAX text leaks
    ({"state": np.array(1.0, ">f8")}, None),  # a big-endian scalar is fine: converted, answered
]


@pytest.mark.parametrize(("request_", "match"), _BAD)
def test_every_failure_gets_a_text_frame_without_internals(server, request_, match):
    if match is None:
        with connect(_url(server)) as ws:
            ws.recv()
            ws.send(wire.packb(request_))
            assert wire.unpackb(ws.recv())["actions"].shape == (H, A)
        return
    _expect_error_frame(server, wire.packb(request_), match)


def test_without_a_spec_the_state_is_still_checked():
    factory = build_factory("obstacle").factory
    with PolicyServer(factory, H, A, "no-spec", ServerConfig(port=0)) as srv:
        assert srv.metadata()["observation_spec"] is None
        _expect_error_frame(srv, wire.packb({"state": _nested(40)}), "nested more than 32 levels")
        _expect_error_frame(srv, wire.packb({"state": {"x": np.float32("inf")}}), "state.x contains NaN")


class _Failing:
    horizon, action_dim, method = H, A, "naive"

    def infer(self, obs, prev_chunk, inference_delay, execution_horizon):
        raise ValueError("Incompatible shapes for broadcasting: shapes=[(1, 1, 5), (1, 16)]")


def test_a_model_fault_is_answered_by_id_and_its_text_stays_in_the_log(caplog):
    with PolicyServer(lambda m: _Failing(), H, A, "failing", ServerConfig(port=0, warmup=False), ArraySpec(())) as srv:
        frame = wire.packb({"state": np.float32(1.0)})
        reply = _expect_error_frame(srv, frame, r"internal error \(id [0-9a-f]{8}\)", still_serves=False)
    assert "Incompatible" not in reply
    error_id = reply.split("(id ")[1][:8]
    assert any(error_id in r.getMessage() and r.exc_info for r in caplog.records)


def test_metadata_states_the_observation_spec_and_the_methods(server):
    meta = RemotePolicy(_url(server)).metadata
    assert meta["observation_spec"] == {"shape": [], "dtype": "float32"}
    assert "training_time" not in meta["methods"] and "rtc" in meta["methods"]


def test_the_wire_refuses_what_it_cannot_decode_safely():
    complex_scalar = {b"__npgeneric__": True, b"data": 1.0, b"dtype": np.dtype(np.complex64).str}
    with pytest.raises(wire.WireError, match="unsupported dtype"):
        wire.unpackb(wire.msgpack.packb({"state": complex_scalar}))
    not_an_array = {b"__ndarray__": False, b"data": b"\x00" * 4, b"dtype": "<f4", b"shape": [1]}
    assert isinstance(wire.unpackb(wire.msgpack.packb(not_an_array)), dict)
    wrong_size = {b"__ndarray__": True, b"data": b"\x00" * 3, b"dtype": "<f4", b"shape": [1]}
    with pytest.raises(wire.WireError, match="malformed array"):
        wire.unpackb(wire.msgpack.packb(wrong_size))
    with pytest.raises(wire.WireError, match="bad dtype"):
        wire.unpackb(wire.msgpack.packb({b"__ndarray__": True, b"data": b"", b"dtype": "zz", b"shape": [0]}))


def test_a_non_ascii_token_is_refused_not_a_server_error():
    from websockets.sync.client import connect as raw_connect

    srv = _server(token="s3cret")
    try:
        with pytest.raises(Exception, match="401"):
            raw_connect(_url(srv), additional_headers={"Authorization": "Api-Key s\u00e9cret"}, open_timeout=5)
    finally:
        srv.stop()


@pytest.mark.parametrize(
    ("frame", "match"),
    [
        (b"\xc1\xff", "malformed"),
        (wire.packb({"nostate": 1}), '"state"'),
        (
            wire.packb(
                {"state": np.float32(1.0), "rtc": {"prev_chunk": np.zeros((H, A), np.float32), "method": "zap"}}
            ),
            "method must be one of",
        ),
        (wire.packb({"state": np.array(np.nan, np.float32)}), "NaN"),
        (
            wire.packb({"state": np.float32(1.0), "rtc": {"prev_chunk": np.zeros((3, A), np.float32)}}),
            "prev_chunk must have shape",
        ),
        (
            wire.packb(
                {
                    "state": np.float32(1.0),
                    "rtc": {"prev_chunk": np.zeros((H, A), np.float32), "inference_delay": 6, "execution_horizon": 2},
                }
            ),
            "max\\(1, d\\)",
        ),
    ],
)
def test_bad_requests_get_an_error_frame_and_1011(server, frame, match):
    _expect_error_frame(server, frame, match)


def _expect_error_frame(server, frame, match, still_serves=True):
    with connect(_url(server)) as ws:
        ws.recv()  # metadata
        ws.send(frame)
        reply = ws.recv()
        assert isinstance(reply, str)
        assert pytest.importorskip("re").search(match, reply), reply
        with pytest.raises(Exception):  # noqa: B017 - the server closed the connection
            ws.recv(timeout=5)
        assert ws.close_code == 1011
    if still_serves:  # and it keeps serving everyone else
        assert RemotePolicy(_url(server)).infer(np.float32(1.0), None, 0, H).shape == (H, A)
    return reply


def test_healthz_and_token():
    srv = _server(token="s3cret")
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/healthz", timeout=5) as r:
            assert r.status == 200
        with pytest.raises(Exception, match="401"):
            RemotePolicy(_url(srv), token="wrong", reconnect_timeout_s=1)
        assert RemotePolicy(_url(srv), token="s3cret").infer(np.float32(1.0), None, 0, H).shape == (H, A)
    finally:
        srv.stop()


def test_metadata_over_http_is_the_first_frame(server):
    with connect(_url(server)) as ws:
        first = wire.unpackb(ws.recv())
    with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/metadata", timeout=5) as r:
        assert r.status == 200 and r.headers["Content-Type"] == "application/json"
        assert json.loads(r.read()) == first
    srv = _server(token="s3cret")
    try:
        with pytest.raises(urllib.error.HTTPError, match="401"):
            urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/metadata", timeout=5)
        request = urllib.request.Request(
            f"http://127.0.0.1:{srv.port}/metadata", headers={"Authorization": "Api-Key s3cret"}
        )
        with urllib.request.urlopen(request, timeout=5) as r:
            assert json.loads(r.read())["horizon"] == H
    finally:
        srv.stop()


def test_many_clients_in_order(server):
    results, errors = {}, []

    def client(k):
        try:
            p = RemotePolicy(_url(server))
            outs = [p.infer(np.float32(k + i), None, 0, H) for i in range(5)]
            results[k] = outs
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=client, args=(k,), daemon=True) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors and len(results) == 4
    for k, outs in results.items():  # the chunk's x coordinate encodes the phase we sent: order kept
        starts = [o[0, 0] for o in outs]
        np.testing.assert_allclose(starts, [(k + i) / 16 for i in range(5)], atol=0.2)
        assert starts == sorted(starts)


def test_controller_over_the_network_with_injected_latency(server):
    dt = 0.01
    policy = RemotePolicy(_url(server), method="rtc", inject_latency_ms=30)
    policy.infer(np.float32(0.0), np.zeros((H, A), np.float32), 1, 2)  # compile the guided path
    with RealTimeController(policy, method="rtc", dt=dt, min_execution_horizon=4) as ctrl:
        ctrl.get_action(np.float32(0.0))  # the warm-up: the only call that waits
        next_tick = time.monotonic()
        for k in range(1, 60):  # a robot loop on a fixed schedule: late ticks catch up, as a real one would
            ctrl.get_action(np.float32(k))
            next_tick += dt
            time.sleep(max(0.0, next_tick - time.monotonic()))
    recs = [r for r in ctrl.inferences if not r.warmup]
    assert len(recs) >= 3
    assert all(r.latency_s >= 0.03 for r in recs)  # the injected 30 ms is in every round trip
    observed = np.median([r.observed_delay for r in recs])
    # ~ (30 ms injected + model + network) / 10 ms; a loaded machine adds a step or two, never a runaway
    assert 3 <= observed <= 8, [r.observed_delay for r in recs]
    assert max(r.predicted_delay for r in recs[1:]) >= 3  # the estimate tracks the latency


def test_client_reconnects_after_server_restart():
    srv = _server()
    port = srv.port
    policy = RemotePolicy(f"ws://127.0.0.1:{port}", reconnect_timeout_s=20)
    policy.infer(np.float32(1.0), None, 0, H)
    srv.stop()
    restarted = {}

    def restart():
        time.sleep(0.5)
        restarted["srv"] = build_factory("obstacle").server(ServerConfig(port=port)).start()

    threading.Thread(target=restart, daemon=True).start()
    try:
        out = policy.infer(np.float32(2.0), None, 0, H)  # waits, reconnects with backoff
        assert out.shape == (H, A) and policy.reconnects == 1
    finally:
        time.sleep(0.1)
        restarted["srv"].stop()


class _RudeServer:
    """A server that sends the metadata, then either drops every request or sits on it."""

    def __init__(self, behaviour):
        from websockets.sync.server import serve

        self.connections = 0

        def handler(ws):
            self.connections += 1
            ws.send(wire.packb({"horizon": H, "action_dim": A, "methods": ["naive", "rtc"]}))
            ws.recv()
            if behaviour == "freeze":
                time.sleep(3)
            ws.close()

        self._server = serve(handler, "127.0.0.1", 0)
        self.port = self._server.socket.getsockname()[1]
        threading.Thread(target=self._server.serve_forever, daemon=True).start()

    def stop(self):
        self._server.shutdown()


def test_client_gives_up_on_a_server_that_drops_every_request():
    rude = _RudeServer("drop")
    try:
        policy = RemotePolicy(f"ws://127.0.0.1:{rude.port}", max_retries=2, reconnect_timeout_s=5)
        t0 = time.monotonic()
        with pytest.raises(RemoteDropped, match="3 times"):
            policy.infer(np.float32(1.0), None, 0, H)
        assert time.monotonic() - t0 < 5 and policy.reconnects == 2 and rude.connections == 3
    finally:
        rude.stop()


def test_client_times_out_on_a_frozen_server():
    rude = _RudeServer("freeze")
    try:
        policy = RemotePolicy(f"ws://127.0.0.1:{rude.port}", request_timeout_s=0.3)
        t0 = time.monotonic()
        with pytest.raises(RemoteTimeout, match=r"within 0\.3 s"):
            policy.infer(np.float32(1.0), None, 0, H)
        assert time.monotonic() - t0 < 2
    finally:
        rude.stop()


def test_a2c2_corrects_a_served_policys_chunks_on_the_robots_side(server):
    """rtc_a2c2 through rtc serve: the server computes RTC chunks (the method's policy_method), the
    robot's controller adds the correction to every executed action from the step's observation."""
    from rtc.runtime import simulate

    policy = RemotePolicy(_url(server), method="rtc", request_timeout_s=FIRST_REPLY_TIMEOUT_S)
    calls = []

    def corrector(obs, base, index, delay):
        calls.append((float(obs), base.copy(), index, delay))
        return base + 1.0

    with pytest.raises(ValueError, match="needs a corrector"):
        RealTimeController(policy, method="rtc_a2c2")
    run = simulate(policy, "rtc_a2c2", np.float32(0.0), lambda a: np.float32(a[0]), 20, 3, 5, corrector=corrector)
    policy.close()
    assert len(calls) == 20
    np.testing.assert_allclose(run.actions, np.stack([c[1] for c in calls]) + 1.0)  # every action corrected
    assert [c[0] for c in calls[1:]] == pytest.approx(run.actions[:-1, 0])  # from the latest observation
    assert all(index >= delay for _, _, index, delay in calls) and {c[3] for c in calls} == {0, 3}
