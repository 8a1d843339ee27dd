"""Optional API keys: when any are configured, every route except the health checks needs one.

Keys come as ``Authorization: Bearer <key>`` or ``X-API-Key: <key>`` and are compared in
constant time against every configured key (no early exit that leaks which prefix matched).
Failures get a bare 401 — no hint whether the key was missing, malformed or wrong — and keys are
never logged.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Sequence

from ..text.budget import client_key
from .errors import send_error
from .guard import ASGIApp, Receive, Scope, Send

OPEN_PATHS = frozenset({"/healthz", "/readyz", "/"})
# The inspector page and its assets hold no data: they load without a key, and the page asks
# for one when the API answers 401.
OPEN_PREFIXES = ("/inspector/",)


def presented_key(headers: dict[bytes, bytes]) -> bytes | None:
    authorization = headers.get(b"authorization", b"")
    if authorization[:7].lower() == b"bearer ":
        return authorization[7:].strip()
    return headers.get(b"x-api-key")


def key_matches(presented: bytes, keys: Sequence[bytes]) -> bool:
    matched = False
    for key in keys:  # no short-circuit: time does not depend on which key matched
        matched |= hmac.compare_digest(presented, key)
    return matched


class ApiKeyAuth:
    def __init__(self, app: ASGIApp, keys: Sequence[str]) -> None:
        self.app = app
        self.keys = [key.encode() for key in keys]

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        path = scope.get("path", "")
        if scope["type"] != "http" or path in OPEN_PATHS or path.startswith(OPEN_PREFIXES):
            await self.app(scope, receive, send)
            return
        headers = {key.lower(): value for key, value in scope.get("headers", [])}
        presented = presented_key(headers)
        if presented is not None and key_matches(presented, self.keys):
            # the client, for per-client budgets (text/budget.py): a digest, never the key itself
            client_key.set(hashlib.sha256(presented).hexdigest()[:16])
            await self.app(scope, receive, send)
            return
        await send_error(
            scope, send, "unauthorized", "unauthorized", headers=[(b"www-authenticate", b"Bearer")]
        )
