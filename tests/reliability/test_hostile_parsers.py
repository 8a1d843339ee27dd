"""Parser and decoder bombs against a real server (issue 26 items 1 and 2).

* Nested msgpack: 4096 arrays of 4096 empty arrays is 16.8 MB of one-byte headers, within every
  per-container limit, that msgpack would build into 16.7 million lists (seconds holding the
  GIL, a gigabyte of memory). The header walk counts the objects first and refuses the body
  past the bound, and an unknown top-level field is refused before its value is looked at.
* JPEG scan bomb: a small progressive JPEG that repeats its scans thousands of times passes
  every pixel check and costs seconds of CPU per frame; the header walk counts its scans and
  refuses it past ``limits.max_jpeg_scans``.

Each attack runs beside a normal one-frame request; the printed figures (``-s``) fill the
README's reliability table.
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
from tests.reliability.helpers import (
    MSGPACK_HEADERS,
    peak_rss_mb,
    reset_peak_rss,
    rss_mb,
    send_beside,
)
from tests.servers import ServerProcess

pytestmark = pytest.mark.slow

NEST = 4096
JSON_HEADERS = {"Content-Type": "application/json"}


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory, tiny_warm_text: Path) -> Path:
    return copy_warm_cache(tiny_warm_text, tmp_path_factory.mktemp("hostile-parsers"))


def test_hostile_nested_msgpack_refused_before_objects_are_built(cache_dir: Path):
    nested = msgpack.packb({"target": "cow", "frames": [[[]] * NEST] * NEST})
    unknown = msgpack.packb({"target": "cow", "padding": [[[]] * NEST] * NEST})
    assert len(nested) > 16_000_000
    with ServerProcess(cache_dir) as server:
        assert server.process is not None
        pid = server.process.pid
        reset_peak_rss(pid)
        before = rss_mb(pid)
        results = {
            name: send_beside(
                server.url,
                lambda c, b=body: c.post("/v1/rewards", content=b, headers=MSGPACK_HEADERS),
            )
            for name, body in (("nested", nested), ("unknown key", unknown))
        }
        peak = peak_rss_mb(pid) - before
    nested_answer = results["nested"].attack
    assert nested_answer.status_code == 413, nested_answer.text[:300]
    assert nested_answer.json()["error"]["details"]["max_objects"] > 0
    assert "objects" in nested_answer.json()["error"]["message"]
    unknown_answer = results["unknown key"].attack
    assert unknown_answer.status_code == 422, unknown_answer.text[:300]
    assert "unknown field 'padding'" in unknown_answer.json()["error"]["message"]
    for name, result in results.items():
        assert set(result.normal_status) == {200}, name
        print(f"\nhostile nested msgpack ({name}, {len(nested)} B): {result.summary()}")
    print(f"hostile nested msgpack: peak RSS +{peak:.0f} MB")
    # Built, the lists cost ~1.1 GB; refused from the headers, the body itself (17 MB, held
    # twice at most while it is read) is the peak.
    assert peak < 100, peak
    # Building the 16.7 million lists held the GIL for about a thousand normal requests' time
    # (11 s against ~11 ms), and requests beside it waited as long. Refused from the headers, the
    # attack costs its 17 MB upload and a bounded walk (tens of normal requests' time on a loaded
    # machine) and the requests beside it stay within a few: both far below a hundred.
    for result in results.values():
        assert result.attack_s < 100 * result.unloaded_s, result.summary()
        assert max(result.normal_s) < 100 * result.unloaded_s, result.summary()


def progressive_jpeg(side: int = 1600) -> bytes:
    """A black side×side progressive JPEG (about ten scans, 15 kB)."""
    ok, encoded = cv2.imencode(
        ".jpg", np.zeros((side, side, 3), np.uint8), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]
    )
    assert ok
    return encoded.tobytes()


def scan_bomb(repeats: int) -> bytes:
    """The progressive JPEG with its smallest scan (a few bytes: an end-of-band run over every
    block) repeated ``repeats`` times before the end marker. Every pixel check passes; each
    repeat costs the decoder a pass over the image's 40,000 blocks."""
    data = progressive_jpeg()
    starts = [i for i in range(len(data) - 1) if data[i : i + 2] == b"\xff\xda"]
    ends = [*starts[1:], len(data) - 2]
    start, end = min(zip(starts, ends, strict=True), key=lambda span: span[1] - span[0])
    return data[:-2] + data[start:end] * repeats + b"\xff\xd9"


def test_hostile_jpeg_scan_bomb_refused_from_its_markers(cache_dir: Path):
    bomb = scan_bomb(1000)
    decoded = cv2.imdecode(np.frombuffer(bomb, np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None and decoded.shape == (1600, 1600, 3)  # a real, decodable bomb
    two = json.dumps({"frames": [{"jpeg": b64(bomb)}] * 2, "target": "cow"}).encode()
    normal = json.dumps({"frames": [{"jpeg": b64(progressive_jpeg())}], "target": "cow"})
    with ServerProcess(cache_dir) as server:
        beside = send_beside(
            server.url, lambda c: c.post("/v1/rewards", content=two, headers=JSON_HEADERS)
        )
        with server.http(timeout=60) as client:
            progressive = client.post("/v1/rewards", content=normal, headers=JSON_HEADERS)
    assert beside.attack.status_code == 413, beside.attack.text[:300]
    error = beside.attack.json()["error"]
    assert "limits.max_jpeg_scans" in error["message"], error
    assert error["details"] == {"field": "frames[0]", "max": 100}
    assert progressive.status_code == 200, progressive.text[:300]  # ten scans: within the limit
    assert set(beside.normal_status) == {200}
    print(f"\nhostile JPEG scans: 2 x {len(bomb)} B, 1000 scans each -> {beside.summary()}")
