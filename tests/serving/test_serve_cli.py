"""`rtc serve` as a user runs it: the token comes from the environment, Ctrl-C and SIGTERM stop it quietly."""

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rtc.serving import RemotePolicy

from .servers import free_port, start


@pytest.mark.slow
def test_serve_reads_the_token_from_the_environment():
    port = free_port()
    env = os.environ | {"RTC_SERVE_TOKEN": "from-env", "JAX_PLATFORMS": "cpu"}
    proc, policy = start(port, env)
    try:
        assert policy.infer(np.float32(1.0), None, 0, 16).shape == (16, 2)
        with pytest.raises(Exception, match="401"):
            RemotePolicy(f"ws://127.0.0.1:{port}", token="wrong", reconnect_timeout_s=1)
        policy.close()
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert "from-env" not in " ".join(proc.args)  # the token never was on the command line


@pytest.mark.slow
def test_serve_a_users_factory_by_file_path_with_arguments():
    pytest.importorskip("torch")
    example = Path(__file__).resolve().parents[2] / "examples" / "serve_torch_policy.py"
    args = ("--policy", f"{example}:factory", "--policy-arg", "hidden=16,seed=3")
    proc, policy = start(free_port(), os.environ | {"JAX_PLATFORMS": "cpu"}, *args)
    try:
        chunk = policy.infer(np.zeros(3, np.float32), np.ones((8, 2), np.float32), 2, 3)
        assert chunk.shape == (8, 2) and np.all(np.isfinite(chunk))
        policy.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    assert "serving example-torch-mlp-16 (H=8, action_dim=2)" in out


def _ignore_sigint() -> None:
    """What a shell does to a job it starts in the background (``rtc serve &``, nohup, some CI runners)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _stop_with(proc: subprocess.Popen, sig: int) -> tuple[str, str]:
    try:
        proc.send_signal(sig)
        return proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def _assert_stopped_quietly(proc: subprocess.Popen, out: str, err: str) -> None:
    assert proc.returncode == 0, err
    assert "stopped" in out
    assert "Traceback" not in err and "CancelledError" not in err, err


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_signal_stops_the_server_quietly_with_a_client_connected(sig):
    env = os.environ | {"JAX_PLATFORMS": "cpu"}
    proc, policy = start(free_port(), env, preexec_fn=_ignore_sigint)
    try:
        policy.infer(np.float32(1.0), None, 0, 16)  # a client stays connected while the server stops
    finally:  # the server never outlives the test
        out, err = _stop_with(proc, sig)
    _assert_stopped_quietly(proc, out, err)


def test_sigterm_stops_the_server_quietly_in_the_middle_of_replies():
    """The signal lands while replies are being sent (once a KeyboardInterrupt raised inside a
    connection's task and left a traceback): the server must still close every connection itself."""
    env = os.environ | {"JAX_PLATFORMS": "cpu"}
    proc, policy = start(free_port(), env, preexec_fn=_ignore_sigint)
    answered, ended = threading.Event(), []

    def hammer() -> None:
        try:
            while True:
                policy.infer(np.float32(1.0), None, 0, 16)
                answered.set()
        except Exception as exc:  # the server going away ends the loop (and so may a slow first reply)
            ended.append(exc)

    client = threading.Thread(target=hammer, daemon=True)
    client.start()
    try:
        assert answered.wait(300), f"no reply within 300 s; the client ended with {ended}"
    finally:
        out, err = _stop_with(proc, signal.SIGTERM)
    client.join(30)
    _assert_stopped_quietly(proc, out, err)


@pytest.mark.slow
def test_the_controller_fails_over_to_the_live_replica_when_its_server_is_killed():
    """Two `rtc serve` processes behind one RemotePolicy; the one in use is killed mid-run: the
    controller keeps executing, the requests move to the other, and nothing hangs."""
    from rtc.runtime import RealTimeController

    env = os.environ | {"JAX_PLATFORMS": "cpu"}
    ports = [free_port(), free_port()]
    procs = []
    try:
        for port in ports:
            proc, warm = start(port, env)
            warm.infer(np.float32(1.0), np.zeros((16, 2), np.float32), 2, 4)  # compile the guided sampler
            warm.close()
            procs.append(proc)
        policy = RemotePolicy([f"ws://127.0.0.1:{p}" for p in ports], reconnect_timeout_s=20, replica_seed=0)
        first = policy.url
        with RealTimeController(policy, method="rtc", dt=0.01, min_execution_horizon=4) as ctrl:
            for k in range(400):
                if k == 150:
                    procs[ports.index(int(first.rsplit(":", 1)[1]))].kill()
                ctrl.get_action(np.float32(k % 20))
                time.sleep(0.01)
            after_kill = [r for r in ctrl.inferences if r.start_step > 160]
        assert policy.url != first and policy.failovers >= 1
        assert len(after_kill) >= 10  # the other replica kept answering
        assert ctrl.underruns <= 16, ctrl.underruns  # at most one chunk's worth of held actions
    finally:
        for proc in procs:
            proc.kill()
            proc.communicate(timeout=30)


def test_a_replica_list_is_checked():
    with pytest.raises(ValueError, match="non-empty list"):
        RemotePolicy([])
