"""Look-alike words against a real server (issue 26 item 7): targets and words are NFKC-normalised
("ｃｏｗ" is "cow"), and invisible characters or letters mixed from several scripts ("сow" with a
Cyrillic "с") are refused with a 422 naming the field, before anything is encoded."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import copy_warm_cache
from tests.servers import ServerProcess

pytestmark = pytest.mark.slow

JSON_HEADERS = {"Content-Type": "application/json"}
FRAME = {"raw": "AAAA", "shape": [1, 1, 3]}


def body(target: str, extra: list[str] | None = None) -> bytes:
    task: dict = {"frames": [FRAME], "target": target}
    if extra is not None:
        task["options"] = {"extra_words": extra}
    return json.dumps(task).encode()


def cached_words(cache_dir: Path) -> set[str]:
    """The word features in the server's disk cache (one file per encoded word)."""
    return {path.name for path in (cache_dir / "text").glob("*/words/*.npy")}


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory, tiny_warm_text: Path) -> Path:
    return copy_warm_cache(tiny_warm_text, tmp_path_factory.mktemp("hostile-words"))


def test_hostile_look_alike_words_are_one_word_or_refused(cache_dir: Path):
    with ServerProcess(cache_dir) as server, server.http(timeout=60) as client:
        plain = client.post("/v1/rewards", content=body("cow"), headers=JSON_HEADERS)
        before = cached_words(cache_dir)
        wide = client.post("/v1/rewards", content=body("ｃｏｗ"), headers=JSON_HEADERS)
        refused = {
            name: client.post("/v1/rewards", content=content, headers=JSON_HEADERS)
            for name, content in (
                ("cyrillic", body("\u0441ow")),
                ("zero-width", body("cow\u200b")),
                ("control", body("co\x07w")),
                ("extra word", body("cow", ["pig\u200d"])),
            )
        }
        after = cached_words(cache_dir)
    assert plain.status_code == 200 and wide.status_code == 200, wide.text
    assert wide.json()["results"][0]["target"] == "cow"
    assert wide.json()["results"][0]["reward"] == plain.json()["results"][0]["reward"]
    for name, response in refused.items():
        assert response.status_code == 422, (name, response.text)
        error = response.json()["error"]
        assert error["code"] == "invalid_input", name
        field = "extra word" if name == "extra word" else "target"
        assert error["message"].startswith(field) or field in error["message"], (name, error)
    assert "scripts" in refused["cyrillic"].json()["error"]["message"]
    assert "U+200B" in refused["zero-width"].json()["error"]["message"]
    assert after == before  # nothing new was encoded for any of them
