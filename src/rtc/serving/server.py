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
``[H, A]`` before they are sent. ``GET /healthz`` answers 200.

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

import rtc
from rtc.methods import POLICY_METHODS, servable
from rtc.runtime.policy import BatchedPolicy, Policy
from rtc.serving import wire
from rtc.serving.spec import ObservationSpec, RequestError, check_observation, spec_to_wire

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

    def __post_init__(self) -> None:
        if self.max_batch < 1:
            raise ValueError(f"max_batch must be >= 1 (1: no batching), got {self.max_batch}")
        if not 0 <= self.batch_window_ms <= 1000:
            raise ValueError(f"batch_window_ms must be in [0, 1000], got {self.batch_window_ms}")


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
        self.methods = servable() if methods is None else tuple(methods)
        unknown = [m for m in self.methods if m not in POLICY_METHODS]
        if unknown:
            raise ValueError(f"methods must be among {POLICY_METHODS}, got {unknown}")
        if self.config.default_method not in self.methods:
            raise ValueError(f"default_method {self.config.default_method!r} is not among {self.methods}")
        self._policies: dict[str, Policy] = {}
        self._pending: dict[tuple[str, bool], list[_Request]] = {}  # batches being gathered (event loop only)
        self._model = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="rtc-model")
        self._server: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self.port: int | None = None
        self.requests = 0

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
        method = opts.get("method", self.config.default_method if "prev_chunk" in opts else "naive")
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
        method = batch[0].method
        if method not in self._policies:
            self._policies[method] = self.factory(method)
        policy = self._policies[method]
        if len(batch) > 1 and isinstance(policy, BatchedPolicy):
            prevs = None if batch[0].prev is None else [r.prev for r in batch]
            chunks = list(policy.infer_batch([r.obs for r in batch], prevs, [r.d for r in batch], [r.s for r in batch]))
        else:
            chunks = [policy.infer(r.obs, r.prev, r.d, r.s) for r in batch]
        done = time.perf_counter()
        replies: list[dict[str, Any] | Exception] = []
        for request, chunk in zip(batch, chunks, strict=True):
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
            replies.append({"actions": chunk, "method": method, "server_timing": timing})
        return replies

    def warm_up(self, obs: Any, methods: Sequence[str] | None = None) -> None:
        """Compile before robots connect: each method (default: ``default_method``) on ``obs`` (one
        observation as the spec has it), plain and guided, and every padded batch size up to
        ``max_batch``, so no request pays for a compilation."""
        prev = np.zeros((self.horizon, self.action_dim), np.float32)
        sizes = [1 << i for i in range(max(self.config.max_batch - 1, 0).bit_length() + 1)]

        def compile_all() -> None:
            for method in methods or [self.config.default_method]:
                if method not in self.methods:
                    raise ValueError(f"method {method!r} is not among {self.methods}")
                batch = [_Request(obs, p, 1, max(1, self.horizon // 2), method, 0.0) for p in (None, prev)]
                for size in sizes if self.config.max_batch > 1 else [1]:
                    for one in batch:
                        self._run([one] * size, 0.0)

        self._model.submit(compile_all).result()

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
        return await request.reply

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
        if request.path == "/healthz":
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
        return None

    async def _handle(self, conn: ServerConnection) -> None:
        await conn.send(wire.packb(self.metadata()))
        try:
            async for frame in conn:
                t0 = time.perf_counter()
                try:
                    if not isinstance(frame, bytes):
                        raise RequestError("requests must be binary msgpack frames")
                    msg = wire.unpackb(frame)
                    t1 = time.perf_counter()
                    reply = await self._submit(self._parse(msg, t1))
                except (wire.WireError, RequestError) as exc:  # the client's mistake: say what it was
                    log.warning("bad request from %s: %s", conn.remote_address, exc)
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
        async with serve(
            self._handle,
            self.config.host,
            self.config.port,
            process_request=self._health_and_auth,
            max_size=self.config.max_message_bytes,
            compression=None,
        ) as server:
            self._server = server
            self.port = server.sockets[0].getsockname()[1]
            if threading.current_thread() is threading.main_thread():
                # Ctrl-C and SIGTERM (docker stop, systemd) close the server from the loop: the
                # clients get a close frame and every task ends. A KeyboardInterrupt from the default
                # handler would land inside whichever task runs (a reply half sent) and leave it
                # with an exception nobody retrieves. This also overrides an inherited SIG_IGN.
                for sig in (signal.SIGINT, signal.SIGTERM):
                    self._loop.add_signal_handler(sig, server.close)
            self._ready.set()
            await server.serve_forever()

    def serve_forever(self) -> None:
        """Block and serve (``rtc serve``); Ctrl-C or SIGTERM stops it quietly when this is the
        main thread (a server on another thread stops with ``stop()``)."""
        with contextlib.suppress(asyncio.CancelledError, KeyboardInterrupt):
            asyncio.run(self._serve())

    def start(self) -> PolicyServer:
        """Serve from a background thread (tests, benchmarks); ``port=0`` picks a free port."""
        self._thread = threading.Thread(target=self.serve_forever, name="rtc-serve", daemon=True)
        self._thread.start()
        if not self._ready.wait(10):
            raise RuntimeError("server did not start within 10 s")
        return self

    def stop(self) -> None:
        if self._loop is not None and self._server is not None:
            self._loop.call_soon_threadsafe(self._server.close)
        if self._thread is not None:
            self._thread.join(5)
        self._model.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> PolicyServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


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
