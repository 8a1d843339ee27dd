"""Wire-format helpers for the contract tests: encode frames the way clients do, decode replies.

Nothing here imports the server's codecs: the tests speak the documented contract
(DESIGN.md "Wire contract" and the msgpack note in ``openapi.yaml``) on their own.
"""

from __future__ import annotations

import base64
import re
import struct
import zlib
from functools import cache
from typing import TYPE_CHECKING, Any

import cv2
import httpx
import msgpack
import numpy as np

from tests.conftest import read_frame

if TYPE_CHECKING:
    from reward_service.engine import RewardResult

MSGPACK = "application/msgpack"
MSGPACK_HEADERS = {"Content-Type": MSGPACK, "Accept": MSGPACK}
ENVELOPE_KEYS = {"code", "message", "details", "request_id"}
FRAME_NAMES = (
    "cow_hunt/100.png",
    "pig_hunt/005.png",
    "cow_hunt/110.png",
    "pig_hunt/010.png",
    "cow_hunt/040.png",
    "pig_hunt/030.png",
    "cow_hunt/103.png",
    "pig_hunt/001.png",
    "cow_hunt/106.png",
    "pig_hunt/013.png",
    "cow_hunt/113.png",
    "pig_hunt/060.png",
)


@cache
def _frame(name: str) -> np.ndarray:
    frame = read_frame(name)
    frame.setflags(write=False)
    return frame


