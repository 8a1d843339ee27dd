"""Hostile payloads against a real server: small requests that declare huge work (issue 13).

* Decoded-pixel amplification: a ~630-byte JPEG that declares 4096×4096 (the decoder fills in the
  missing scan). Frame and request pixel limits refuse it from the header; frames within the
  limits are resized to the model input as each is decoded, so they are never stacked at full
  size and the server's peak RSS stays bounded.
* Unbounded lists: two million tiny items in JSON or msgpack are refused fast, with a small
  error body, before they are parsed into objects.

Each attack runs beside a normal one-frame request, which keeps answering; the printed figures
(``-s``) fill the README's reliability table.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import msgpack
import numpy as np
import pytest

from tests.conftest import copy_warm_cache
from tests.contract.helpers import b64
from tests.reliability.helpers import peak_rss_mb, reset_peak_rss, rss_mb, send_beside
from tests.servers import ServerProcess

pytestmark = pytest.mark.slow

JSON_HEADERS = {"Content-Type": "application/json"}
MSGPACK_HEADERS = {"Content-Type": "application/msgpack"}
BOMB_SIDE = 4096
OLD_FRAME_LIMIT = BOMB_SIDE * BOMB_SIDE  # the per-frame default before issue 13


def jpeg_bomb(side: int = BOMB_SIDE) -> bytes:
    """A JPEG declaring side×side pixels in ~630 bytes: the first bytes of a black image's scan
    and an end marker; the decoder fills in the rest."""
    ok, encoded = cv2.imencode(".jpg", np.zeros((side, side, 3), np.uint8))
    assert ok
    data = encoded.tobytes()
    start_of_scan = data.find(b"\xff\xda")
    return data[: start_of_scan + 20] + b"\xff\xd9"


def rewards_json(frames: list[dict], **task: object) -> bytes:
    return json.dumps({"frames": frames, "target": "cow", **task}).encode()


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory, tiny_warm_text: Path) -> Path:
    """The module's servers warm up from a copy of the warm tiny text cache."""
    return copy_warm_cache(tiny_warm_text, tmp_path_factory.mktemp("hostile-payloads"))


