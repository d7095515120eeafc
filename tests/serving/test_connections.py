"""The server's network edge: idle and slow connections, the connection cap, oversized and pipelined
frames, TLS end to end with a self-signed certificate, the Origin allow-list, the bind warning."""

import logging
import socket
import ssl
import subprocess
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed, InvalidMessage, InvalidStatus
from websockets.sync.client import connect

from rtc.serving import RemotePolicy, wire
from rtc.serving.connections import is_loopback
from rtc.serving.policies import build_factory
from rtc.serving.server import ServerConfig

H, A = 16, 2


def _server(**kw):
    return build_factory("obstacle").server(ServerConfig(port=0, methods=("naive", "rtc"), **kw)).start()


@pytest.fixture(scope="module")
def strict():
    """Short deadlines, so that each can be seen to act within a test."""
    srv = _server(idle_timeout_s=1.0, message_timeout_s=0.5)
    yield srv
    srv.stop()


def test_an_idle_connection_is_closed_with_a_reason(strict):
    with connect(strict.url) as ws:
        ws.recv()  # metadata
        t0 = time.monotonic()
        with pytest.raises(ConnectionClosed):
            ws.recv(timeout=10)
        assert 0.9 < time.monotonic() - t0 < 4
        assert ws.close_code == 1008 and "no request for 1 s" in ws.close_reason


def test_a_frame_sent_a_byte_at_a_time_is_cut_off_at_the_message_deadline(strict):
    frame = wire.packb({"state": np.float32(1.0)})
    with connect(strict.url) as ws:
        ws.recv()
        header = bytes([0x82, 0x80 | len(frame)]) + b"\x00\x00\x00\x00"  # binary, masked with a zero key
        t0 = time.monotonic()
        sent = 0
        with pytest.raises(OSError):  # the server closes the socket under the slow sender
            for byte in header + frame:
                ws.socket.sendall(bytes([byte]))
                sent += 1
                time.sleep(0.3)
        # the whole frame would take 0.3 s a byte (about 11 s); it is cut off long before
        assert time.monotonic() - t0 < 8 and sent < len(header + frame)


def test_the_connection_over_the_cap_is_refused_with_503_and_served_once_one_closes():
    with _server(max_connections=4) as srv:
        open_ = [connect(srv.url, legacy=True) for _ in range(4)]
        with pytest.raises(InvalidStatus) as info:
            connect(srv.url, legacy=True)
        assert info.value.response.status_code == 503 and b"too many connections (max 4)" in info.value.response.body
        open_.pop().close()
        policy = RemotePolicy(srv.url)
        assert policy.infer(np.float32(1.0), None, 0, H).shape == (H, A)
        policy.close()
        for ws in open_:
            ws.close()


def test_an_oversized_frame_is_refused_before_it_is_read():
    """The obstacle policy's largest request is a few kB: a 16 MiB frame of tiny maps is closed by
    the WebSocket layer from its header (1009), and nothing is decoded."""
    with _server() as srv:
        assert srv.max_frame_bytes < 16 * 1024
        hostile = wire.packb({"state": [{"a": 1}] * 1_500_000})
        with connect(srv.url, max_size=None) as ws:
            ws.recv()
            ws.send(hostile)
            with pytest.raises(ConnectionClosed):
                ws.recv(timeout=10)
            assert ws.close_code == 1009
        policy = RemotePolicy(srv.url)
        assert policy.infer(np.float32(1.0), None, 0, H).shape == (H, A)
        policy.close()


def test_pipelined_frames_are_not_buffered_without_bound():
    """A client that sends frames without reading replies: the server keeps one frame waiting and
    stops reading its socket, so the sender's own buffers fill and its send blocks."""
    with _server() as srv:
        frame = wire.packb({"state": np.float32(1.0)}) + b"\x00" * 2000  # malformed, refused: never mind
        sock = socket.create_connection(("127.0.0.1", srv.port))
        sock.sendall(
            b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
        )
        sock.settimeout(2.0)
        ws_frame = bytes([0x82, 0xFE]) + len(frame).to_bytes(2, "big") + b"\x00" * 4 + frame
        sent = 0
        with pytest.raises((TimeoutError, OSError)):
            for _ in range(100_000):  # 200 MB if nothing pushed back
                sock.sendall(ws_frame)
                sent += len(ws_frame)
        sock.close()
        assert sent < 50 * 1024 * 1024, sent


