"""The text budget across requests against a real server (issue 26 item 5): requests that each
stay within the per-request cap of new words still spend their client's budget of new text
encodings per minute; past it: 429 with Retry-After, before anything is encoded. With auth on,
each API key has its own budget."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import copy_warm_cache
from tests.servers import ServerProcess

pytestmark = pytest.mark.slow

PER_MINUTE = 8
FRAME = {"raw": "AAAA", "shape": [1, 1, 3]}


def body(extra: list[str]) -> bytes:
    task = {"frames": [FRAME], "target": "cow", "options": {"extra_words": extra}}
    return json.dumps(task).encode()


def words(prefix: str, count: int) -> list[str]:
    return [f"{prefix}{chr(97 + i)}" for i in range(count)]


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory, tiny_warm_text: Path) -> Path:
    return copy_warm_cache(tiny_warm_text, tmp_path_factory.mktemp("hostile-text-budget"))


def test_hostile_text_budget_spans_requests_per_client(cache_dir: Path, tmp_path: Path):
    keys = tmp_path / "keys"
    keys.write_text("key-a\nkey-b\n")
    args = ("--limits-max-new-texts-per-minute", str(PER_MINUTE), "--auth-api-keys-file", str(keys))
    with ServerProcess(cache_dir, args=args) as server, server.http(timeout=120) as client:

        def post(key: str, extra: list[str]):  # type: ignore[no-untyped-def]
            headers = {"Content-Type": "application/json", "X-API-Key": key}
            return client.post("/v1/rewards", content=body(extra), headers=headers)

        first = post("key-a", words("budgeta", 5))
        second = post("key-a", words("budgetb", 5))  # 3 left of 8
        cached = post("key-a", [])  # nothing new: never refused
        other = post("key-b", words("budgetc", 5))  # another key's budget
    assert first.status_code == 200, first.text
    assert second.status_code == 429, second.text
    error = second.json()["error"]
    assert error["code"] == "rate_limited"
    assert "limits.max_new_texts_per_minute" in error["message"]
    details = error["details"]  # "left": 3, plus what refilled while the first five encoded
    assert (details["new"], details["max"]) == (5, PER_MINUTE) and 3 <= details["left"] < 5
    assert 1 <= int(second.headers["retry-after"]) <= 60
    assert cached.status_code == 200, cached.text
    assert other.status_code == 200, other.text
    print(
        f"\nhostile text budget ({PER_MINUTE}/min): 5 new words -> 200, 5 more -> 429 "
        f"Retry-After {second.headers['retry-after']} s; another key -> 200"
    )
