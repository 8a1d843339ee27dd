"""Outermost ASGI middleware: request ids, the in-flight gauge, per-route counts and latency.

A plain ASGI class rather than ``@app.middleware("http")``: Starlette's ``BaseHTTPMiddleware``
runs every request through an extra task group and memory streams, a measurable share of a
single-frame request's server time, paid by every RL step.
"""

from __future__ import annotations

import asyncio
import logging
import re
import time
import uuid

from .guard import ASGIApp, Message, Receive, Scope, Send
from .metrics import HANDLE_METHOD, Metrics

log = logging.getLogger("reward_service")

REQUEST_ID = re.compile(r"[A-Za-z0-9._-]{1,64}")
"""Accepted caller request ids; anything else (control characters, quotes, overlong) is
replaced by a fresh id, since ids are echoed in headers and bodies and written to logs."""

METHODS = frozenset(
    {"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS", "TRACE", "CONNECT"}
)
"""Method label values; any other method name counts as ``other`` (one series per odd name
would let a client grow the metrics without bound)."""

HANDLE_SCOPE_KEY = "reward_service.handle_call"
"""Set in the scope of requests a Ray Serve replica makes to its own app for a handle call
(``reward_service.ray``): counted as ``method="handle"``. Only in-process code can set it."""

CLIENT_CLOSED = 499
"""Recorded (never sent) when the client went away before the answer: not the server's fault."""

MAX_LOGGED_PATH = 200


class RequestObserver:
    """Give each HTTP request an id (the caller's ``X-Request-ID`` if it is a plain token, else a
    new one) and measure it.

    The id is stored in ``scope["state"]["request_id"]`` (what ``request.state.request_id``
    reads: error bodies and logs quote it) and echoed in the ``X-Request-ID`` response header.
    """

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        rid = _caller_request_id(scope) or uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = rid
        header = (b"x-request-id", rid.encode("latin-1"))
        status: int | None = None  # set when the answer starts
        disconnected = False

        async def receive_watching() -> Message:
            nonlocal disconnected
            try:
                message = await receive()
            except BaseException:
                # The request's input broke off, which is the client's doing too: Ray Serve's
                # proxy raises its cancelled fetch of the body (TaskCancelledError) here when
                # the client leaves mid-upload, rather than cancelling the request.
                disconnected = True
                raise
            if message["type"] == "http.disconnect":
                disconnected = True
            return message

        async def send_with_id(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                others = [h for h in message.get("headers", []) if h[0].lower() != header[0]]
                message["headers"] = [*others, header]
            await send(message)

        started = time.perf_counter()
        self.metrics.in_flight.inc()
        try:
            await self.app(scope, receive_watching, send_with_id)
        except asyncio.CancelledError:
            # Ray Serve's proxy cancels a replica's request when its client leaves (uvicorn
            # says so with a disconnect message instead): the client's doing, too.
            disconnected = True
            raise
        finally:
            self.metrics.in_flight.dec()
            # No answer: the client left first (499), or the app raised before answering (500).
            recorded = status if status is not None else CLIENT_CLOSED if disconnected else 500
            self._record(scope, recorded, time.perf_counter() - started, rid)

    def _record(self, scope: Scope, status: int, seconds: float, rid: str) -> None:
        route = scope.get("route")
        path = getattr(route, "path", "unmatched")
        method = scope["method"] if scope["method"] in METHODS else "other"
        if scope.get(HANDLE_SCOPE_KEY):
            method = HANDLE_METHOD
        self.metrics.observe_request(path, method, status, seconds)
        if status >= 400:
            log.log(
                logging.DEBUG if _probe_not_ready(path, status) else logging.INFO,
                "request %s %s %s -> %d",
                rid,
                escaped(scope["method"], 32),
                escaped(scope["path"], MAX_LOGGED_PATH),
                status,
            )


PROBE_PATHS = frozenset({"/healthz", "/readyz", "/metrics"})
"""Polled by orchestrators every few seconds: their ordinary answers are not news."""


def _probe_not_ready(path: str, status: int) -> bool:
    """A probe's 503 is readiness saying "not yet" (loading, warming up, draining), one per poll
    for minutes on a cold start: DEBUG, since the warm-up and the drain log their own progress
    at INFO. A probe's other failures (a 500 from ``/metrics``) stay at INFO."""
    return path in PROBE_PATHS and status == 503


def escaped(text: str, limit: int) -> str:
    """``text`` for a log line: at most ``limit`` characters, control characters, backslashes
    and non-ASCII as escapes (a ``%0a`` in a path is a newline once decoded: it must not start
    a forged log line)."""
    shown = text[:limit].encode("unicode_escape").decode("ascii")
    return shown + ("..." if len(text) > limit else "")


def _caller_request_id(scope: Scope) -> str | None:
    for key, value in scope.get("headers", []):
        if key.lower() == b"x-request-id" and value:
            rid = value.decode("latin-1")
            return rid if REQUEST_ID.fullmatch(rid) else None
    return None
