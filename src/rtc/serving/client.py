"""``RemotePolicy``: a runtime policy whose model runs behind ``rtc serve`` (NumPy + websockets only).

Every call is timed: the round trip measured here, the server's own breakdown (decode, queue,
model, encode, injected) from the reply; ``timing_table`` prints the paper's Table 2 from them. If
the server goes away, ``infer`` reconnects with exponential backoff for up to
``reconnect_timeout_s``; meanwhile the real-time controller keeps executing (and then holds) the
current chunk, as the runtime defines. Every reply must come within ``request_timeout_s`` (else
``RemoteTimeout``, and the connection is dropped so that a late reply cannot be taken for the next
one), and a request the server drops is resent at most ``max_retries`` times (else
``RemoteDropped``): a server that accepts and then drops every request is not retried forever.

Replicas: ``RemotePolicy([url_a, url_b, ...])`` talks to one replica at a time and fails over to
the next when its connection drops or a reply is late, within the same ``reconnect_timeout_s``
and ``max_retries`` (a late request is resent to the next replica, not raised, when there is
one). A late replica's connection is abandoned at once, without waiting on a closing handshake
it may never answer. A background thread asks every replica's ``/healthz`` each
``health_interval_s``, so a failover goes to a replica known to be up (a hung one, or one still
warming up, answers late or 503). The server keeps no state between requests (the previous chunk
travels in each one), so any replica can answer any request. Each client starts at a replica
drawn at random (``replica_seed``), so a fleet of robots spreads over the replicas; a replica
must serve the same horizon, action dimension and methods as the first one, else it is refused.

The observation is checked against the server's observation spec here, before it is sent: a NaN
or a wrong shape raises ``RequestError`` at once and costs no connection. ``wss://`` URLs use TLS,
verified against the system's certificates, ``ca_bundle`` (a PEM file, e.g. a lab's own CA or a
self-signed certificate) or a given ``ssl_context``.
"""

from __future__ import annotations

import dataclasses
import random
import ssl
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Sequence
from typing import Any

import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from rtc.serving import wire
from rtc.serving.spec import ObservationSpec, check_observation, spec_from_wire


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


# HTTP statuses at the handshake that another try (or another replica) may not get: a server
# warming up, stuck or full answers 503; anything else (401: a wrong token) will not change.
_RETRYABLE_STATUS = (503,)
HEALTH_TIMEOUT_S = 1.0  # a replica whose /healthz takes longer is taken for down


