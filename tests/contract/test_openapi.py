"""``openapi.yaml`` is the contract: always equal to what the app generates and serves."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

import pytest
import yaml
from fastapi.routing import APIRoute
from starlette.routing import BaseRoute

from reward_service.app import create_app
from reward_service.cli import openapi_yaml
from reward_service.config import Settings
from tests.paths import REPO

from .conftest import Api

OPENAPI_FILE = REPO / "openapi.yaml"
ERROR_REF = "#/components/schemas/ErrorResponse"
HTTP_METHODS = {"get", "put", "post", "delete", "patch", "head", "options", "trace"}


@pytest.fixture(scope="module")
def committed() -> dict[str, Any]:
    return yaml.safe_load(OPENAPI_FILE.read_text("utf-8"))


def _operations(spec: dict[str, Any]) -> list[tuple[str, str, dict[str, Any]]]:
    return [
        (path, method, operation)
        for path, item in spec["paths"].items()
        for method, operation in item.items()
        if method in HTTP_METHODS
    ]


def test_openapi_committed_file_is_current() -> None:
    assert OPENAPI_FILE.read_text("utf-8") == openapi_yaml(), (
        "openapi.yaml is out of date: run `reward-service openapi`"
    )


def _api_routes(routes: Iterable[BaseRoute]) -> Iterator[APIRoute]:
    """Every APIRoute, also inside included routers (newer FastAPI keeps them nested)."""
    for route in routes:
        if isinstance(route, APIRoute):
            yield route
            continue
        nested = getattr(route, "original_router", None) or route
        yield from _api_routes(getattr(nested, "routes", ()))


def test_openapi_every_route_has_an_operation_id(committed: dict[str, Any]) -> None:
    app = create_app(Settings(checkpoint="synthetic:0"))
    routes = [route for route in _api_routes(app.routes) if route.include_in_schema]  # not pages
    assert {route.path for route in routes} == set(committed["paths"])
    missing = [route.path for route in routes if not route.operation_id]
    assert not missing, f"routes without operation_id: {missing}"
    ids = [route.operation_id for route in routes]
    assert len(ids) == len(set(ids)), ids


def test_openapi_operations_cover_the_contract(committed: dict[str, Any]) -> None:
    operations = {(path, method): op for path, method, op in _operations(committed)}
    expected = {
        ("/v1/rewards", "post"),
        ("/v1/targets", "post"),
        ("/v1/mineclip-rewards", "post"),
        ("/v1/model", "get"),
        ("/v1/visualize", "post"),
        ("/healthz", "get"),
        ("/readyz", "get"),
        ("/metrics", "get"),
    }
    assert expected <= set(operations), sorted(set(expected) - set(operations))
    for (path, method), operation in operations.items():
        assert operation.get("operationId"), (path, method)


def test_openapi_has_request_and_error_schemas(committed: dict[str, Any]) -> None:
    schemas = committed["components"]["schemas"]
    for name in ("RewardsRequest", "RewardsResponse", "MineclipRewardsRequest", "ErrorResponse"):
        assert name in schemas, name
    request = schemas["RewardsRequest"]
    assert "frames" in request["required"]
    for field in ("frames", "instruction", "instructions", "target", "targets", "options"):
        assert field in request["properties"], field
    assert "error" in schemas["ErrorResponse"]["properties"]
    body = schemas["ErrorBody"]["properties"]
    assert {"code", "message", "details", "request_id"} <= set(body)


def test_openapi_rewards_documents_both_encodings_and_errors(committed: dict[str, Any]) -> None:
    for path in ("/v1/rewards", "/v1/mineclip-rewards"):
        operation = committed["paths"][path]["post"]
        content = operation["requestBody"]["content"]
        assert {"application/json", "application/msgpack"} <= set(content), path
        for status in ("413", "415", "422", "503"):
            schema = operation["responses"][status]["content"]["application/json"]["schema"]
            assert schema == {"$ref": ERROR_REF}, (path, status, schema)


def test_openapi_served_spec_equals_committed_file(api: Api, committed: dict[str, Any]) -> None:
    response = api.get("/openapi.json")
    assert response.status_code == 200
    assert response.json() == committed