def frames(count: int) -> list[np.ndarray]:
    """``count`` distinct real 160×256 RGB frames (read-only arrays)."""
    assert count <= len(FRAME_NAMES)
    return [_frame(name) for name in FRAME_NAMES[:count]]


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def png_bytes(frame: np.ndarray) -> bytes:
    ok, buffer = cv2.imencode(".png", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    assert ok
    return buffer.tobytes()


def jpeg_bytes(frame: np.ndarray, quality: int = 90) -> bytes:
    ok, buffer = cv2.imencode(
        ".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    assert ok
    return buffer.tobytes()


def decode_rgb(data: bytes) -> np.ndarray:
    """What a PNG/JPEG decodes to (OpenCV, RGB): the frame the server scores."""
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    assert bgr is not None
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def png_frame(frame: np.ndarray) -> dict[str, str]:
    return {"png": b64(png_bytes(frame))}


def jpeg_frame(frame: np.ndarray) -> dict[str, str]:
    return {"jpeg": b64(jpeg_bytes(frame))}


def raw_frame(frame: np.ndarray) -> dict[str, Any]:
    return {"raw": b64(frame.tobytes()), "shape": list(frame.shape)}


def raw_block(batch: list[np.ndarray] | np.ndarray) -> dict[str, Any]:
    """The msgpack block form: ``{"data": <N·H·W·3 bytes>, "shape": [N, H, W, 3]}``."""
    array = np.ascontiguousarray(np.stack(list(batch)), dtype=np.uint8)
    return {"data": array.tobytes(), "shape": list(array.shape)}


def packb(payload: Any) -> bytes:
    return msgpack.packb(payload, use_bin_type=True)


def png_claiming(width: int, height: int) -> bytes:
    """A PNG signature and a valid IHDR chunk claiming ``width``×``height``, and no pixels."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return (
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", len(ihdr))
        + chunk
        + struct.pack(">I", zlib.crc32(chunk))
    )


def block_array(block: dict[str, Any] | None) -> np.ndarray | None:
    """A msgpack float32 result block → array (checking the documented dtype)."""
    if block is None:
        return None
    assert block["dtype"] == "<f4", block["dtype"]
    return np.frombuffer(block["data"], dtype="<f4").reshape(block["shape"])


def rewards_json(response: httpx.Response) -> dict[str, Any]:
    """A JSON /v1/rewards reply as arrays: rewards [N], maps [N,10,16] | None, targets, ..."""
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("application/json")
    body = response.json()
    results = body["results"]
    maps = [r["map"] for r in results]
    embeddings = [r["embedding"] for r in results]
    return {
        "rewards": np.asarray([r["reward"] for r in results], dtype=np.float32),
        "maps": None if maps[0] is None else np.asarray(maps, dtype=np.float32),
        "embeddings": None if embeddings[0] is None else np.asarray(embeddings, dtype=np.float32),
        "targets": [r["target"] for r in results],
        "results": results,
        "body": body,
    }


def rewards_msgpack(response: httpx.Response) -> dict[str, Any]:
    """A msgpack /v1/rewards reply as arrays (same keys as :func:`rewards_json`)."""
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith(MSGPACK)
    body = msgpack.unpackb(response.content, raw=False)
    return {
        "rewards": block_array(body["rewards"]),
        "maps": block_array(body["maps"]),
        "embeddings": block_array(body["embeddings"]),
        "targets": body["targets"],
        "body": body,
    }


def assert_error(
    response: httpx.Response, status: int, code: str | set[str], *needles: str
) -> dict[str, Any]:
    """The response is the error envelope with this status and code; its message names the
    problem (every needle, case-insensitively); it carries an X-Request-ID."""
    assert response.status_code == status, (response.status_code, response.text[:500])
    assert response.headers["content-type"].startswith("application/json"), response.headers
    body = response.json()
    assert set(body) == {"error"}, body
    error = body["error"]
    assert set(error) == ENVELOPE_KEYS, error
    codes = {code} if isinstance(code, str) else code
    assert error["code"] in codes, error
    assert isinstance(error["message"], str) and error["message"], error
    assert isinstance(error["details"], dict), error
    for needle in needles:
        assert needle.lower() in error["message"].lower(), (needle, error["message"])
    request_id = response.headers.get("x-request-id")
    assert request_id, response.headers
    assert error["request_id"] == request_id, (error, request_id)
    return error


# ------------------------------------------------------- shared by the per-router test files

ATOL = 1e-6
GRID = (10, 16)
TINY_EMBED_DIM = 32
SMALL = np.full((8, 8, 3), 127, dtype=np.uint8)
SYNTHETIC_HEADER = ("X-Reward-Weights", "synthetic")
PIPELINE_PROMPT = "a cow in the grass"


def assert_same(got: dict[str, Any], expected: RewardResult, *, maps: bool = True) -> None:
    """An HTTP reply carries exactly the engine's rewards, targets and (optionally) maps."""
    assert got["targets"] == expected.targets
    np.testing.assert_allclose(got["rewards"], expected.rewards, atol=ATOL, rtol=0)
    if maps:
        assert got["maps"] is not None and got["maps"].shape == expected.maps.shape
        np.testing.assert_allclose(got["maps"], expected.maps, atol=ATOL, rtol=0)


def assert_synthetic(response: httpx.Response, body: dict[str, Any]) -> None:
    """Untrained weights are announced in the body and in a header."""
    assert body["model"]["synthetic"] is True
    assert body["model"]["weights"] == "synthetic"
    assert body["model"]["name"] and body["model"]["fingerprint"]
    assert body["warning"] and "synthetic" in body["warning"].lower()
    assert response.headers.get(SYNTHETIC_HEADER[0]) == SYNTHETIC_HEADER[1]


def msgpack_post(payload: dict[str, Any], *, reply: str = "msgpack") -> dict[str, Any]:
    headers = {"Content-Type": MSGPACK}
    if reply == "msgpack":
        headers["Accept"] = MSGPACK
    return {"content": packb(payload), "headers": headers}


def metric_value(text: str, name: str, **labels: str) -> float:
    """The value of one sample in Prometheus text (labels must match exactly those given)."""
    total = None
    for line in text.splitlines():
        match = re.fullmatch(r"([a-zA-Z_:][\w:]*)(?:\{(.*)\})? (\S+)", line)
        if not match or match.group(1) != name:
            continue
        found = dict(re.findall(r'(\w+)="([^"]*)"', match.group(2) or ""))
        if all(found.get(k) == v for k, v in labels.items()):
            total = (total or 0.0) + float(match.group(3))
    assert total is not None, f"no sample {name}{labels} in /metrics"
    return total


# ------------------------------------------------------------- request bodies (error cases)


def json_body(body: Any) -> dict[str, Any]:
    return {"json": body}


def packed_body(payload: Any) -> dict[str, Any]:
    return {"content": packb(payload), "headers": {"Content-Type": MSGPACK}}


def bytes_body(content: bytes, content_type: str) -> dict[str, Any]:
    return {"content": content, "headers": {"Content-Type": content_type}}


SMALL_RAW = raw_frame(SMALL)
SMALL_BLOCK = raw_block([SMALL])
HUGE = 100_000

Case = tuple[dict[str, Any], int, str | set[str], tuple[str, ...]]


def window_block(array: np.ndarray) -> dict[str, Any]:
    data = np.ascontiguousarray(array, dtype="<f4")
    return {"data": data.tobytes(), "shape": list(data.shape)}
