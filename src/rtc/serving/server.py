"""``rtc serve``: a policy server over WebSocket, wire-compatible with openpi's ``WebsocketClientPolicy``.

Protocol (openpi's, extended): on connect the server sends a metadata frame (horizon, action_dim,
methods, model name). Each request is one binary msgpack frame, a map with the observation under
``"state"`` (any pytree of arrays) and, for real-time chunking, an optional ``"rtc"`` map:
``prev_chunk [H, A]``, ``inference_delay``, ``execution_horizon``, ``method``, ``schedule``/beta
are implied by the method. The reply is ``{"actions": [H, A], "server_timing": {...}}`` with
decode / queue / model / encode milliseconds. A bad request gets a *text* frame with the error and
the connection is closed with 1011 (what openpi's client expects); other clients are unaffected.
Every failure takes that one path: a client's mistake gets a message naming the field, anything
else a generic ``internal error (id ...)`` whose detail goes to the server log only, so no
exception text of the model's stack reaches a client. Replies are checked finite and of shape
``[H, A]`` before they are sent.

A fleet shares the server, so no client may stall another:

- **Warm before traffic.** Every method offered (``methods``, default all the policy can run) is
  compiled at start on zeros of the observation spec; until then ``GET /healthz`` answers 503 and
  WebSocket connections are refused with 503, so a client goes to another replica instead of
  waiting on a compilation, and no request ever compiles.
- **Bounded frames, decoded off the event loop.** With an observation spec the largest frame is
  derived from it (``spec.request_limits``: a frame over it is refused by the WebSocket layer
  before it is read) and so are msgpack's limits; decoding and validation run in a worker thread.
- **Per connection:** one request in flight (requests are answered in order), at most one more
  frame buffered (the server stops reading from the socket), an idle timeout and a deadline from a
  message's first byte to its last (``rtc.serving.connections``), and a connection cap (503).
- **A deadline on the model.** A request not answered within ``model_timeout_s`` gets an error;
  while the model thread is stuck past it, ``/healthz`` answers 503 and new connections are
  refused, so clients fail over.

Concurrency: one asyncio task per client; the model runs in one worker thread, so requests from
all clients queue FIFO in front of the model and nothing else; each client's requests are answered
in order. Guided inference (the VJP) runs here, next to the model. Dynamic batching
(``max_batch > 1``): the first request of a method (with or without a previous chunk) waits up to
``batch_window_ms`` for others; the batch runs as one vmapped sampler call with each request's own
noise, delay and execution horizon (``VelocityPolicy.infer_batch``: equal to one call per
request), and the replies go back to their clients, each reply's timing saying the batch size and
the wait.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import dataclasses
import hmac
import http
import json
import logging
import math
import secrets
import signal
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response
from websockets.protocol import State

import rtc
from rtc.methods import POLICY_METHODS, servable
from rtc.runtime.policy import BatchedPolicy, CompilablePolicy, Policy
from rtc.serving import wire
from rtc.serving.connections import ConnectionTimeout, GuardedConnection, is_loopback, receive, tls_context
from rtc.serving.spec import (
    ObservationSpec,
    RequestError,
    check_observation,
    example_observation,
    request_limits,
    spec_to_wire,
)

log = logging.getLogger("rtc.serve")

PolicyFactory = Callable[[str], Policy]  # method -> policy (rtc.serving.policies builds them)


@dataclasses.dataclass(frozen=True)
class ServerConfig:
    host: str = "127.0.0.1"  # loopback unless told otherwise
    port: int = 8000
    token: str | None = None  # clients must send "Authorization: Api-Key <token>"
    max_message_bytes: int = 16 * 1024 * 1024
    inject_latency_ms: float = 0.0  # added before every reply, as the paper's +100/+200 ms
    default_method: str = "rtc"
    max_batch: int = 1  # dynamic batching: up to this many concurrent requests per model call (1: off)
    batch_window_ms: float = 2.0  # how long the first request of a batch waits for others
    methods: tuple[str, ...] = ()  # the methods offered (an allow-list; empty: every one the policy can run)
    warmup: bool = True  # compile every offered method before taking traffic (needs an observation spec)
    model_timeout_s: float = 30.0  # a request not answered within this gets an error; the server reports unhealthy
    max_connections: int = 64  # one more is refused with HTTP 503
    idle_timeout_s: float = 300.0  # a connection that sends no request for this long is closed
    message_timeout_s: float = 10.0  # a message must arrive whole within this of its first byte
    tls_cert: str | None = None  # PEM certificate chain: serve wss:// (with tls_key)
    tls_key: str | None = None  # PEM private key of tls_cert
    allowed_origins: tuple[str, ...] = ()  # accepted Origin headers (browsers send one); empty: any

    def __post_init__(self) -> None:
        if self.max_batch < 1:
            raise ValueError(f"max_batch must be >= 1 (1: no batching), got {self.max_batch}")
        if not 0 <= self.batch_window_ms <= 1000:
            raise ValueError(f"batch_window_ms must be in [0, 1000], got {self.batch_window_ms}")
        for name in ("model_timeout_s", "idle_timeout_s", "message_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0 seconds, got {getattr(self, name)}")
        if self.max_connections < 1:
            raise ValueError(f"max_connections must be >= 1, got {self.max_connections}")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError(f"tls_cert and tls_key go together, got {self.tls_cert!r} and {self.tls_key!r}")

    @property
    def scheme(self) -> str:
        return "ws" if self.tls_cert is None else "wss"


class PolicyServer:
    """Serves one model to many robots. ``factory(method)`` builds the policy for a method (once)."""

    def __init__(
        self,
        factory: PolicyFactory,
        horizon: int,
        action_dim: int,
        model_name: str,
        config: ServerConfig = ServerConfig(),
        observation_spec: ObservationSpec | None = None,
        methods: Sequence[str] | None = None,
    ):
        """``observation_spec``: what ``"state"`` must be (``rtc.serving.spec``); without one any
        pytree of finite numbers is passed on, and each new shape or dtype compiles on the model
        thread. ``methods``: those this model can run (default: ``rtc.methods.servable()``, every
        policy method except training-time RTC and BID against a weak checkpoint)."""
        self.factory, self.horizon, self.action_dim, self.model_name, self.config = (
            factory,
            horizon,
            action_dim,
            model_name,
            config,
        )
        self.observation_spec = observation_spec
        runnable = servable() if methods is None else tuple(methods)
        unknown = [m for m in runnable if m not in POLICY_METHODS]
        if unknown:
            raise ValueError(f"methods must be among {POLICY_METHODS}, got {unknown}")
        offered = [m for m in config.methods if m not in runnable]
        if offered:
            raise ValueError(f"methods {offered} cannot be served by this model, which runs {runnable}")
        self.methods = config.methods or runnable
        if self.config.default_method not in self.methods:
            raise ValueError(f"default_method {self.config.default_method!r} is not among {self.methods}")
        self.max_frame_bytes, self.wire_limits = config.max_message_bytes, wire.Limits()
        if observation_spec is not None:
            spec_bytes, self.wire_limits = request_limits(observation_spec, horizon, action_dim)
            self.max_frame_bytes = min(spec_bytes, config.max_message_bytes)
        self._policies: dict[str, Policy] = {}
        self._pending: dict[tuple[str, bool], list[_Request]] = {}  # batches being gathered (event loop only)
        self._model = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="rtc-model")
        # decoding and validating frames: off the event loop, and never queued behind the model
        self._decoder = concurrent.futures.ThreadPoolExecutor(max_workers=2, thread_name_prefix="rtc-decode")
        self._server: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._listening = threading.Event()
        self._warm = threading.Event()
        self._warmup_error: BaseException | None = None
        self._model_busy_since: float | None = None  # time.monotonic() when the running model call began
        self.port: int | None = None
        self.requests = 0
        self._admitted: set[ServerConnection] = set()  # connections let in and not closed yet (event loop only)
        self.refused_connections = 0  # over the cap, or while not ready
        self.timed_out_connections = 0  # idle, or a message too slow

    # --- validation and inference (model thread) -------------------------------------------
    def metadata(self) -> dict[str, Any]:
        spec = None if self.observation_spec is None else spec_to_wire(self.observation_spec)
        return {
            "horizon": self.horizon,
            "action_dim": self.action_dim,
            "methods": list(self.methods),
            "observation_spec": spec,
            "model": self.model_name,
            "server": f"rtc {rtc.__version__}",
            "default_method": self.config.default_method,
            "batching": {"max_batch": self.config.max_batch, "batch_window_ms": self.config.batch_window_ms},
        }

    def _parse(self, msg: Any, received: float) -> _Request:
        if not isinstance(msg, dict) or "state" not in msg:
            raise RequestError('request must be a map with the observation under "state"')
        opts = msg.get("rtc") or {}
        if not isinstance(opts, dict):
            raise RequestError('"rtc" must be a map')
        # a plain request (openpi's client, a first chunk) names no method: naive, where offered; any
        # other method samples plainly too when it is given no previous chunk
        plain = "naive" if "naive" in self.methods else self.config.default_method
        method = opts.get("method", self.config.default_method if "prev_chunk" in opts else plain)
        if not isinstance(method, str) or method not in self.methods:
            raise RequestError(f"method must be one of {self.methods} (what this model can run), got {method!r:.60}")
        if self.observation_spec is None:
            _check_finite("state", msg["state"])
            state = msg["state"]
        else:
            state = check_observation(self.observation_spec, msg["state"])
        prev = opts.get("prev_chunk")
        d = _int_field(opts, "inference_delay", 0)
        s = _int_field(opts, "execution_horizon", self.horizon)
        if prev is not None:
            if not isinstance(prev, np.ndarray) or prev.dtype.kind != "f":
                raise RequestError("prev_chunk must be a float array")
            if prev.shape != (self.horizon, self.action_dim):
                raise RequestError(f"prev_chunk must have shape {(self.horizon, self.action_dim)}, got {prev.shape}")
            try:
                rtc.validation.check_chunk_args(d, s, self.horizon)
            except ValueError as exc:
                raise RequestError(str(exc)) from exc
            if not np.all(np.isfinite(prev[: self.horizon - s])):
                raise RequestError("prev_chunk has NaN or inf inside the overlap")
        return _Request(state, prev, d, s, method, received)

    def _run(self, batch: list[_Request], dispatched: float) -> list[dict[str, Any] | Exception]:
        """Model thread: one call for the whole batch when the policy batches (``BatchedPolicy``),
        else one per request; a reply per request, or the error that request gets."""
        start = time.perf_counter()
        self._model_busy_since = time.monotonic()
        try:
            chunks = self._infer(batch)
        finally:
            self._model_busy_since = None
        done = time.perf_counter()
        replies: list[dict[str, Any] | Exception] = []
        for request, chunk in zip(batch, chunks, strict=True):
            if isinstance(chunk, Exception):
                replies.append(chunk)
                continue
            chunk = np.asarray(chunk, dtype=np.float32)
            if chunk.shape != (self.horizon, self.action_dim):
                replies.append(
                    RuntimeError(f"the policy answered shape {chunk.shape}, not {(self.horizon, self.action_dim)}")
                )
                continue
            if not np.all(np.isfinite(chunk)):
                replies.append(
                    RequestError("the policy produced NaN or inf actions for this request (is the state in range?)")
                )
                continue
            timing = {
                "queue_ms": (start - request.received) * 1e3,  # includes the batch wait
                "batch_wait_ms": (dispatched - request.received) * 1e3,
                "batch_size": len(batch),
                "infer_ms": (done - start) * 1e3,
            }
            replies.append({"actions": chunk, "method": request.method, "server_timing": timing})
        return replies

    def _policy(self, method: str) -> Policy:
        if method not in self._policies:
            self._policies[method] = self.factory(method)
        return self._policies[method]

    def _infer(self, batch: list[_Request]) -> list[Any]:
        """The batch's chunks, or for a request the model failed on, the exception it raised. A
        batched call that raises is answered again one request at a time, so the one robot whose
        input the model cannot take gets the error and the others their chunks."""
        policy = self._policy(batch[0].method)
        if len(batch) > 1 and isinstance(policy, BatchedPolicy):
            prevs = None if batch[0].prev is None else [r.prev for r in batch]
            try:
                return list(
                    policy.infer_batch([r.obs for r in batch], prevs, [r.d for r in batch], [r.s for r in batch])
                )
            except Exception as exc:
                log.warning("a batch of %d failed (%r); answering its requests one at a time", len(batch), exc)
        return [self._infer_one(policy, r) for r in batch]

    @staticmethod
    def _infer_one(policy: Policy, request: _Request) -> Any:
        try:
            return policy.infer(request.obs, request.prev, request.d, request.s)
        except Exception as exc:
            return exc

    def _compile(self, obs: Any, methods: Sequence[str]) -> None:
        """Model thread: each method on ``obs``, plain and guided, at every padded batch size up to
        ``max_batch`` (the sizes ``VelocityPolicy.infer_batch`` compiles)."""
        prev = np.zeros((self.horizon, self.action_dim), np.float32)
        sizes = [1 << i for i in range(max(self.config.max_batch - 1, 0).bit_length() + 1)]
        for method in methods:
            if method not in self.methods:
                raise ValueError(f"method {method!r} is not among {self.methods}")
            started = time.perf_counter()
            policy = self._policy(method)
            if isinstance(policy, CompilablePolicy):  # draws no noise: replies stay those of a fresh policy
                policy.compile(obs, sizes if self.config.max_batch > 1 else ())
            else:
                batch = [_Request(obs, p, 1, max(1, self.horizon // 2), method, 0.0) for p in (None, prev)]
                for size in sizes if self.config.max_batch > 1 else [1]:
                    for one in batch:
                        failed = [r for r in self._run([one] * size, 0.0) if isinstance(r, Exception)]
                        if failed:  # a model that fails on the example observation is not ready
                            raise failed[0]
            log.info("warmed up %s in %.1f s", method, time.perf_counter() - started)

    def warm_up(self, obs: Any = None, methods: Sequence[str] | None = None) -> None:
        """Compile before robots connect, so no request pays for a compilation: ``methods``
        (default: every offered one) on ``obs`` (default: zeros of the observation spec)."""
        if obs is None:
            if self.observation_spec is None:
                raise ValueError("warm_up needs an observation (obs=...) when the policy has no observation spec")
            obs = example_observation(self.observation_spec)
        self._model.submit(self._compile, obs, list(methods or self.methods)).result()

    def _start_warm_up(self) -> None:
        """At start: warm every offered method in the background; the server is ready once done."""
        if not self.config.warmup:
            self._warm.set()
            return
        if self.observation_spec is None:
            log.warning("no observation spec: cannot warm up, each method compiles on its first request")
            self._warm.set()
            return
        obs = example_observation(self.observation_spec)
        started = time.perf_counter()

        def done(job: concurrent.futures.Future) -> None:
            self._warmup_error = job.exception()
            if self._warmup_error is not None:
                log.error("warm-up failed, the server stays unready: %r", self._warmup_error)
                return
            log.info("ready: %d methods warmed up in %.1f s", len(self.methods), time.perf_counter() - started)
            self._warm.set()

        self._model.submit(self._compile, obs, list(self.methods)).add_done_callback(done)

    def not_ready_because(self) -> str | None:
        """Why the server takes no traffic now (``None``: it does): warming up, or the model stuck."""
        if self._warmup_error is not None:
            return f"warm-up failed: {self._warmup_error!r:.200}"
        if not self._warm.is_set():
            return "warming up"
        busy = self._model_busy_since
        if busy is not None and time.monotonic() - busy > self.config.model_timeout_s:
            return f"the model has not answered for over {self.config.model_timeout_s:g} s"
        return None

    def wait_ready(self, timeout: float | None = None) -> PolicyServer:
        """Block until warm-up is done (``TimeoutError`` after ``timeout`` s; ``RuntimeError`` if it failed)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._warm.wait(0.05):
            if self._warmup_error is not None:
                raise RuntimeError("warm-up failed") from self._warmup_error
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"the server was not warmed up within {timeout} s")
        return self

    # --- dynamic batching (event loop) ------------------------------------------------------
    async def _submit(self, request: _Request) -> dict[str, Any]:
        """Queue ``request`` for the model: alone, or with the concurrent requests of the same
        method (and with or without a previous chunk) that arrive within the batch window."""
        loop = asyncio.get_running_loop()
        request.reply = loop.create_future()
        key = (request.method, request.prev is not None)
        batch = self._pending.setdefault(key, [])
        batch.append(request)
        if len(batch) >= self.config.max_batch:
            self._dispatch(key, batch)
        elif len(batch) == 1:
            loop.call_later(self.config.batch_window_ms / 1e3, self._dispatch, key, batch)
        try:
            return await asyncio.wait_for(request.reply, self.config.model_timeout_s)
        except TimeoutError:
            raise ModelTimeout(
                f"the model did not answer within {self.config.model_timeout_s:g} s; try another replica"
            ) from None

    def _dispatch(self, key: tuple[str, bool], batch: list[_Request]) -> None:
        if self._pending.get(key) is not batch:  # already sent when it filled up
            return
        del self._pending[key]
        job = asyncio.get_running_loop().run_in_executor(self._model, self._run, batch, time.perf_counter())

        def scatter(done: asyncio.Future) -> None:
            failed = done.exception()
            for request, reply in zip(batch, [failed] * len(batch) if failed else done.result(), strict=True):
                if request.reply.done():  # the client went away
                    continue
                if isinstance(reply, Exception):
                    request.reply.set_exception(reply)
                else:
                    request.reply.set_result(reply)

        job.add_done_callback(scatter)

    # --- the network side (event loop) ------------------------------------------------------
    async def _health_and_auth(self, conn: ServerConnection, request: Request) -> Response | None:
        unready = self.not_ready_because()
        if request.path == "/healthz":
            if unready is not None:
                return conn.respond(http.HTTPStatus.SERVICE_UNAVAILABLE, f"not ready: {unready}\n")
            return conn.respond(http.HTTPStatus.OK, "ok\n")
        if self.config.token is not None:
            # bytes, not str: compare_digest refuses non-ASCII strings (a header may hold anything)
            given = request.headers.get("Authorization", "").encode("utf-8", "surrogateescape")
            if not hmac.compare_digest(given, f"Api-Key {self.config.token}".encode()):
                return conn.respond(http.HTTPStatus.UNAUTHORIZED, "missing or wrong token\n")
        if request.path == "/metadata":  # the first frame's metadata, for tools that do not speak WebSocket
            response = conn.respond(http.HTTPStatus.OK, json.dumps(self.metadata()) + "\n")
            del response.headers["Content-Type"]  # respond() made it text/plain
            response.headers["Content-Type"] = "application/json"
            return response
        if unready is not None:
            self.refused_connections += 1
            return conn.respond(http.HTTPStatus.SERVICE_UNAVAILABLE, f"not ready: {unready}\n")
        # counted from admission, not from websockets' own set: a connection joins that only after
        # its handshake, so back-to-back handshakes could all pass a check against it
        self._admitted = {c for c in self._admitted if c.protocol.state is not State.CLOSED}
        if len(self._admitted) >= self.config.max_connections:
            self.refused_connections += 1
            log.warning("refused %s: %d connections open", conn.remote_address, self.config.max_connections)
            return conn.respond(
                http.HTTPStatus.SERVICE_UNAVAILABLE, f"too many connections (max {self.config.max_connections})\n"
            )
        self._admitted.add(conn)
        return None

    def _decode(self, frame: str | bytes) -> _Request:
        """Decoder thread: a frame as a checked request."""
        if not isinstance(frame, bytes):
            raise RequestError("requests must be binary msgpack frames")
        msg = wire.unpackb(frame, self.wire_limits)
        return self._parse(msg, time.perf_counter())

    async def _handle(self, conn: GuardedConnection) -> None:
        await conn.send(wire.packb(self.metadata()))
        loop = asyncio.get_running_loop()
        try:
            while True:
                try:
                    frame = await receive(conn, self.config.idle_timeout_s, self.config.message_timeout_s)
                except ConnectionTimeout as exc:
                    self.timed_out_connections += 1
                    log.info("closing %s: %s", conn.remote_address, exc)
                    await conn.close(1008, str(exc))
                    return
                t0 = time.perf_counter()
                try:
                    request = await loop.run_in_executor(self._decoder, self._decode, frame)
                    t1 = request.received
                    reply = await self._submit(request)
                except (wire.WireError, RequestError) as exc:  # the client's mistake: say what it was
                    log.warning("bad request from %s: %s", conn.remote_address, exc)
                    await self._refuse(conn, str(exc))
                    return
                except ModelTimeout as exc:
                    log.error("request from %s: %s", conn.remote_address, exc)
                    await self._refuse(conn, str(exc))
                    return
                except Exception:  # a fault on this side: the detail stays in the log
                    error_id = secrets.token_hex(4)
                    log.exception("internal error %s handling a request from %s", error_id, conn.remote_address)
                    await self._refuse(conn, f"internal error (id {error_id}); the server log has the details")
                    return
                if self.config.inject_latency_ms > 0:
                    await asyncio.sleep(self.config.inject_latency_ms / 1e3)
                reply["server_timing"]["decode_ms"] = (t1 - t0) * 1e3
                reply["server_timing"]["injected_ms"] = self.config.inject_latency_ms
                t2 = time.perf_counter()
                wire.packb(reply)  # timed once so the reply can carry its own encode time
                reply["server_timing"]["encode_ms"] = (time.perf_counter() - t2) * 1e3
                self.requests += 1
                await conn.send(wire.packb(reply))
        except ConnectionClosed:
            return

    async def _refuse(self, conn: ServerConnection, message: str) -> None:
        """The one error path: a text frame, then close 1011 (openpi's client reads both)."""
        with contextlib.suppress(ConnectionClosed):
            await conn.send(f"rtc server error: {message}")
            await conn.close(1011, "bad request")

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        if not is_loopback(self.config.host) and self.config.token is None:
            log.warning(
                "serving on %s without a token: anyone who can reach this address can use the model "
                "(set RTC_SERVE_TOKEN, and --tls-cert/--tls-key on a shared network)",
                self.config.host,
            )
        origins = [*self.config.allowed_origins, None] if self.config.allowed_origins else None  # None: no Origin
        async with serve(
            self._handle,
            self.config.host,
            self.config.port,
            process_request=self._health_and_auth,
            max_size=self.max_frame_bytes,
            max_queue=1,  # one frame waiting per connection; then the server stops reading its socket
            close_timeout=1.0,  # a client that does not answer the closing handshake is dropped after this
            compression=None,
            origins=origins,
            ssl=tls_context(self.config.tls_cert, self.config.tls_key),
            create_connection=GuardedConnection,
        ) as server:
            self._server = server
            self.port = server.sockets[0].getsockname()[1]
            self._start_warm_up()
            if threading.current_thread() is threading.main_thread():
                # Ctrl-C and SIGTERM (docker stop, systemd) close the server from the loop: the
                # clients get a close frame and every task ends. A KeyboardInterrupt from the default
                # handler would land inside whichever task runs (a reply half sent) and leave it
                # with an exception nobody retrieves. This also overrides an inherited SIG_IGN.
                for sig in (signal.SIGINT, signal.SIGTERM):
                    self._loop.add_signal_handler(sig, server.close)
            self._listening.set()
            await server.serve_forever()

    def serve_forever(self) -> None:
        """Block and serve (``rtc serve``); Ctrl-C or SIGTERM stops it quietly when this is the
        main thread (a server on another thread stops with ``stop()``)."""
        with contextlib.suppress(asyncio.CancelledError, KeyboardInterrupt):
            asyncio.run(self._serve())

    def start(self, wait_ready: bool = True, timeout: float = 600.0) -> PolicyServer:
        """Serve from a background thread (tests, benchmarks); ``port=0`` picks a free port. With
        ``wait_ready``, return once the warm-up is done (``wait_ready()`` waits later)."""
        self._thread = threading.Thread(target=self.serve_forever, name="rtc-serve", daemon=True)
        self._thread.start()
        if not self._listening.wait(10):
            raise RuntimeError("server did not start within 10 s")
        return self.wait_ready(timeout) if wait_ready else self

    @property
    def url(self) -> str:
        """Where a client on this machine reaches the server (``ws://`` or ``wss://``)."""
        host = "127.0.0.1" if self.config.host in ("", "0.0.0.0") else self.config.host
        return f"{self.config.scheme}://{host}:{self.port}"

    def stop(self) -> None:
        if self._loop is not None and self._server is not None:
            self._loop.call_soon_threadsafe(self._server.close)
        if self._thread is not None:
            self._thread.join(5)
        self._model.shutdown(wait=False, cancel_futures=True)
        self._decoder.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> PolicyServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class ModelTimeout(TimeoutError):
    """The model did not answer a request within ``model_timeout_s``."""