def test_hostile_pixels_refused_from_headers_and_decoded_within_bounds(cache_dir: Path):
    bomb = jpeg_bomb()
    assert len(bomb) < 1000
    decoded = cv2.imdecode(np.frombuffer(bomb, np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None and decoded.shape == (BOMB_SIDE, BOMB_SIDE, 3)  # a real bomb
    sixteen = rewards_json([{"jpeg": b64(bomb)}] * 16)

    # Default limits: each frame is over the per-frame limit, refused from its header.
    with ServerProcess(cache_dir) as server:
        assert server.process is not None
        pid = server.process.pid
        reset_peak_rss(pid)
        before = rss_mb(pid)
        beside = send_beside(
            server.url, lambda c: c.post("/v1/rewards", content=sixteen, headers=JSON_HEADERS)
        )
        default_peak = peak_rss_mb(pid) - before
    assert beside.attack.status_code == 413, beside.attack.text
    error = beside.attack.json()["error"]
    assert error["code"] == "payload_too_large"
    assert "4096×4096" in error["message"] and error["details"]["max"] == 64 * 160 * 256
    assert set(beside.normal_status) == {200}

    # With the old per-frame limit, the request budget refuses 16 before decoding any; four
    # within the budget are decoded one at a time, each resized to 160×256 at once.
    args = (
        "--limits-max-image-pixels", str(OLD_FRAME_LIMIT),
        "--limits-max-request-pixels", str(4 * OLD_FRAME_LIMIT),
    )  # fmt: skip
    four = rewards_json([{"jpeg": b64(bomb)}] * 4)
    with ServerProcess(cache_dir, args=args) as server:
        assert server.process is not None
        pid = server.process.pid
        with server.http(timeout=30) as client:
            refused = client.post("/v1/rewards", content=sixteen, headers=JSON_HEADERS)
            client.post("/v1/rewards", content=rewards_json([{"jpeg": b64(bomb)}]))  # warm
        reset_peak_rss(pid)
        before = rss_mb(pid)
        decoded_beside = send_beside(
            server.url, lambda c: c.post("/v1/rewards", content=four, headers=JSON_HEADERS)
        )
        four_peak = peak_rss_mb(pid) - before
    assert refused.status_code == 413, refused.text
    assert "limits.max_request_pixels" in refused.json()["error"]["message"]
    want = {"pixels": 16 * OLD_FRAME_LIMIT, "max": 4 * OLD_FRAME_LIMIT}
    assert refused.json()["error"]["details"] == want
    assert decoded_beside.attack.status_code == 200, decoded_beside.attack.text
    assert len(decoded_beside.attack.json()["results"]) == 4
    print(
        f"\nhostile pixels: 16 x {len(bomb)}-byte JPEGs declaring 4096x4096 -> 413, peak RSS "
        f"+{default_peak:.0f} MB; {beside.summary()}"
        f"\nhostile pixels: 4 such frames decoded (frame limit raised to 4096^2) -> peak RSS "
        f"+{four_peak:.0f} MB; {decoded_beside.summary()}"
    )
    # Decoded and stacked at full size, four frames need ~0.6 GB (more if converted to float32
    # together); resized one at a time, the peak is one frame's decode and resize (~0.27 GB).
    assert four_peak < 380, four_peak
    assert default_peak < 100, default_peak
    assert set(decoded_beside.normal_status) == {200}
    # The normal requests are not held behind the decoding (it runs beside the model thread).
    assert max(decoded_beside.normal_s) < decoded_beside.attack_s / 2, decoded_beside.summary()


def test_hostile_lists_refused_before_parsing(cache_dir: Path):
    json_flood = b'{"target": "cow", "frames": [' + b",".join([b"{}"] * 2_000_000) + b"]}"
    msgpack_flood = msgpack.packb({"target": "cow", "frames": [{}] * 2_000_000})
    bad_items = rewards_json([{"png": 1}] * 2000)
    with ServerProcess(cache_dir) as server:
        assert server.process is not None
        pid = server.process.pid
        reset_peak_rss(pid)
        before = rss_mb(pid)
        results = {}
        for name, body, headers in (
            ("json", json_flood, JSON_HEADERS),
            ("msgpack", msgpack_flood, MSGPACK_HEADERS),
        ):
            results[name] = send_beside(
                server.url,
                lambda c, b=body, h=headers: c.post("/v1/rewards", content=b, headers=h),
            )
        with server.http(timeout=60) as client:
            invalid = client.post("/v1/rewards", content=bad_items, headers=JSON_HEADERS)
            # routes whose bodies FastAPI used to parse on the event loop: padded with 2M items
            padding = b",".join([b"{}"] * 2_000_000)
            padded = {
                "/v1/targets": b'{"instruction": "hunt a cow", "x": [' + padding + b"]}",
                "/v1/visualize": b'{"target": "cow", "frame": {"raw": "AAAA", "shape": [1, 1, '
                + padding
                + b"]}}",
            }
            others = {
                route: client.post(route, content=body, headers=JSON_HEADERS)
                for route, body in padded.items()
            }
        peak = peak_rss_mb(pid) - before
    sizes = {"json": len(json_flood), "msgpack": len(msgpack_flood)}
    for name, result in results.items():
        response = result.attack
        assert response.status_code == 413, (name, response.text[:300])
        assert response.json()["error"]["code"] == "payload_too_large"
        assert len(response.content) < 2000, (name, len(response.content))
        assert set(result.normal_status) == {200}
        print(f"\nhostile lists: 2M items in {name} ({sizes[name]} B) -> {result.summary()}")
    assert "values" in results["json"].attack.json()["error"]["message"]
    for route, response in others.items():
        assert response.status_code == 413, (route, response.text[:300])
        assert "values" in response.json()["error"]["message"], route
    # refused by the header walk's object bound (api/msgpack_scan.py), before msgpack builds any
    assert "objects" in results["msgpack"].attack.json()["error"]["message"]
    # 2000 bad items: only the first few errors come back, and the message says how many more
    assert invalid.status_code == 422, invalid.text[:300]
    error = invalid.json()["error"]
    assert len(error["details"]["errors"]) == 10
    assert error["details"]["more_errors"] > 0
    assert "errors; details list the first 10" in error["message"]
    assert len(invalid.content) < 5000, len(invalid.content)
    print(f"hostile lists: peak RSS +{peak:.0f} MB; 2000 bad items -> {len(invalid.content)} B")
    assert peak < 100, peak
