"""A domain error while the service starts is one line, not uvicorn's lifespan traceback.

``serve`` checks the checkpoint before uvicorn starts, but some failures only show while the
weights load inside the ASGI lifespan (a file of unknown md5 that is allowed but corrupt, keys
that do not match). Starlette then hands uvicorn the whole traceback as the failure message.
This wrapper blanks that message when the exception is a :class:`RewardServiceError` and keeps
the error, so the CLI prints its one-line message and exits 2 as it does for a missing file.
Anything else (a bug) keeps its traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from ..errors import RewardServiceError

Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[MutableMapping[str, Any], Receive, Send], Awaitable[None]]


class StartupErrors:
    """ASGI wrapper remembering the domain error that made the lifespan startup fail.

    Attributes:
        error: the :class:`RewardServiceError` of a failed startup, else ``None``.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        self.error: RewardServiceError | None = None

    @property
    def state(self) -> Any:
        """The wrapped app's state (the drain handler reads the service from it)."""
        return getattr(self.app, "state", None)

    async def __call__(self, scope: MutableMapping[str, Any], receive: Receive, send: Send) -> None:
        if scope["type"] != "lifespan":
            await self.app(scope, receive, send)
            return

        async def send_without_domain_traceback(message: Message) -> None:
            # Starlette sends "startup.failed" from inside its except block: the error is current.
            failure = sys.exc_info()[1]
            if message["type"] == "lifespan.startup.failed" and isinstance(
                failure, RewardServiceError
            ):
                self.error = failure
                message = {**message, "message": ""}
            await send(message)

        await self.app(scope, receive, send_without_domain_traceback)
