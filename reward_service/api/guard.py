"""ASGI guard in front of every route: media type (415), body size (413), body deadline (408) and
the bytes all in-flight bodies may hold together (503), before anything parses a body.

Routes that let FastAPI parse the body would otherwise read a body of any size, as slowly as the
client likes, and answer a wrong Content-Type with a confusing validation error. The guard reads
at most ``max_body_bytes`` (refusing on the declared Content-Length or as soon as the stream
exceeds it), within ``body_timeout_s`` of the headers (a body trickled at a few bytes a second
would otherwise hold its connection and its buffer for ever), and only while the bodies held by
every request in flight fit one :class:`BodyBudget`, so many stalled large uploads cannot add up
to the machine's memory. It then hands the buffered body on; the budget is given back when the
request is answered, because the route holds the body until then.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from .codecs import MEDIA_JSON, MSGPACK_ALIASES, media_type
from .errors import send_error

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

BODY_METHODS = frozenset({"POST", "PUT", "PATCH"})


class BodyBudget:
    """Request-body bytes held at once by all in-flight requests of one app.

    Only the event loop touches it (ASGI middleware runs there), so it needs no lock.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self.held = 0

    def take(self, size: int) -> bool:
        """Reserve ``size`` more bytes; ``False`` (nothing reserved) if they do not fit."""
        if self.held + size > self.max_bytes:
            return False
        self.held += size
        return True

    def give_back(self, size: int) -> None:
        self.held -= size


class RequestGuard:
    """Refuse or buffer each request body (see the module docstring).

    Args:
        app: the next ASGI app.
        max_body_bytes: largest body of one request (413 beyond it).
        body_timeout_s: time from the headers to the last body byte (408 and close beyond it).
        budget: bytes all bodies in flight may hold together (503 ``overloaded`` beyond it);
            default: ``max_body_bytes`` × 4.
    """

    def __init__(
        self,
        app: ASGIApp,
        max_body_bytes: int,
        *,
        body_timeout_s: float = 60.0,
        budget: BodyBudget | None = None,
    ) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.body_timeout_s = body_timeout_s
        self.budget = budget or BodyBudget(max_body_bytes * 4)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in BODY_METHODS:
            await self.app(scope, receive, send)
            return
        headers = {key.lower(): value for key, value in scope.get("headers", [])}
        ctype = media_type(headers.get(b"content-type", b"").decode("latin-1"))
        if ctype not in ("", MEDIA_JSON) and ctype not in MSGPACK_ALIASES:
            reason = f"unsupported Content-Type {ctype!r}; use {MEDIA_JSON} or application/msgpack"
            await send_error(scope, send, "unsupported_media_type", reason, {"content_type": ctype})
            return
        declared = headers.get(b"content-length", b"").decode("latin-1")
        if declared.isdigit() and int(declared) > self.max_body_bytes:
            await self._too_large(scope, send, int(declared))
            return
        held = 0
        try:
            chunks: list[bytes] = []
            try:
                async with asyncio.timeout(self.body_timeout_s):
                    while True:
                        message = await receive()
                        if message["type"] == "http.disconnect":
                            return  # the observer records it as 499 (client closed)
                        chunk = message.get("body", b"")
                        if held + len(chunk) > self.max_body_bytes:
                            await self._too_large(scope, send, held + len(chunk))
                            return
                        if not self.budget.take(len(chunk)):
                            await self._over_budget(scope, send)
                            return
                        held += len(chunk)
                        chunks.append(chunk)
                        if not message.get("more_body", False):
                            break
            except TimeoutError:
                await self._too_slow(scope, send, held)
                return
            body = b"".join(chunks)
            chunks.clear()  # the joined copy is the only one the route holds
            await self.app(scope, _replay(body, receive), send)
        finally:
            self.budget.give_back(held)

    async def _too_large(self, scope: Scope, send: Send, size: int) -> None:
        message = f"body is at least {size} bytes; at most {self.max_body_bytes} are allowed"
        details = {"bytes": size, "max": self.max_body_bytes}
        await send_error(scope, send, "payload_too_large", message, details)

    async def _too_slow(self, scope: Scope, send: Send, received: int) -> None:
        message = (
            f"the request body did not arrive within {self.body_timeout_s:g} s of the headers "
            f"({received} bytes received)"
        )
        details = {"bytes_received": received, "body_timeout_s": self.body_timeout_s}
        await send_error(scope, send, "request_timeout", message, details, close=True)

    async def _over_budget(self, scope: Scope, send: Send) -> None:
        message = (
            "too many request bodies are being received at once "
            f"({self.budget.max_bytes} bytes in all); retry shortly"
        )
        details = {"max_buffered_body_bytes": self.budget.max_bytes}
        # The connection stays open: the server reads and drops the rest of the body (a client
        # still sending would otherwise get a reset instead of this answer), within the
        # connection layer's header deadline.
        await send_error(scope, send, "overloaded", message, details)


def _replay(body: bytes, receive: Receive) -> Receive:
    """A ``receive`` that yields the buffered body once, then whatever the client sends next."""
    delivered = False

    async def replay() -> Message:
        nonlocal delivered
        if not delivered:
            delivered = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay
