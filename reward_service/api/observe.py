"""Outermost ASGI middleware: request ids, the in-flight gauge, per-route counts and latency.

A plain ASGI class rather than ``@app.middleware("http")``: Starlette's ``BaseHTTPMiddleware``
runs every request through an extra task group and memory streams, a measurable share of a
single-frame request's server time, paid by every RL step.
"""

from __future__ import annotations

import logging
import time
import uuid

from .guard import ASGIApp, Message, Receive, Scope, Send
from .metrics import Metrics

log = logging.getLogger("reward_service")

MAX_REQUEST_ID = 64


class RequestObserver:
    """Give each HTTP request an id (the caller's ``X-Request-ID`` or a new one) and measure it.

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
        status = 500  # what the client gets if the app raises before answering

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
            await self.app(scope, receive, send_with_id)
        finally:
            self.metrics.in_flight.dec()
            self._record(scope, status, time.perf_counter() - started, rid)

    def _record(self, scope: Scope, status: int, seconds: float, rid: str) -> None:
        route = scope.get("route")
        path = getattr(route, "path", "unmatched")
        self.metrics.requests.labels(path, scope["method"], str(status)).inc()
        self.metrics.latency.labels(path).observe(seconds)
        if status >= 400:
            log.info("request %s %s %s -> %d", rid, scope["method"], scope["path"], status)


def _caller_request_id(scope: Scope) -> str | None:
    for key, value in scope.get("headers", []):
        if key.lower() == b"x-request-id" and value:
            return value.decode("latin-1")[:MAX_REQUEST_ID]
    return None
