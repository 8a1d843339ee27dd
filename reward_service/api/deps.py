"""FastAPI dependencies (``Annotated`` aliases) and request-body helpers shared by the routes."""

from __future__ import annotations

from typing import Annotated, Any, TypeVar

from fastapi import Depends, Request
from pydantic import BaseModel, ValidationError

from ..config import Settings
from ..errors import InvalidInputError, NotReadyError
from ..service import RewardService

ModelT = TypeVar("ModelT", bound=BaseModel)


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


def validation_message(exc: ValidationError) -> tuple[str, list[dict[str, Any]]]:
    errors: list[dict[str, Any]] = [
        {"loc": [str(p) for p in err["loc"]], "msg": err["msg"], "type": err["type"]}
        for err in exc.errors(include_url=False, include_input=False)
    ]
    first = errors[0]
    where = ".".join(first["loc"])
    return (f"invalid request: {where}: {first['msg']}" if where else first["msg"]), errors


def validate(model: type[ModelT], data: Any, *, json: bool = False) -> ModelT:
    """Pydantic validation whose failure is an ``InvalidInputError`` naming the field."""
    try:
        return model.model_validate_json(data) if json else model.model_validate(data)
    except ValidationError as exc:
        message, errors = validation_message(exc)
        raise InvalidInputError(message, details={"errors": errors}) from exc
