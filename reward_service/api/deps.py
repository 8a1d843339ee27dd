"""FastAPI dependencies (``Annotated`` aliases) and request-body helpers shared by the routes."""

from __future__ import annotations

from typing import Annotated, Any, TypeVar

from fastapi import Depends, Request
from pydantic import BaseModel, ValidationError

from ..config import Settings
from ..errors import InvalidInputError, NotReadyError
from ..serving.service import RewardService
from .codecs import MsgpackLimits, check_json_values, unpack_msgpack
from .errors import MAX_REPORTED_ERRORS, errors_note, first_errors, readable_message

ModelT = TypeVar("ModelT", bound=BaseModel)

# Bodies up to this size are parsed on the event loop (a thread hop costs more); larger ones in a
# thread, so one big body cannot hold up every other request while it is parsed.
INLINE_PARSE_BYTES = 256 * 1024


async def get_service(request: Request) -> RewardService:
    service = getattr(request.app.state, "service", None)
    if service is None:
        raise NotReadyError("the model is still loading")
    return service


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


# async (not def) so FastAPI does not hop to its thread pool for them on every request.
ServiceDep = Annotated[RewardService, Depends(get_service)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def validation_message(
    exc: ValidationError, model: type[BaseModel] | None = None
) -> tuple[str, dict[str, Any]]:
    """The message (naming the first error's field) and the details of a validation failure
    (``model``, the schema validated against, lets an unknown field list the valid ones)."""
    errors: list[dict[str, Any]] = [
        {
            "loc": [str(p) for p in err["loc"]],
            "msg": readable_message(err, model),  # the input is read, never echoed whole
            "type": err["type"],
        }
        for err in exc.errors(include_url=False)[: MAX_REPORTED_ERRORS + 1]
    ]
    first = errors[0]
    where = ".".join(first["loc"])
    message = f"invalid request: {where}: {first['msg']}" if where else first["msg"]
    return message + errors_note(exc.error_count()), first_errors(errors, exc.error_count())


def validate(model: type[ModelT], data: Any, *, json: bool = False) -> ModelT:
    """Pydantic validation whose failure is an ``InvalidInputError`` naming the field."""
    try:
        return model.model_validate_json(data) if json else model.model_validate(data)
    except ValidationError as exc:
        message, details = validation_message(exc, model)
        raise InvalidInputError(message, details=details) from exc


async def parse_json(
    service: RewardService, model: type[ModelT], body: bytes, *, max_values: int
) -> ModelT:
    """A JSON body validated against ``model``: bounded before parsing, big ones on the
    service's decoding threads (not asyncio's shared default executor)."""
    check_json_values(body, max_values)
    if len(body) <= INLINE_PARSE_BYTES:
        return validate(model, body, json=True)
    return await service.in_decode_pool(validate, model, body, json=True)


async def parse_msgpack(
    service: RewardService, body: bytes, limits: MsgpackLimits
) -> dict[str, Any]:
    """A msgpack body unpacked within ``limits``, big ones on the service's decoding threads."""
    if len(body) <= INLINE_PARSE_BYTES:
        return unpack_msgpack(body, limits)
    return await service.in_decode_pool(unpack_msgpack, body, limits)
