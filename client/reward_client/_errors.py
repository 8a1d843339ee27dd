"""Exceptions of reward_client, mapped from the service's error envelope.

::

    RewardClientError                  base; ``code``, ``message``, ``details``, ``status``
    ├── BadRequestError                4xx: the request itself is wrong — retrying won't help
    │   ├── NotObjectCentricError      422 not_object_centric: give an explicit target
    │   ├── PayloadTooLargeError       413: fewer frames / smaller images per request
    │   └── UnauthorizedError          401: missing or wrong API key
    ├── UnavailableError               503 / connection failures after the retry budget
    └── ServerError                    5xx other than 503: a bug in the service (report it)
"""

from __future__ import annotations

from typing import Any


class RewardClientError(Exception):
    """Base class: ``code`` is the service's error code (or a client-side one)."""

    def __init__(
        self,
        message: str,
        *,
        code: str = "error",
        status: int | None = None,
        details: dict[str, Any] | None = None,
        request_id: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.code = code
        self.status = status
        self.details = details or {}
        self.request_id = request_id


class BadRequestError(RewardClientError):
    """The service refused the request (4xx); fix the request, do not retry."""


class NotObjectCentricError(BadRequestError):
    """The instruction names no object to approach; pass ``target=`` explicitly."""


class PayloadTooLargeError(BadRequestError):
    """Too many frames, too large images or body; split the request."""


class UnauthorizedError(BadRequestError):
    """The service requires an API key (``api_key=``) and this one is missing or wrong."""


class UnavailableError(RewardClientError):
    """The service could not be reached or stayed overloaded past the retry budget."""


class ServerError(RewardClientError):
    """The service failed (5xx other than 503) — a bug on its side."""


def error_from_response(status: int, body: Any) -> RewardClientError:
    """Build the right exception from a non-2xx response and its (envelope) body."""
    error = body.get("error", {}) if isinstance(body, dict) else {}
    code = str(error.get("code", "http_error"))
    message = str(error.get("message", f"HTTP {status}"))
    kwargs: dict[str, Any] = {
        "code": code,
        "status": status,
        "details": error.get("details") if isinstance(error.get("details"), dict) else {},
        "request_id": error.get("request_id"),
    }
    if status == 503:
        return UnavailableError(message, **kwargs)
    if status >= 500:
        return ServerError(message, **kwargs)
    if code == "not_object_centric":
        return NotObjectCentricError(message, **kwargs)
    if status == 413:
        return PayloadTooLargeError(message, **kwargs)
    if status == 401:
        return UnauthorizedError(message, **kwargs)
    return BadRequestError(message, **kwargs)
