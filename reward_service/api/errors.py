"""The one table from domain error code to HTTP status, and the handlers that render the envelope.

Every non-2xx response is ``{"error": {"code", "message", "details", "request_id"}}``: domain
errors, FastAPI's own validation errors, unknown routes, and bugs (500, which says only "internal
error" and the request id — the traceback goes to the log). :func:`error_envelope` is the one
builder of that body: the exception handlers here, the ASGI guards (:func:`send_error`: auth,
media type, body size and deadline) and the connection layer's raw 503/408 all use it.
"""

from __future__ import annotations

import difflib
import json
import logging
import math
import re
import typing
from collections.abc import Awaitable, Callable, Mapping, MutableMapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..errors import (
    CheckpointError,
    InferenceError,
    InvalidInputError,
    NotObjectCentricError,
    NotReadyError,
    OverloadedError,
    PayloadTooLargeError,
    RateLimitedError,
    RewardServiceError,
    UnknownOptionError,
    WeightsFetchError,
)
from ..options import RETRY_AFTER_S
from .schemas import ErrorResponse

log = logging.getLogger(__name__)

STATUS_BY_CODE: dict[str, int] = {
    InvalidInputError.code: 422,
    NotObjectCentricError.code: 422,
    UnknownOptionError.code: 422,
    PayloadTooLargeError.code: 413,
    "unsupported_media_type": 415,
    "not_acceptable": 406,
    "request_timeout": 408,
    "unauthorized": 401,
    "not_found": 404,
    "method_not_allowed": 405,
    "bad_request": 400,
    RateLimitedError.code: 429,
    OverloadedError.code: 503,
    NotReadyError.code: 503,
    InferenceError.code: 500,
    CheckpointError.code: 500,
    WeightsFetchError.code: 500,
    "internal_error": 500,
}

ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorResponse, "description": description}
    for status, description in (
        (408, "the request body did not arrive in time (connection closed)"),
        (413, "payload too large (frames, pixels or bytes over a limit)"),
        (415, "unsupported Content-Type"),
        (422, "invalid input; the message names the problem"),
        (429, "this client's budget of new text encodings is spent (Retry-After set)"),
        (503, "overloaded (Retry-After set) or not ready"),
    )
}


# Only the first few validation errors are returned: a list of 300 000 bad items must not become
# a 24 MB error body.
MAX_REPORTED_ERRORS = 10


def first_errors(errors: list[dict[str, Any]], total: int) -> dict[str, Any]:
    """The ``details`` of a validation failure: the first few of ``total`` errors."""
    details: dict[str, Any] = {"errors": errors[:MAX_REPORTED_ERRORS]}
    if total > MAX_REPORTED_ERRORS:
        details["more_errors"] = total - MAX_REPORTED_ERRORS
    return details


def errors_note(total: int) -> str:
    """Appended to the message when the details do not list every error."""
    if total <= MAX_REPORTED_ERRORS:
        return ""
    return f" ({total} errors; details list the first {MAX_REPORTED_ERRORS})"


PYDANTIC_PREFIXES = ("Value error, ", "Assertion failed, ")
"""What pydantic puts before our validators' own messages: noise to a caller."""


def readable_message(error: Mapping[str, Any], model: type[BaseModel] | None = None) -> str:
    """A pydantic error's message for a caller: our validators' words without pydantic's
    "Value error, " prefix; an unknown field names the valid ones of its object (``model`` is
    the request schema, walked along the error's location); an unknown choice says what came
    and the closest valid one."""
    message = str(error.get("msg", ""))
    for prefix in PYDANTIC_PREFIXES:
        message = message.removeprefix(prefix)
    loc = tuple(error.get("loc", ()))
    given = error.get("input")
    if error.get("type") == "extra_forbidden" and model is not None and loc:
        allowed = _fields_at(model, loc[:-1])
        if allowed:
            name = str(loc[-1])
            hint = _did_you_mean(name, allowed)
            return f"unknown field {name!r}{f' ({hint})' if hint else ''}; valid fields: " + (
                ", ".join(allowed)
            )
    if error.get("type") == "literal_error" and isinstance(given, str) and len(given) <= 64:
        choices = re.findall(r"'([^']*)'", str((error.get("ctx") or {}).get("expected", "")))
        hint = _did_you_mean(given, choices)
        message += f" (got {given!r}{f'; {hint}' if hint else ''})"
    return message


def _did_you_mean(name: str, choices: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, choices, n=1, cutoff=0.6)
    return f"did you mean {close[0]!r}?" if close else ""


def _fields_at(model: type[BaseModel], path: Sequence[Any]) -> list[str]:
    """The field names of the object at ``path`` inside ``model`` (list indices skipped), or
    ``[]`` when the path leads to no model."""
    current: type[BaseModel] | None = model
    for part in path:
        if current is None:
            return []
        if isinstance(part, int) or str(part).isdigit():
            continue
        field = current.model_fields.get(str(part))
        current = _model_in(field.annotation) if field is not None else None
    return list(current.model_fields) if current is not None else []


