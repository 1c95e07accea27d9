"""Limits on connections, enforced in uvicorn's HTTP protocol, before a request reaches the app.

- A cap on open connections: the one over ``max_connections`` is answered 503
  ``too_many_connections`` and closed as soon as it is accepted, before a byte of it
  is read (so before the Host check and the token: an unauthenticated client cannot
  take the server's file descriptors). The cap is held below the process's open-file
  limit (:func:`connection_cap`).
- A deadline for reading a request: from the moment a connection opens (or the first
  byte of its next request arrives) its request line, headers and body must all be in
  within ``read_timeout`` seconds; otherwise it is answered 408 ``request_timeout``
  and closed. Half-sent or trickled requests are not held.

Between requests, uvicorn's own keep-alive timeout closes an idle connection.
"""
from __future__ import annotations

import asyncio
import logging
import resource
import time
from dataclasses import dataclass
from typing import Any

from app.serve.errors import error_body

#: Defaults of `pipeline serve --max-connections` and `--read-timeout`.
MAX_CONNECTIONS = 512
READ_TIMEOUT = 10.0
#: File descriptors kept free of connections (tables, the KG, logs, the listening socket).
RESERVED_FDS = 64
#: At most one warning per this many seconds about refused connections (an attack must not fill the log).
WARN_EVERY = 10.0

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ConnectionLimits:
    max_connections: int = MAX_CONNECTIONS
    read_timeout: float = READ_TIMEOUT


def connection_cap(wanted: int) -> int:
    """``wanted``, or fewer so that the connections fit the open-file limit with
    :data:`RESERVED_FDS` to spare (0 when even one would not fit)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return wanted
    return max(0, min(wanted, soft - RESERVED_FDS))


def raw_response(status: int, reason: str, code: str, detail: str) -> bytes:
    """A whole HTTP/1.1 response carrying the one error body, that closes the connection."""
    import json

    body = json.dumps(error_body(code, detail), separators=(",", ":")).encode()
    head = (f"HTTP/1.1 {status} {reason}\r\ncontent-type: application/json\r\n"
            f"content-length: {len(body)}\r\nconnection: close\r\n\r\n")
    return head.encode("ascii") + body


class _Warner:
    def __init__(self) -> None:
        self.last = -WARN_EVERY
        self.count = 0

    def __call__(self, message: str) -> None:
        self.count += 1
        now = time.monotonic()
        if now - self.last >= WARN_EVERY:
            log.warning("%s (%d so far)", message, self.count)
            self.last = now


def limited_protocol(base: type[asyncio.Protocol], limits: ConnectionLimits) -> type[asyncio.Protocol]:
    """``base`` (uvicorn's HttpToolsProtocol or H11Protocol) with the cap and the read deadline."""
    busy = raw_response(503, "Service Unavailable", "too_many_connections",
                        f"the service has {limits.max_connections} connections open, its limit: try again shortly")
    late = raw_response(408, "Request Timeout", "request_timeout",
                        f"the request was not received whole within {limits.read_timeout:g} s")
    refused, timed_out = _Warner(), _Warner()

    class Limited(base):  # type: ignore[misc, valid-type]
        _read_timer: asyncio.TimerHandle | None = None

        def connection_made(self, transport: Any) -> None:
            super().connection_made(transport)
            if len(self.connections) > limits.max_connections:
                refused(f"connection refused: {limits.max_connections} connections already open")
                transport.write(busy)
                transport.close()
                return
            self._arm()

        def data_received(self, data: bytes) -> None:
            between = self.cycle is None or self.cycle.response_complete
            super().data_received(data)
            if between:
                self._arm()  # the first bytes of a request: its deadline starts
            cycle = self.cycle
            if cycle is not None and not cycle.response_complete and not cycle.more_body:
                self._disarm()  # the request is in whole

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

        def _arm(self) -> None:
            if self._read_timer is None and not self.transport.is_closing():
                self._read_timer = self.loop.call_later(limits.read_timeout, self._read_timed_out)

        def _disarm(self) -> None:
            if self._read_timer is not None:
                self._read_timer.cancel()
                self._read_timer = None

        def _read_timed_out(self) -> None:
            self._read_timer = None
            if self.transport.is_closing():
                return
            timed_out(f"connection closed: a request not received whole within {limits.read_timeout:g} s")
            cycle = self.cycle
            if cycle is None or cycle.response_complete or not cycle.response_started:
                self.transport.write(late)
            if cycle is not None and not cycle.response_complete:
                cycle.disconnected = True  # the app, if it runs, sees the client gone
                cycle.message_event.set()
            self.transport.close()

    Limited.__name__ = Limited.__qualname__ = f"Limited{base.__name__}"
    return Limited


def http_protocol(limits: ConnectionLimits) -> type[asyncio.Protocol]:
    """uvicorn's fastest installed HTTP/1.1 protocol (httptools, else h11) with ``limits``."""
    try:
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as base
    except ImportError:
        from uvicorn.protocols.http.h11_impl import H11Protocol as base  # type: ignore[assignment]
    return limited_protocol(base, limits)
