"""`rtc serve` as a user runs it: the token comes from the environment, Ctrl-C and SIGTERM stop it quietly."""

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from rtc.serving import RemotePolicy


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(port: int, env: dict[str, str], **popen) -> tuple[subprocess.Popen, RemotePolicy]:
    """``rtc serve`` in a subprocess, and a client connected to it once it answers."""
    cmd = [sys.executable, "-c", "from rtc.cli import main; main()", "serve", "--port", str(port)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)
    deadline = time.monotonic() + 60
    while True:
        try:
            return proc, RemotePolicy(f"ws://127.0.0.1:{port}", token=env.get("RTC_SERVE_TOKEN"), reconnect_timeout_s=1)
        except OSError:
            if time.monotonic() > deadline or proc.poll() is not None:
                proc.kill()
                raise AssertionError(proc.communicate()[1]) from None


def test_serve_reads_the_token_from_the_environment():
    port = _free_port()
    env = os.environ | {"RTC_SERVE_TOKEN": "from-env", "JAX_PLATFORMS": "cpu"}
    proc, policy = _start(port, env)
    try:
        assert policy.infer(np.float32(1.0), None, 0, 16).shape == (16, 2)
        with pytest.raises(Exception, match="401"):
            RemotePolicy(f"ws://127.0.0.1:{port}", token="wrong", reconnect_timeout_s=1)
        policy.close()
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert "from-env" not in " ".join(proc.args)  # the token never was on the command line


def _ignore_sigint() -> None:
    """What a shell does to a job it starts in the background (``rtc serve &``, nohup, some CI runners)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_signal_stops_the_server_quietly_with_a_client_connected(sig):
    env = os.environ | {"JAX_PLATFORMS": "cpu"}
    proc, policy = _start(_free_port(), env, preexec_fn=_ignore_sigint)
    try:
        policy.infer(np.float32(1.0), None, 0, 16)  # a client stays connected while the server stops
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "stopped" in out
    assert "Traceback" not in err and "CancelledError" not in err, err
