"""``RemotePolicy``: a runtime policy whose model runs behind ``rtc serve`` (NumPy + websockets only).

Every call is timed: the round trip measured here, the server's own breakdown (decode, queue,
model, encode, injected) from the reply; ``timing_table`` prints the paper's Table 2 from them. If
the server goes away, ``infer`` reconnects with exponential backoff for up to
``reconnect_timeout_s``; meanwhile the real-time controller keeps executing (and then holds) the
current chunk, as the runtime defines. Every reply must come within ``request_timeout_s`` (else
``RemoteTimeout``, and the connection is dropped so that a late reply cannot be taken for the next
one), and a request the server drops is resent at most ``max_retries`` times (else
``RemoteDropped``): a server that accepts and then drops every request is not retried forever.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from rtc.serving import wire


@dataclasses.dataclass(frozen=True)
class CallTiming:
    round_trip_ms: float
    injected_client_ms: float
    server: dict[str, float]

    @property
    def network_ms(self) -> float:
        """Round trip minus everything the server accounted for: wire, sockets, client encode/decode."""
        accounted = sum(
            self.server.get(k, 0.0) for k in ("decode_ms", "queue_ms", "infer_ms", "encode_ms", "injected_ms")
        )
        return self.round_trip_ms - self.injected_client_ms - accounted

    def components(self) -> dict[str, float]:
        """The paper's Table 2 for this call, in ms: model / queue / network / injected / other / total."""
        server = self.server  # an openpi server reports infer_ms only
        return {
            "model": server.get("infer_ms", 0.0),
            "queue": server.get("queue_ms", 0.0),
            "network": self.network_ms,
            "injected": self.injected_client_ms + server.get("injected_ms", 0.0),
            "other": server.get("decode_ms", 0.0) + server.get("encode_ms", 0.0),
            "total": self.round_trip_ms,
        }


class RemoteTimeout(TimeoutError):
    """No reply within ``request_timeout_s``."""


class RemoteDropped(ConnectionError):
    """The server closed the connection on the same request more than ``max_retries`` times."""


