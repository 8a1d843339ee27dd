"""The error envelope on every route: unknown routes and methods, bugs (500).

Part of the v1 wire contract (DESIGN.md "Wire contract"), against the in-process app and, where
the ``api`` fixture says so, a real server; numbers are checked against the in-process engine.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from reward_service.app import create_app
from reward_service.engine import RewardEngine

from .conftest import Api, make_settings, serve_in_process
from .helpers import (
    HUGE,
    SMALL_RAW,
    assert_error,
    b64,
    bytes_body,
    json_body,
    metric_value,
    png_claiming,
)

OTHER_ERRORS: dict[str, tuple[str, str, dict[str, Any], int, str, tuple[str, ...]]] = {
    "targets_empty_instruction": (
        "POST",
        "/v1/targets",
        json_body({"instruction": ""}),
        422,
        "invalid_input",
        ("instruction",),
    ),
    "targets_unknown_field": (
        "POST",
        "/v1/targets",
        json_body({"instruction": "hunt a cow", "target": "cow"}),
        422,
        "invalid_input",
        ("target",),
    ),
    "targets_invalid_json": (
        "POST",
        "/v1/targets",
        bytes_body(b'{"instruction": ', "application/json"),
        422,
        "invalid_input",
        ("json",),
    ),
    "visualize_not_object_centric": (
        "POST",
        "/v1/visualize",
        json_body({"frame": SMALL_RAW, "instruction": "craft a wooden sword"}),
        422,
        "not_object_centric",
        ("object-centric",),
    ),
    "visualize_instruction_and_target": (
        "POST",
        "/v1/visualize",
        json_body({"frame": SMALL_RAW, "instruction": "hunt a cow", "target": "cow"}),
        422,
        "invalid_input",
        ("exactly one of",),
    ),
    "visualize_undecodable_png": (
        "POST",
        "/v1/visualize",
        json_body({"frame": {"png": b64(png_claiming(16, 16))}, "target": "cow"}),
        422,
        "invalid_input",
        ("png",),
    ),
    "visualize_huge_png_header": (
        "POST",
        "/v1/visualize",
        json_body({"frame": {"png": b64(png_claiming(HUGE, HUGE))}, "target": "cow"}),
        413,
        "payload_too_large",
        ("pixels",),
    ),
    "unknown_route": ("GET", "/v1/nothing-here", {}, 404, "not_found", ()),
    "unknown_route_post": ("POST", "/v2/rewards", json_body({}), 404, "not_found", ()),
    "rewards_wrong_method": ("GET", "/v1/rewards", {}, 405, "method_not_allowed", ()),
    "model_wrong_method": ("DELETE", "/v1/model", {}, 405, "method_not_allowed", ()),
    "healthz_wrong_method": ("POST", "/healthz", {}, 405, "method_not_allowed", ()),
}


@pytest.mark.parametrize("case", list(OTHER_ERRORS.values()), ids=list(OTHER_ERRORS))
def test_errors_use_envelope_on_every_route(api: Api, case: tuple[Any, ...]) -> None:
    method, path, request, status, code, needles = case
    response = api.request(method, path, **request)
    assert_error(response, status, code, *needles)
    if status == 405:
        assert response.headers.get("allow"), response.headers


def test_unhandled_error_is_500_counted_and_keeps_its_request_id(
    engine: RewardEngine, contract_cache_dir: Path
) -> None:
    """A bug inside a route (not a domain error) still gets the envelope, the caller's request
    id, a 500 in the request counter, and leaves the in-flight gauge at 0."""

    async def boom(*_args: Any, **_kwargs: Any) -> Any:
        raise RuntimeError("simulated bug")

    app = create_app(make_settings(contract_cache_dir), engine=engine)
    with serve_in_process(app, raise_server_exceptions=False) as client:
        app.state.service.rewards = boom
        response = client.post(
            "/v1/rewards",
            json={"frames": [SMALL_RAW], "target": "cow"},
            headers={"X-Request-ID": "bug-1"},
        )
        metrics = client.get("/metrics").text
    error = assert_error(response, 500, "internal_error")
    assert error["request_id"] == "bug-1" and "simulated bug" not in response.text
    assert response.headers["x-request-id"] == "bug-1"
    assert (
        metric_value(metrics, "reward_http_requests_total", route="/v1/rewards", status="500") == 1
    )
    assert metric_value(metrics, "reward_in_flight_requests") == 1  # only the /metrics call itself
