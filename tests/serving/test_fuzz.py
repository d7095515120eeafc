"""Hostile input at a live server: generated malformed requests each get a text error frame and
close 1011, and the server then still answers a good request; a storm of shapes grows no memory."""

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from websockets.sync.client import connect

from rtc.dev.timing import rss_mb
from rtc.serving import RemotePolicy, wire
from rtc.serving.policies import build_factory
from rtc.serving.server import ServerConfig

H, A = 16, 2


@pytest.fixture(scope="module")
def server():
    srv = build_factory("obstacle").server(ServerConfig(port=0)).start()
    yield srv
    srv.stop()


_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.binary(max_size=8),
)
_values = st.recursive(
    _scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=4), inner, max_size=4)),
    max_leaves=12,
)
_dtypes = st.sampled_from(["<f4", ">f8", "<f2", "<i8", "|u1", "|b1", "<c8", "|O", "|V4", "zz", "<U3"])


@st.composite
def _array_maps(draw):
    """openpi's array map, often inconsistent (size, dtype, flag)."""
    shape = draw(st.lists(st.integers(0, 3), max_size=3))
    dtype = draw(_dtypes)
    size = draw(st.integers(0, 32))
    flag = draw(st.sampled_from([True, False, 1, None]))
    return {b"__ndarray__": flag, b"data": b"\x00" * size, b"dtype": dtype, b"shape": shape}


# a state this server (a float32 scalar) refuses, whatever else is drawn
_bad_states = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).filter(lambda x: not np.isfinite(x)),
    st.text(max_size=8),
    st.binary(max_size=8),
    st.none(),
    st.booleans(),
    st.lists(_values, min_size=1, max_size=3),
    st.dictionaries(st.text(max_size=4), _values, max_size=3),
    st.integers(min_value=2**63, max_value=2**64 - 1),
    _array_maps().filter(lambda m: m[b"shape"] != [] or m[b"dtype"] not in ("<f4", ">f8", "<f2", "<i8", "|u1")),
)
_rtc = st.dictionaries(
    st.sampled_from(["prev_chunk", "inference_delay", "execution_horizon", "method", "junk"]),
    st.one_of(_values, _array_maps()),
    max_size=4,
)


@st.composite
def _frames(draw):
    kind = draw(st.sampled_from(["bytes", "no_state", "bad_state", "bad_rtc"]))
    if kind == "bytes":
        return draw(st.binary(min_size=1, max_size=64).filter(lambda b: not _decodes_to_good_request(b)))
    if kind == "no_state":
        return wire.msgpack.packb(
            draw(st.dictionaries(st.text(max_size=4).filter(lambda k: k != "state"), _values, max_size=3))
        )
    if kind == "bad_state":
        return wire.msgpack.packb({"state": draw(_bad_states), "rtc": draw(st.none() | _rtc)})
    rtc = draw(_rtc.filter(lambda d: d))
    rtc["inference_delay"] = draw(st.one_of(st.text(max_size=3), st.floats(), st.none(), st.booleans()))
    return wire.msgpack.packb({"state": 1.0, "rtc": rtc})


def _decodes_to_good_request(frame: bytes) -> bool:
    try:
        msg = wire.unpackb(frame)
    except wire.WireError:
        return False
    return isinstance(msg, dict) and "state" in msg


SEEN: list[str] = []


@pytest.mark.slow
@settings(
    max_examples=500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
@given(frame=_frames())
def test_every_malformed_request_gets_a_text_error_frame(server, frame):
    with connect(f"ws://127.0.0.1:{server.port}", open_timeout=5) as ws:
        ws.recv()  # metadata
        ws.send(frame)
        reply = ws.recv(timeout=30)
        assert isinstance(reply, str) and reply.startswith("rtc server error: "), reply
        # no internals leak; a quoted value is the client's own input echoed back (e.g. got str 'JAX')
        ours = re.sub(r"'[^']*'", "''", reply)
        assert "Traceback" not in ours and "jax" not in ours.lower(), reply
        with pytest.raises(Exception):  # noqa: B017 - the server closed the connection
            ws.recv(timeout=5)
        assert ws.close_code == 1011
    SEEN.append(reply)


@pytest.mark.slow  # it reads what the fuzzing above recorded
def test_the_server_still_answers_after_the_fuzzing(server):
    assert len(SEEN) >= 500
    assert RemotePolicy(f"ws://127.0.0.1:{server.port}").infer(np.float32(1.0), None, 0, H).shape == (H, A)
    internal = [r for r in SEEN if re.search(r"internal error \(id", r)]
    assert not internal, internal[:3]  # every malformed request was named as the client's mistake


def test_a_storm_of_shapes_and_dtypes_compiles_nothing_and_grows_no_memory(server):
    policy = RemotePolicy(f"ws://127.0.0.1:{server.port}")
    policy.infer(np.float32(1.0), None, 0, H)  # the one compilation
    before = rss_mb()
    for n in range(1, 101):
        for dtype in (np.float32, np.float64):
            with connect(f"ws://127.0.0.1:{server.port}") as ws:
                ws.recv()
                ws.send(wire.packb({"state": np.ones((n,), dtype)}))
                # named by the spec check, or, past what any valid request holds, by the decoder's limits
                reply = ws.recv(timeout=10)
                assert "must be an array of shape ()" in reply or "more than any request to this policy" in reply
    for dtype in (np.float64, np.int32, np.uint8, np.float16):  # accepted, but converted: no new compilation
        assert policy.infer(np.array(1, dtype), None, 0, H).shape == (H, A)
    assert rss_mb() - before < 30, (before, rss_mb())
