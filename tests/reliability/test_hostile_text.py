"""Text-encoder floods against a real server (issue 13 item 2).

Every word new to the text cache costs an 85-prompt ensemble on the one model thread. A request
may add a bounded number of them (past it: 422 naming the setting); the ones it may add are
computed one per turn of the model thread, so a normal one-frame request sent beside the flood
is not queued behind all of them; and the disk cache stays under its size bound.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.reliability.helpers import send_beside
from tests.servers import ServerProcess

pytestmark = pytest.mark.slow

JSON_HEADERS = {"Content-Type": "application/json"}
WORD_BUDGET = 16  # the default limits.max_new_words_per_request
PROMPT_BUDGET = 64  # the default limits.max_new_prompts_per_request
DISK_CAP = 8192  # bytes: a few dozen of the tiny model's feature files
TINY_EMBED_DIM = 32


def words(prefix: str, count: int) -> list[str]:
    return [f"{prefix}{chr(97 + i // 26)}{chr(97 + i % 26)}" for i in range(count)]


def extra_words_body(new: list[str]) -> bytes:
    frame = {"raw": "AAAA", "shape": [1, 1, 3]}
    return json.dumps(
        {"frames": [frame], "target": "cow", "options": {"extra_words": new}}
    ).encode()


def video_body(negatives: list[str]) -> bytes:
    window = [[[0.1] * TINY_EMBED_DIM]]
    return json.dumps(
        {"embeddings": window, "prompt": "hunt a cow", "negative_prompts": negatives}
    ).encode()


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("hostile-text")


def test_hostile_text_flood_is_budgeted_interleaved_and_disk_bounded(cache_dir: Path):
    args = ("--limits-max-text-cache-bytes", str(DISK_CAP))
    with ServerProcess(cache_dir, args=args) as server:
        with server.http(timeout=60) as client:
            over = client.post(
                "/v1/rewards",
                content=extra_words_body(words("over", WORD_BUDGET + 1)),
                headers=JSON_HEADERS,
            )
            prompts_over = client.post(
                "/v1/mineclip-rewards",
                content=video_body([f"new prompt {w}" for w in words("p", PROMPT_BUDGET + 1)]),
                headers=JSON_HEADERS,
            )
            prompts_ok = client.post(
                "/v1/mineclip-rewards",
                content=video_body([f"new prompt {w}" for w in words("q", 8)]),
                headers=JSON_HEADERS,
            )
        flood = words("flood", WORD_BUDGET)
        beside = send_beside(
            server.url,
            lambda c: c.post("/v1/rewards", content=extra_words_body(flood), headers=JSON_HEADERS),
        )
        with server.http(timeout=60) as client:
            again = client.post(
                "/v1/rewards", content=extra_words_body(flood), headers=JSON_HEADERS
            )
        text_dir = cache_dir / "text"
        disk = {
            kind: sum(p.stat().st_size for p in text_dir.glob(f"*/{kind}/*.npy"))
            for kind in ("words", "prompts")
        }
        word_files = len(list(text_dir.glob("*/words/*.npy")))

    assert over.status_code == 422, over.text
    error = over.json()["error"]
    assert error["code"] == "invalid_input"
    assert "limits.max_new_words_per_request" in error["message"]
    assert "--limits-max-new-words-per-request" in error["message"]
    assert error["details"] == {
        "new": WORD_BUDGET + 1,
        "max": WORD_BUDGET,
        "setting": "limits.max_new_words_per_request",
    }
    assert prompts_over.status_code == 422, prompts_over.text
    assert "limits.max_new_prompts_per_request" in prompts_over.json()["error"]["message"]
    # the negatives and the task prompt itself, which is new too
    assert prompts_over.json()["error"]["details"]["new"] == PROMPT_BUDGET + 2
    assert prompts_ok.status_code == 200, prompts_ok.text

    assert beside.attack.status_code == 200, beside.attack.text
    assert again.status_code == 200 and again.json()["results"] == beside.attack.json()["results"]
    assert set(beside.normal_status) == {200}
    print(
        f"\nhostile text: {WORD_BUDGET} new extra_words in one request (tiny model) -> "
        f"{beside.summary()}; disk cache {disk} bytes (cap {DISK_CAP} each), {word_files} word "
        f"files after {66 + WORD_BUDGET} words"
    )
    # The normal requests ran between the flood's words, not after all of them.
    assert len(beside.normal_s) >= 2, beside.summary()
    assert max(beside.normal_s) < beside.attack_s / 2, beside.summary()
    # The disk cache kept to its bound although more words than fit were computed.
    assert 0 < disk["words"] <= DISK_CAP and 0 < disk["prompts"] <= DISK_CAP, disk
    assert word_files < 66 + WORD_BUDGET
