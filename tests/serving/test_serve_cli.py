"""`rtc serve` as a user runs it: the token comes from the environment, not the command line."""

import os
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


def test_serve_reads_the_token_from_the_environment():
    port = _free_port()
    env = os.environ | {"RTC_SERVE_TOKEN": "from-env", "JAX_PLATFORMS": "cpu"}
    cmd = [sys.executable, "-c", "from rtc.cli import main; main()", "serve", "--port", str(port)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        policy = None
        while policy is None:
            try:
                policy = RemotePolicy(f"ws://127.0.0.1:{port}", token="from-env", reconnect_timeout_s=1)
            except OSError:
                assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read()
        assert policy.infer(np.float32(1.0), None, 0, 16).shape == (16, 2)
        with pytest.raises(Exception, match="401"):
            RemotePolicy(f"ws://127.0.0.1:{port}", token="wrong", reconnect_timeout_s=1)
        policy.close()
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert "from-env" not in " ".join(cmd)  # the token never was on the command line