def _model_in(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside an annotation (``X``, ``X | None``, ``list[X]``, ...)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def request_id(request: Request) -> str | None:
    return getattr(request.state, "request_id", None)


def error_envelope(
    code: str,
    message: str,
    details: dict[str, Any] | None = None,
    request_id: str | None = None,
) -> dict[str, Any]:
    """The body of every non-2xx answer: ``{"error": {code, message, details, request_id}}``.

    The one builder of the envelope: the exception handlers, the ASGI guards (which answer
    before any route runs) and the connection layer (which answers before any request is
    parsed) all call it.
    """
    return {
        "error": {"code": code, "message": message, "details": details or {},
                  "request_id": request_id}
    }  # fmt: skip


def error_json(
    code: str,
    message: str,
    details: dict[str, Any] | None = None,
    request_id: str | None = None,
) -> bytes:
    """:func:`error_envelope` serialised, for answers written below FastAPI."""
    return json.dumps(error_envelope(code, message, details, request_id)).encode()


def retry_after(code: str, retry_after_s: float = RETRY_AFTER_S) -> str | None:
    """The ``Retry-After`` of a refusal the caller should retry (overload, not ready, over the
    text budget): whole seconds, at least one."""
    if code in (OverloadedError.code, NotReadyError.code, RateLimitedError.code):
        return str(max(1, math.ceil(retry_after_s)))
    return None


async def send_error(
    scope: MutableMapping[str, Any],
    send: Callable[[MutableMapping[str, Any]], Awaitable[None]],
    code: str,
    message: str,
    details: dict[str, Any] | None = None,
    *,
    headers: Sequence[tuple[bytes, bytes]] = (),
    close: bool = False,
) -> None:
    """Answer an ASGI request with the envelope directly (the route never runs).

    ``close`` ends the connection after the answer (a body that stalled will never arrive, so
    the connection cannot carry another request).
    """
    rid = scope.get("state", {}).get("request_id")
    body = error_json(code, message, details, rid)
    out = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    if rid:
        out.append((b"x-request-id", rid.encode()))
    again = retry_after(code)
    if again is not None:
        out.append((b"retry-after", again.encode()))
    if close:
        out.append((b"connection", b"close"))
    out.extend(headers)
    status = STATUS_BY_CODE[code]
    await send({"type": "http.response.start", "status": status, "headers": out})
    await send({"type": "http.response.body", "body": body})


def envelope(
    request: Request, status: int, code: str, message: str, details: dict[str, Any] | None = None
) -> JSONResponse:
    headers = {}
    rid = request_id(request)
    if rid:
        headers["X-Request-ID"] = rid
    body = error_envelope(code, message, details, rid)
    return JSONResponse(body, status_code=status, headers=headers)


def _json_safe(value: Any) -> Any:
    """Validation details may hold bytes, NaN or exceptions; make them JSON."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return repr(value)[:200]


def render_domain_error(request: Request, exc: RewardServiceError) -> JSONResponse:
    status = STATUS_BY_CODE.get(exc.code, 500)
    if status >= 500 and exc.code != OverloadedError.code and exc.code != NotReadyError.code:
        log.error("request %s failed: %s: %s", request_id(request), exc.code, exc.message)
    response = envelope(request, status, exc.code, exc.message, _json_safe(exc.details))
    again = retry_after(exc.code, getattr(exc, "retry_after_s", RETRY_AFTER_S))
    if again is not None:
        response.headers["Retry-After"] = again
    return response


def install_error_handlers(app: FastAPI) -> None:
    """Route every failure through the envelope."""

    @app.exception_handler(RewardServiceError)
    async def _domain(request: Request, exc: RewardServiceError) -> JSONResponse:
        return render_domain_error(request, exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        all_errors = exc.errors()
        errors: list[dict[str, Any]] = [
            {"loc": list(err.get("loc", ())), "msg": readable_message(err), "type": err.get("type")}
            for err in all_errors[:MAX_REPORTED_ERRORS]
        ]
        first: dict[str, Any] = errors[0] if errors else {"loc": [], "msg": "invalid request"}
        where = ".".join(str(part) for part in first["loc"])
        message = f"invalid request: {where}: {first['msg']}" if where else first["msg"]
        message += errors_note(len(all_errors))
        details = _json_safe(first_errors(errors, len(all_errors)))
        return envelope(request, 422, "invalid_input", message, details)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400:
            # FastAPI's "error parsing the body" (e.g. a JSON body that is not UTF-8): the same
            # documented 422 invalid_input the routes that parse their own bodies answer.
            message = f"invalid request: body: {exc.detail}"
            return envelope(request, 422, "invalid_input", message)
        code = {404: "not_found", 405: "method_not_allowed", 401: "unauthorized"}.get(
            exc.status_code, "bad_request"
        )
        response = envelope(request, exc.status_code, code, str(exc.detail))
        for name, value in (exc.headers or {}).items():
            response.headers[name] = value
        return response

    @app.exception_handler(Exception)
    async def _bug(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error in request %s", request_id(request))
        return envelope(request, 500, "internal_error", "internal error")
