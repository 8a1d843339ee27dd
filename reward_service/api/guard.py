"""ASGI guard in front of every route: body size (413) and media type (415), before parsing.

Routes that let FastAPI parse the body would otherwise read a body of any size, and answer a
wrong Content-Type with a confusing validation error. The guard reads at most
``max_body_bytes`` (refusing on the declared Content-Length or as soon as the stream exceeds it)
and hands the buffered body on.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from .codecs import MEDIA_JSON, MSGPACK_ALIASES, media_type

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

BODY_METHODS = frozenset({"POST", "PUT", "PATCH"})


class RequestGuard:
    def __init__(self, app: ASGIApp, max_body_bytes: int) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in BODY_METHODS:
            await self.app(scope, receive, send)
            return
        headers = {key.lower(): value for key, value in scope.get("headers", [])}
        ctype = media_type(headers.get(b"content-type", b"").decode("latin-1"))
        if ctype not in ("", MEDIA_JSON) and ctype not in MSGPACK_ALIASES:
            reason = f"unsupported Content-Type {ctype!r}; use {MEDIA_JSON} or application/msgpack"
            await _refuse(
                scope, send, 415, "unsupported_media_type", reason, {"content_type": ctype}
            )
            return
        declared = headers.get(b"content-length", b"").decode("latin-1")
        if declared.isdigit() and int(declared) > self.max_body_bytes:
            await self._too_large(scope, send, int(declared))
            return
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                await self._too_large(scope, send, size)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        delivered = False

        async def replay() -> Message:
            nonlocal delivered
            if not delivered:
                delivered = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _too_large(self, scope: Scope, send: Send, size: int) -> None:
        message = f"body is at least {size} bytes; at most {self.max_body_bytes} are allowed"
        details = {"bytes": size, "max": self.max_body_bytes}
        await _refuse(scope, send, 413, "payload_too_large", message, details)


async def _refuse(
    scope: Scope, send: Send, status: int, code: str, message: str, details: dict[str, Any]
) -> None:
    """Answer with the error envelope directly (the route never runs)."""
    request_id = scope.get("state", {}).get("request_id")
    error = {"code": code, "message": message, "details": details, "request_id": request_id}
    body = json.dumps({"error": error}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    if request_id:
        headers.append((b"x-request-id", request_id.encode()))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})