def _self_signed(tmp_path):
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=localhost",
         "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost", "-keyout", str(key), "-out", str(cert)],
        check=True,
        capture_output=True,
    )  # fmt: skip
    return str(cert), str(key)


def test_tls_end_to_end_with_a_self_signed_certificate(tmp_path):
    cert, key = _self_signed(tmp_path)
    with _server(tls_cert=cert, tls_key=key, token="secret") as srv:
        assert srv.url.startswith("wss://")
        policy = RemotePolicy([srv.url, srv.url], token="secret", ca_bundle=cert, health_interval_s=0.2)
        chunk = policy.infer(np.float32(1.0), None, 0, H)
        assert chunk.shape == (H, A)
        deadline = time.monotonic() + 20
        while policy.health_checks < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert policy.health_checks >= 2 and all(policy.healthy.values())  # https, with the same CA
        policy.close()
        t0 = time.monotonic()
        with pytest.raises(ssl.SSLCertVerificationError):  # the system CAs do not know it
            RemotePolicy(srv.url, token="secret", reconnect_timeout_s=30)
        assert time.monotonic() - t0 < 10  # refused at once, not retried until the deadline
        with pytest.raises(InvalidMessage):  # plain ws:// to the TLS port: no WebSocket answer
            connect(srv.url.replace("wss://", "ws://"), open_timeout=2, legacy=True)
    with pytest.raises(ValueError, match="tls_cert and tls_key go together"):
        ServerConfig(tls_cert=cert)
    with pytest.raises(ValueError, match="for wss:// URLs"):
        RemotePolicy("ws://127.0.0.1:1", ca_bundle=cert)


def test_origins_outside_the_allow_list_are_refused():
    with _server(allowed_origins=("https://lab.example",)) as srv:
        with pytest.raises(InvalidStatus) as info:
            connect(srv.url, origin="https://evil.example")
        assert info.value.response.status_code == 403
        with connect(srv.url, origin="https://lab.example") as ws:
            assert ws.recv(timeout=5)
        with connect(srv.url) as ws:  # a robot sends no Origin: allowed
            assert ws.recv(timeout=5)


def test_binding_beyond_loopback_without_a_token_warns(caplog):
    with caplog.at_level(logging.WARNING, logger="rtc.serve"), _server(host="0.0.0.0"):
        pass
    assert any("without a token" in r.getMessage() for r in caplog.records)
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("10.0.0.2") and not is_loopback("gpu-box")


def test_healthz_answers_503_while_warming_up_and_200_once_ready():
    class Slow:
        horizon, action_dim, method = H, A, "rtc"
        calls = 0

        def infer(self, obs, prev, d, s):
            Slow.calls += 1
            time.sleep(1.0)
            return np.zeros((H, A), np.float32)

    from rtc.serving.policies import as_served
    from rtc.serving.spec import ArraySpec

    slow = Slow()
    slow.observation_spec = ArraySpec(())
    srv = as_served(slow, "slow").server(ServerConfig(port=0)).start(wait_ready=False)
    try:
        health = f"http://127.0.0.1:{srv.port}/healthz"
        with pytest.raises(urllib.error.HTTPError) as info:
            urllib.request.urlopen(health, timeout=5)
        assert info.value.code == 503 and b"warming up" in info.value.read()
        with pytest.raises(InvalidStatus) as refused:
            connect(srv.url)
        assert refused.value.response.status_code == 503
        srv.wait_ready(30)
        assert urllib.request.urlopen(health, timeout=5).status == 200
        assert Slow.calls == 2  # plain and guided, both before any client
    finally:
        srv.stop()
