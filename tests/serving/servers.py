"""`rtc serve` in a subprocess, as a user starts it, for the tests that need a real process."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

from websockets.exceptions import InvalidStatus

from rtc.serving import RemotePolicy


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn(port: int, env: dict[str, str], *args: str, log: Path | None = None, **popen) -> subprocess.Popen:
    """``rtc serve --port PORT ARGS``; it warms up naive and rtc only unless ARGS say otherwise
    (every method takes seconds to compile). Its output is piped (read it with ``communicate``),
    or, for a server that logs for minutes while nobody reads, written to ``log``: a full pipe
    would block the server's event loop at its next log line."""
    if "--methods" not in args:
        args = ("--methods", "naive,rtc", *args)
    cmd = [sys.executable, "-c", "from rtc.cli import main; main()", "serve", "--port", str(port), *args]
    if log is None:
        return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)
    with open(log, "a") as out:
        return subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, text=True, **popen)


def start(
    port: int, env: dict[str, str], *args: str, method: str = "rtc", **popen
) -> tuple[subprocess.Popen, RemotePolicy]:
    """``rtc serve ARGS`` in a subprocess, and a client connected to it once it is warm."""
    proc = spawn(port, env, *args, **popen)
    return proc, connect_when_ready(proc, port, env.get("RTC_SERVE_TOKEN"), method)


def connect_when_ready(
    proc: subprocess.Popen, port: int, token: str | None = None, method: str = "rtc"
) -> RemotePolicy:
    deadline = time.monotonic() + 120  # imports and warm-up: tens of seconds on a loaded 2-core machine
    while True:
        try:
            return RemotePolicy(
                f"ws://127.0.0.1:{port}", method=method, token=token, reconnect_timeout_s=1, request_timeout_s=120
            )
        except (OSError, InvalidStatus):  # not listening yet, or warming up (503)
            if time.monotonic() > deadline or proc.poll() is not None:
                proc.kill()
                raise AssertionError(proc.communicate()[1] or "the server exited; see its log") from None