class RemotePolicy:
    """``infer(obs, prev_chunk, d, s)`` over the network. ``method`` is sent with every RTC request.

    ``protocol="openpi"`` talks to an existing openpi policy server instead: the observation dict
    is the whole message (openpi's format), replies are plain chunks, so only ``method="naive"``
    (no RTC fields exist there); ``horizon`` and ``action_dim`` must be given, as openpi's metadata
    does not state them."""

    def __init__(
        self,
        url: str,
        method: str = "rtc",
        token: str | None = None,
        inject_latency_ms: float = 0.0,
        reconnect_timeout_s: float = 30.0,
        max_message_bytes: int = 16 * 1024 * 1024,
        request_timeout_s: float = 10.0,
        max_retries: int = 3,
        protocol: str = "rtc",
        horizon: int | None = None,
        action_dim: int | None = None,
    ) -> None:
        if protocol not in ("rtc", "openpi"):
            raise ValueError(f"protocol must be 'rtc' or 'openpi', got {protocol!r}")
        if protocol == "openpi" and (method != "naive" or horizon is None or action_dim is None):
            raise ValueError(
                "protocol='openpi' needs method='naive' (an openpi server has no RTC fields) and the "
                f"policy's horizon and action_dim; got method={method!r}, horizon={horizon}, action_dim={action_dim}"
            )
        self.protocol = protocol
        if request_timeout_s <= 0 or max_retries < 0:
            raise ValueError(
                f"request_timeout_s must be > 0 and max_retries >= 0, got {request_timeout_s}, {max_retries}"
            )
        self.request_timeout_s, self.max_retries = request_timeout_s, max_retries
        self.url, self.method, self.token = url, method, token
        self.inject_latency_ms, self.reconnect_timeout_s, self.max_message_bytes = (
            inject_latency_ms,
            reconnect_timeout_s,
            max_message_bytes,
        )
        self.timings: list[CallTiming] = []
        self.reconnects = 0
        self._conn, self.metadata = self._connect(deadline=time.monotonic() + reconnect_timeout_s)
        if protocol == "openpi":
            self.horizon, self.action_dim = int(horizon), int(action_dim)  # type: ignore[arg-type]
            return
        self.horizon, self.action_dim = int(self.metadata["horizon"]), int(self.metadata["action_dim"])
        if method not in self.metadata["methods"]:
            raise ValueError(f"method must be one of the server's {self.metadata['methods']}, got {method!r}")

    def _connect(self, deadline: float) -> tuple[ClientConnection, dict[str, Any]]:
        headers = {"Authorization": f"Api-Key {self.token}"} if self.token else None
        delay = 0.05
        while True:
            try:
                conn = connect(
                    self.url,
                    additional_headers=headers,
                    compression=None,
                    max_size=self.max_message_bytes,
                    open_timeout=5,
                    legacy=True,
                )
                return conn, wire.unpackb(conn.recv(timeout=self.request_timeout_s))
            except InvalidStatus:
                raise  # e.g. 401: retrying will not help
            except (OSError, ConnectionClosed):
                if time.monotonic() + delay > deadline:
                    raise
                time.sleep(delay)
                delay = min(delay * 2, 2.0)

    def _request(self, frame: bytes) -> Any:
        self._conn.send(frame)
        try:
            reply = self._conn.recv(timeout=self.request_timeout_s)
        except TimeoutError as exc:
            self._conn.close()  # a late reply must not be read as the answer to the next request
            raise RemoteTimeout(f"no reply from {self.url} within {self.request_timeout_s} s") from exc
        if isinstance(reply, str):
            raise RuntimeError(f"inference server refused the request: {reply}")
        return wire.unpackb(reply)

    def infer(
        self, obs: Any, prev_chunk: np.ndarray | None, inference_delay: int, execution_horizon: int
    ) -> np.ndarray:
        msg: dict[str, Any] = {"state": obs}
        if self.protocol == "openpi":
            if not isinstance(obs, dict):
                raise ValueError(f"an openpi server takes an observation dict, got {type(obs).__name__}")
            msg = obs
        elif prev_chunk is not None:
            msg["rtc"] = {
                "prev_chunk": np.asarray(prev_chunk, np.float32),
                "inference_delay": int(inference_delay),
                "execution_horizon": int(execution_horizon),
                "method": self.method,
            }
        t0 = time.perf_counter()
        if self.inject_latency_ms > 0:
            time.sleep(self.inject_latency_ms / 1e3)
        frame = wire.packb(msg)
        deadline = time.monotonic() + self.reconnect_timeout_s
        for attempt in range(self.max_retries + 1):
            try:
                reply = self._request(frame)
                break
            except RemoteTimeout:
                raise  # the connection is closed: the next call reconnects
            except (ConnectionClosed, OSError) as exc:
                if attempt == self.max_retries:
                    raise RemoteDropped(
                        f"{self.url} closed the connection on this request {attempt + 1} times; not retrying"
                    ) from exc
                self._conn, self.metadata = self._connect(deadline)
                self.reconnects += 1
        self.timings.append(
            CallTiming((time.perf_counter() - t0) * 1e3, self.inject_latency_ms, dict(reply.get("server_timing", {})))
        )
        actions = np.asarray(reply["actions"])
        if actions.shape != (self.horizon, self.action_dim):
            raise ValueError(
                f"{self.url} answered actions of shape {actions.shape}, not {(self.horizon, self.action_dim)}"
            )
        return actions

    def close(self) -> None:
        self._conn.close()


def timing_table(timings: list[CallTiming], skip_first: int = 1) -> str:
    """The paper's Table 2 (model / network / other / total, mean +- std in ms) for a run."""
    rows = timings[skip_first:] or timings
    labels = {
        "model": "Model",
        "queue": "Queue",
        "network": "Network",
        "injected": "Injected",
        "other": "Other (encode/decode)",
        "total": "Total",
    }
    parts = [t.components() for t in rows]
    cols = {label: [p[key] for p in parts] for key, label in labels.items()}
    lines = [f"{'component':<22} {'time (ms)':>18}"]
    lines += [f"{k:<22} {np.mean(v):>9.2f} +- {np.std(v):>5.2f}" for k, v in cols.items()]
    return "\n".join(lines)