class RemotePolicy:
    """``infer(obs, prev_chunk, d, s)`` over the network. ``method`` is sent with every RTC request.

    ``protocol="openpi"`` talks to an existing openpi policy server instead: the observation dict
    is the whole message (openpi's format), replies are plain chunks, so only ``method="naive"``
    (no RTC fields exist there); ``horizon`` and ``action_dim`` must be given, as openpi's metadata
    does not state them."""

    def __init__(
        self,
        url: str | Sequence[str],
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
        replica_seed: int | None = None,
        health_interval_s: float | None = 1.0,
        ssl_context: ssl.SSLContext | None = None,
        ca_bundle: str | None = None,
    ) -> None:
        """``health_interval_s``: how often the background thread asks each replica's
        ``/healthz`` (with several replicas; ``None``: never). ``ssl_context`` / ``ca_bundle``:
        how a ``wss://`` server's certificate is verified (default: the system's CAs)."""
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
        self.urls = [url] if isinstance(url, str) else list(url)
        if not self.urls or not all(isinstance(u, str) and u for u in self.urls):
            raise ValueError(f"url must be a server URL or a non-empty list of them, got {url!r}")
        if ssl_context is not None and ca_bundle is not None:
            raise ValueError("give ssl_context or ca_bundle, not both")
        secure = [u.startswith("wss://") for u in self.urls]
        if (ssl_context or ca_bundle) and not all(secure):
            raise ValueError(f"ssl_context and ca_bundle are for wss:// URLs, got {self.urls}")
        if ca_bundle is not None:
            ssl_context = ssl.create_default_context(cafile=ca_bundle)
        self._ssl = ssl_context
        if health_interval_s is not None and health_interval_s <= 0:
            raise ValueError(f"health_interval_s must be > 0 (or None: no health checks), got {health_interval_s}")
        self._replica = random.Random(replica_seed).randrange(len(self.urls))
        self.healthy = {u: True for u in self.urls}  # what the last health check said of each replica
        self.health_checks = 0  # rounds of health checks done
        self.method, self.token = method, token
        self.inject_latency_ms, self.reconnect_timeout_s, self.max_message_bytes = (
            inject_latency_ms,
            reconnect_timeout_s,
            max_message_bytes,
        )
        self.timings: list[CallTiming] = []
        self.reconnects = 0
        self.failovers = 0  # switches from one replica to another
        self._first_metadata: dict[str, Any] | None = None  # what every later replica must match
        self._conn, self.metadata = self._connect(deadline=time.monotonic() + reconnect_timeout_s)
        self._first_metadata = self.metadata
        self._closed = threading.Event()
        if len(self.urls) > 1 and health_interval_s is not None:
            threading.Thread(
                target=self._check_health, args=(health_interval_s,), name="rtc-health", daemon=True
            ).start()
        self.observation_spec: ObservationSpec | None = None
        if protocol == "openpi":
            self.horizon, self.action_dim = int(horizon), int(action_dim)  # type: ignore[arg-type]
            return
        self.horizon, self.action_dim = int(self.metadata["horizon"]), int(self.metadata["action_dim"])
        if method not in self.metadata["methods"]:
            raise ValueError(f"method must be one of the server's {self.metadata['methods']}, got {method!r}")
        if self.metadata.get("observation_spec") is not None:
            self.observation_spec = spec_from_wire(self.metadata["observation_spec"])

    @property
    def url(self) -> str:
        """The replica in use."""
        return self.urls[self._replica]

    def _next_replica(self) -> None:
        """Move to the next replica, the next one the health checks call up if there is one."""
        if len(self.urls) > 1:
            order = [(self._replica + k) % len(self.urls) for k in range(1, len(self.urls))]
            up = [i for i in order if self.healthy[self.urls[i]]]
            self._replica = (up or order)[0]
            self.failovers += 1

    def _health_url(self, url: str) -> str:
        scheme, rest = url.split("://", 1)
        return f"{'https' if scheme == 'wss' else 'http'}://{rest.split('/', 1)[0]}/healthz"

    def _check_health(self, interval_s: float) -> None:
        """Background thread: every replica's ``/healthz`` every ``interval_s``; a reply later than
        ``HEALTH_TIMEOUT_S`` (or than the interval, if longer) is a replica down: a hung process
        accepts the connection and never answers."""
        timeout = max(interval_s, HEALTH_TIMEOUT_S)
        while not self._closed.wait(interval_s):
            for url in self.urls:
                try:
                    with urllib.request.urlopen(self._health_url(url), timeout=timeout, context=self._ssl) as r:
                        self.healthy[url] = r.status == 200
                except (OSError, urllib.error.URLError, ValueError):
                    self.healthy[url] = False
            self.health_checks += 1

    def _connect(self, deadline: float) -> tuple[ClientConnection, dict[str, Any]]:
        """A connection to the replica in use, else to the next ones in turn, with backoff after
        each full round, until ``deadline`` (the last try is at the deadline, not before it)."""
        headers = {"Authorization": f"Api-Key {self.token}"} if self.token else None
        delay = 0.05
        tried = 0
        while True:
            try:
                left = max(0.1, deadline - time.monotonic())
                conn = connect(
                    self.url,
                    additional_headers=headers,
                    compression=None,
                    max_size=self.max_message_bytes,
                    open_timeout=min(self.request_timeout_s, left),
                    close_timeout=min(1.0, self.request_timeout_s),
                    ssl=self._ssl,
                    legacy=True,
                )
                try:
                    metadata = wire.unpackb(conn.recv(timeout=min(self.request_timeout_s, left)))
                    self._check_replica(metadata)
                except BaseException:
                    _abandon(conn)
                    raise
                return conn, metadata
            except ssl.SSLCertVerificationError:
                raise  # the server's certificate is not trusted: retrying will not help
            except InvalidStatus as exc:
                if exc.response.status_code not in _RETRYABLE_STATUS:
                    raise  # e.g. 401: retrying will not help
                failure: BaseException = exc
            except (OSError, ConnectionClosed, TimeoutError) as exc:
                failure = exc
            self.healthy[self.url] = False
            tried += 1
            if tried % len(self.urls) == 0:  # every replica refused this round: wait, then again
                left = deadline - time.monotonic()
                if left <= 0:
                    raise failure
                time.sleep(min(delay, left))
                delay = min(delay * 2, 2.0)
            self._next_replica()

    def _check_replica(self, metadata: dict[str, Any]) -> None:
        first = self._first_metadata
        if first is None or self.protocol == "openpi":
            return
        for key in ("horizon", "action_dim", "methods"):
            if metadata.get(key) != first.get(key):
                raise ValueError(
                    f"replica {self.url} serves {key}={metadata.get(key)!r}, the first one {first.get(key)!r}: "
                    "replicas must serve the same model"
                )

    def _request(self, frame: bytes) -> Any:
        self._conn.send(frame)
        try:
            reply = self._conn.recv(timeout=self.request_timeout_s)
        except TimeoutError as exc:
            _abandon(self._conn)  # a late reply must not be read as the answer to the next request
            self.healthy[self.url] = False
            raise RemoteTimeout(f"no reply from {self.url} within {self.request_timeout_s} s") from exc
        if isinstance(reply, str):
            raise RuntimeError(f"inference server refused the request: {reply}")
        return wire.unpackb(reply)

    def infer(
        self, obs: Any, prev_chunk: np.ndarray | None, inference_delay: int, execution_horizon: int
    ) -> np.ndarray:
        if self.observation_spec is not None:
            obs = check_observation(self.observation_spec, obs)  # RequestError here, not a dropped connection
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
                if len(self.urls) == 1 or attempt == self.max_retries:
                    raise  # the connection is closed: the next call reconnects
                self._next_replica()  # a late replica: resend to the next one
                self._conn, self.metadata = self._connect(deadline)
                self.reconnects += 1
            except (ConnectionClosed, OSError) as exc:
                if attempt == self.max_retries:
                    raise RemoteDropped(
                        f"{self.url} closed the connection on this request {attempt + 1} times; not retrying"
                    ) from exc
                self._next_replica()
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
        self._closed.set()
        self._conn.close()


def _abandon(conn: ClientConnection) -> None:
    """Drop a connection without the closing handshake: a hung server would never answer it."""
    conn.close_socket()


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
