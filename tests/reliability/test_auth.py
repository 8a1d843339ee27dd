"""API keys: health open, everything else 401 without a valid key; keys never logged."""

from __future__ import annotations

import asyncio
import logging

import httpx
import numpy as np
import pytest

from reward_service.app import create_app
from reward_service.backends.mineclip import from_checkpoint
from reward_service.config import Settings
from reward_service.models.config import TINY
from tests.conftest import copy_warm_text

pytestmark = pytest.mark.slow

KEY = "s3cret-key-123"
OTHER = "k3y-other-9"
GOOD = {"Authorization": f"Bearer {KEY}"}


@pytest.fixture(scope="module")
def engine(tmp_path_factory, tiny_warm_text):
    cache = copy_warm_text(tiny_warm_text, tmp_path_factory.mktemp("auth-cache"))
    engine = from_checkpoint("synthetic:0", config=TINY, cache_dir=cache)
    engine.warm_up()
    return engine


def call(engine, settings: Settings, requests):
    async def main():
        app = create_app(settings, engine=engine)
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://t") as client:
                return [
                    await client.request(*r[:2], **(r[2] if len(r) > 2 else {})) for r in requests
                ]

    return asyncio.run(main())


def settings(tmp_path, **auth) -> Settings:
    return Settings(
        checkpoint="synthetic:0",
        model_preset="tiny",
        dtype="float32",
        cache_dir=tmp_path,
        auth=auth,
    )


def body() -> dict:
    frame = np.zeros((160, 256, 3), np.uint8)
    import base64

    return {"frames": [{"raw": base64.b64encode(frame.tobytes()).decode(),
                        "shape": [160, 256, 3]}], "target": "cow"}  # fmt: skip


def test_auth_health_is_open_and_everything_else_needs_a_key(engine, tmp_path, caplog):
    caplog.set_level(logging.DEBUG)
    responses = call(
        engine,
        settings(tmp_path, api_keys=[KEY, OTHER]),
        [
            ("GET", "/healthz"),
            ("GET", "/readyz"),
            ("GET", "/v1/model"),
            ("GET", "/metrics"),
            ("GET", "/openapi.json"),
            ("POST", "/v1/rewards", {"json": body()}),
            ("POST", "/v1/rewards", {"json": body(), "headers": {"Authorization": "Bearer wrong"}}),
            ("POST", "/v1/rewards", {"json": body(), "headers": GOOD}),
            ("POST", "/v1/rewards", {"json": body(), "headers": {"X-API-Key": OTHER}}),
            ("POST", "/v1/targets", {"json": {"instruction": "hunt a cow"},
                                     "headers": {"Authorization": f"bearer {KEY}"}}),
        ],
    )  # fmt: skip
    statuses = [r.status_code for r in responses]
    assert statuses == [200, 200, 401, 401, 401, 401, 401, 200, 200, 200]
    for response in responses[2:7]:
        assert response.json()["error"] == {
            "code": "unauthorized",
            "message": "unauthorized",
            "details": {},
            "request_id": response.json()["error"]["request_id"],
        }
        assert response.headers["www-authenticate"] == "Bearer"
    assert KEY not in caplog.text and OTHER not in caplog.text


def test_auth_keys_from_file_and_env(engine, tmp_path, monkeypatch):
    keys_file = tmp_path / "keys.txt"
    keys_file.write_text("# team keys\nfile-key\n\n")
    monkeypatch.setenv("REWARD_SERVICE_AUTH__API_KEYS", "env-a, env-b")
    configured = Settings(
        checkpoint="synthetic:0", model_preset="tiny", auth={"api_keys_file": keys_file}
    )
    assert configured.auth.keys() == ["env-a", "env-b", "file-key"]
    assert "env-a" not in repr(configured) and "env-a" not in str(configured.model_dump())
    responses = call(
        engine,
        settings(tmp_path, api_keys_file=keys_file),
        [
            ("GET", "/v1/model", {"headers": {"X-API-Key": "file-key"}}),
            ("GET", "/v1/model", {"headers": {"X-API-Key": "file-ke"}}),
        ],
    )
    assert [r.status_code for r in responses] == [200, 401]


def test_auth_off_by_default_and_cors_off_by_default(engine, tmp_path):
    responses = call(
        engine,
        settings(tmp_path),
        [("GET", "/v1/model", {"headers": {"Origin": "http://evil.example"}})],
    )
    assert responses[0].status_code == 200
    assert "access-control-allow-origin" not in responses[0].headers


def test_auth_cors_allows_a_configured_origin_and_no_other(engine, tmp_path):
    allowed, other = "http://inspector.example", "http://evil.example"
    preflight = {"Origin": allowed, "Access-Control-Request-Method": "POST"}
    responses = call(
        engine,
        settings(tmp_path, cors_origins=[allowed]),
        [
            ("GET", "/v1/model", {"headers": {"Origin": allowed}}),
            ("GET", "/v1/model", {"headers": {"Origin": other}}),
            ("OPTIONS", "/v1/rewards", {"headers": preflight}),
            ("OPTIONS", "/v1/rewards", {"headers": {**preflight, "Origin": other}}),
        ],
    )
    assert [r.status_code for r in responses] == [200, 200, 200, 400]
    assert responses[0].headers["access-control-allow-origin"] == allowed
    assert "access-control-allow-origin" not in responses[1].headers
    assert responses[2].headers["access-control-allow-origin"] == allowed
    assert "access-control-allow-origin" not in responses[3].headers


def test_auth_missing_keys_file_is_a_settings_error(tmp_path):
    with pytest.raises(ValueError, match="api_keys_file"):
        Settings(checkpoint="synthetic:0", auth={"api_keys_file": tmp_path / "missing"})
