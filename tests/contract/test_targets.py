"""POST /v1/targets: instruction → target, and its body limits.

Part of the v1 wire contract (DESIGN.md "Wire contract"), against the in-process app and, where
the ``api`` fixture says so, a real server; numbers are checked against the in-process engine.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import httpx
from fastapi.testclient import TestClient

from reward_service.engine import RewardEngine

from .conftest import Api
from .helpers import (
    assert_error,
)

# ------------------------------------------------------------------- other endpoints


def test_targets_resolves_object_centric_instruction(api: Api, engine: RewardEngine) -> None:
    response = api.post("/v1/targets", json={"instruction": "hunt a cow"})
    assert response.status_code == 200, response.text
    assert response.json() == {
        "target": "cow",
        "object_centric": True,
        "source": "rules",
        "resolver": "rules-minecraft",
    }
    wool = api.post("/v1/targets", json={"instruction": "obtain wool with shears"}).json()
    expected = engine.resolver.resolve("obtain wool with shears")
    assert wool == {
        "target": expected.target,
        "object_centric": expected.object_centric,
        "source": expected.source,
        "resolver": expected.resolver,
    }


def test_targets_reports_non_object_centric_task(api: Api) -> None:
    response = api.post("/v1/targets", json={"instruction": "craft a wooden sword"})
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["target"] is None and body["object_centric"] is False
    assert body["source"] in {"rules", "llm"}


def test_targets_wrong_content_type_is_415(run_app: Callable[..., Any]) -> None:
    def scenario(client: TestClient, _app: Any) -> httpx.Response:
        return client.post(
            "/v1/targets", content=b"instruction=hunt", headers={"content-type": "text/plain"}
        )

    assert_error(run_app(scenario), 415, "unsupported_media_type")


def test_targets_body_over_limit_is_413(run_app: Callable[..., Any]) -> None:
    def scenario(client: TestClient, _app: Any) -> httpx.Response:
        return client.post("/v1/targets", json={"instruction": "hunt a cow " * 300})

    assert_error(run_app(scenario, limits={"max_body_bytes": 2048}), 413, "payload_too_large")
