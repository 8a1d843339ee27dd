"""GET /healthz, /readyz and /metrics.

Part of the v1 wire contract (DESIGN.md "Wire contract"), against the in-process app and, where
the ``api`` fixture says so, a real server; numbers are checked against the in-process engine.
"""

from __future__ import annotations

from .conftest import Api
from .helpers import (
    SMALL,
    metric_value,
    raw_frame,
)


def test_healthz_is_ok(api: Api) -> None:
    response = api.get("/healthz")
    assert response.status_code == 200 and response.json() == {"status": "ok"}


def test_readyz_is_ready_after_warm_up(api: Api) -> None:
    response = api.get("/readyz")
    assert response.status_code == 200 and response.json() == {"status": "ready"}


def test_metrics_count_requests_and_batches(api: Api) -> None:
    ok = api.post("/v1/rewards", json={"frames": [raw_frame(SMALL)] * 2, "target": "cow"})
    assert ok.status_code == 200
    api.post("/v1/rewards", json={"frames": [], "target": "cow"})
    response = api.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain")
    text = response.text
    assert "reward_http_requests_total" in text and "reward_batch_frames" in text
    served = metric_value(
        text, "reward_http_requests_total", route="/v1/rewards", method="POST", status="200"
    )
    refused = metric_value(
        text, "reward_http_requests_total", route="/v1/rewards", method="POST", status="422"
    )
    assert served >= 1 and refused >= 1
    assert metric_value(text, "reward_batch_frames_count") >= 1
    assert metric_value(text, "reward_batch_frames_sum") >= 2
    assert metric_value(text, "reward_frames_total") >= 2
