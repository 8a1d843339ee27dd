"""One wire path: the HTTP JSON, HTTP msgpack and Ray handle replies carry the same fields.

Each response is built for every transport by one conversion (``api/convert.py``, a
``WireForm`` per transport), and a handle call runs its route's own path
(``rewards_by_handle``, ``embeddings_by_handle``: the same decoding, fit-on-decode and
warnings). Here the handle functions run in process on the app's own service, beside the same
request over HTTP in both encodings (Ray itself is not imported: that costs seconds;
``tests/ray/test_handle_parity.py`` compares through a real replica).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from starlette.testclient import TestClient

from reward_service.api.routes.embeddings import embeddings_by_handle
from reward_service.api.routes.rewards import rewards_by_handle
from reward_service.app import create_app
from reward_service.engine import RewardEngine
from tests.contract.conftest import make_settings
from tests.transports import assert_same_fields, over_http, structure

OPTIONS = {"return_maps": True, "return_embeddings": True, "top_words": 2}
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def client(engine: RewardEngine, contract_cache_dir: Path) -> Iterator[TestClient]:
    app = create_app(make_settings(contract_cache_dir), engine=engine)
    with TestClient(app) as client:
        for _ in range(1000):  # the lifespan has started the service; it warms up at once
            if client.get("/readyz").status_code == 200:
                break
        yield client


def squat_frames(engine: RewardEngine, count: int = 2) -> np.ndarray:
    """Half the model input's height: the resize changes their aspect ratio, so every reply
    warns about them."""
    height, width = engine.backend.input_size
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (count, height // 2, width, 3), dtype=np.uint8)


def test_rewards_replies_have_the_same_fields_on_every_transport(
    client: TestClient, engine: RewardEngine
):
    frames = squat_frames(engine)
    replies = over_http(
        client, "/v1/rewards", {"frames": frames, "target": "cow", "options": OPTIONS}
    )
    service = client.app.state.service  # type: ignore[attr-defined]
    handle = client.portal.call(rewards_by_handle, service, frames, {"target": "cow"}, OPTIONS)  # type: ignore[union-attr]
    assert_same_fields(**replies, handle=handle)
    # every optional output is there (not None), so its shape is compared too
    assert all(handle[name] is not None for name in ("maps", "embeddings", "top_words"))
    assert handle["warnings"] == replies["json"]["warnings"] == replies["msgpack"]["warnings"]
    assert len(handle["warnings"]) == 1 and "aspect" in handle["warnings"][0]
    assert handle["warning"] == replies["json"]["warning"] is not None  # synthetic weights
    np.testing.assert_array_equal(
        handle["rewards"], [r["reward"] for r in replies["json"]["results"]]
    )


def test_embeddings_replies_have_the_same_fields_on_every_transport(
    client: TestClient, engine: RewardEngine
):
    frames = squat_frames(engine, 3)
    replies = over_http(client, "/v1/embeddings", {"frames": frames})
    service = client.app.state.service  # type: ignore[attr-defined]
    handle = client.portal.call(embeddings_by_handle, service, frames)  # type: ignore[union-attr]
    assert_same_fields(**replies, handle=handle)
    assert structure(handle["embeddings"]) == ("array", (3, engine.backend.embed_dim))
    assert len(handle["warnings"]) == 1


def test_a_field_on_one_transport_only_fails_the_comparison():
    """The comparison itself: an extra field, a missing one or another shape is caught."""
    block = {"data": b"\0" * 8, "shape": [2], "dtype": "<f4"}
    packed = {"rewards": block, "targets": ["a", "b"], "warnings": []}
    as_json = {
        "results": [{"reward": 0.0, "target": "a"}, {"reward": 0.0, "target": "b"}],
        "warnings": [],
    }
    assert_same_fields(msgpack=packed, json=as_json, handle={**packed, "rewards": np.zeros(2)})
    for other in (
        {**packed, "extra": 1},
        {k: v for k, v in packed.items() if k != "warnings"},
        {**packed, "rewards": np.zeros(3)},
    ):
        with pytest.raises(AssertionError, match="handle differs"):
            assert_same_fields(msgpack=packed, handle=other)


# (``model`` is also FastAPI's key for a response's schema: the stamp is ``model_stamp``'s)
REPLY_FIELDS = {"warning", "warnings", "timings_ms"}


def test_only_convert_spells_the_reply_fields():
    """The fields the frame replies carry are written (as dict keys, or assigned by key) only in
    ``api/convert.py``: a route or the Ray deployment adding one to its own reply would give
    one transport a field the others lack."""
    offenders = []
    for path in [
        *(REPO / "reward_service/api").rglob("*.py"),
        *(REPO / "reward_service/ray").rglob("*.py"),
    ]:
        if path.name == "convert.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            keys: list[Any] = []
            if isinstance(node, ast.Dict):
                keys = list(node.keys)
            elif isinstance(node, ast.Assign):
                keys = [t.slice for t in node.targets if isinstance(t, ast.Subscript)]
            for key in keys:
                if isinstance(key, ast.Constant) and key.value in REPLY_FIELDS:
                    offenders.append(f"{path.relative_to(REPO)}:{key.lineno} {key.value!r}")
    assert not offenders, offenders