@dataclasses.dataclass(eq=False)
class _Request:
    """One parsed request on its way to the model."""

    obs: Any
    prev: np.ndarray | None
    d: int
    s: int
    method: str
    received: float  # perf_counter after decoding
    reply: asyncio.Future | None = None


def _int_field(opts: dict[str, Any], name: str, default: int) -> int:
    """An integer option: a Python or NumPy integer, nothing that merely converts to one."""
    value = opts.get(name, default)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise RequestError(f"{name} must be an integer, got {type(value).__name__} {value!r:.40}")
    return int(value)


def _check_finite(name: str, tree: Any, depth: int = 0) -> None:
    """Every number in the observation is of a supported kind and finite (arrays, NumPy scalars,
    Python floats), and the tree is at most 32 levels deep."""
    if depth > 32:
        raise RequestError(f"{name} is nested more than 32 levels deep")
    if isinstance(tree, dict):
        for k, v in tree.items():
            _check_finite(f"{name}.{k}", v, depth + 1)
    elif isinstance(tree, (list, tuple)):
        for i, v in enumerate(tree):
            _check_finite(f"{name}[{i}]", v, depth + 1)
    elif isinstance(tree, (np.ndarray, np.generic)):
        if tree.dtype.kind not in "fiub":
            raise RequestError(f"{name} has unsupported dtype {tree.dtype}")
        if tree.dtype.kind == "f" and not np.all(np.isfinite(tree)):
            raise RequestError(f"{name} contains NaN or inf")
    elif isinstance(tree, float) and not math.isfinite(tree):
        raise RequestError(f"{name} is not finite")
