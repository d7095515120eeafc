"""The server's network edge: deadlines on what a connection sends, TLS, and the bind-address check.

A fleet's server must not be held by a connection that says nothing (an idle timeout), nor by one
that sends a frame a byte at a time (a deadline from a message's first byte to its last), nor by
one that pipelines large frames (``max_queue``: the server stops reading from a connection once a
frame is waiting, so the sender's own socket fills). The websockets library has no per-message
deadline, so ``GuardedConnection`` notes when a frame starts arriving and ``receive`` checks both
deadlines while it waits.
"""

from __future__ import annotations

import asyncio
import ipaddress
import ssl
import time
from typing import Any

from websockets.asyncio.server import ServerConnection


class ConnectionTimeout(Exception):
    """A connection broke a deadline; the text says which (sent to the client as the close reason)."""


class GuardedConnection(ServerConnection):
    """A server connection that knows since when a message has been arriving incompletely."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.partial_since: float | None = None  # time.monotonic() of the first byte of an incomplete message
        self.last_message_at = time.monotonic()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        protocol = self.protocol
        # bytes of a frame not yet parsed, or a fragmented message not yet finished
        partial = bool(getattr(protocol.reader, "buffer", b"")) or getattr(protocol, "current_size", None) is not None
        if not partial:
            self.partial_since = None
        elif self.partial_since is None:
            self.partial_since = time.monotonic()


async def receive(conn: GuardedConnection, idle_timeout_s: float, message_timeout_s: float) -> str | bytes:
    """The next message, or ``ConnectionTimeout`` when none began within ``idle_timeout_s`` of the
    last one or one took longer than ``message_timeout_s`` from its first byte to its last."""
    while True:
        now = time.monotonic()
        if conn.partial_since is not None:
            deadline, why = conn.partial_since + message_timeout_s, f"a message took more than {message_timeout_s:g} s"
        else:
            deadline, why = conn.last_message_at + idle_timeout_s, f"no request for {idle_timeout_s:g} s"
        if now >= deadline:
            raise ConnectionTimeout(why)
        try:
            # cancelling recv() loses no data (websockets' guarantee): wake up to re-check the deadlines
            message = await asyncio.wait_for(conn.recv(), timeout=min(deadline - now, 1.0))
        except TimeoutError:
            continue
        conn.last_message_at = time.monotonic()
        conn.partial_since = None
        return message


def tls_context(cert: str | None, key: str | None) -> ssl.SSLContext | None:
    """A server TLS context from a certificate chain and its private key (``None`` without a
    certificate; ``ServerConfig`` checks that the two are given together)."""
    if cert is None:
        return None
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    context.load_cert_chain(cert, key)
    return context


def is_loopback(host: str) -> bool:
    """Whether a bind address is reachable from this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it resolves to who knows what
        return False
