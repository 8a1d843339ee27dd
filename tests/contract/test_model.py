"""GET /v1/model: what is loaded and whether it is real.

Part of the v1 wire contract (DESIGN.md "Wire contract"), against the in-process app and, where
the ``api`` fixture says so, a real server; numbers are checked against the in-process engine.
"""

from __future__ import annotations

import numpy as np

from reward_service.engine import RewardEngine

from .conftest import Api
from .helpers import (
    ATOL,
    GRID,
    TINY_EMBED_DIM,
)


def test_model_describes_the_loaded_weights(api: Api, engine: RewardEngine) -> None:
    response = api.get("/v1/model")
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["grid"] == list(GRID)
    assert body["synthetic"] is True and body["weights"] == "synthetic"
    assert body["warning"] and "synthetic" in body["warning"].lower()
    assert body["ready"] is True
    assert body["name"] == engine.info.name == "mineclip-tiny"
    assert (body["backend"], body["architecture"]) == ("mineclip", "mineclip-tiny")
    assert body["fingerprint"] == engine.info.fingerprint
    assert body["embed_dim"] == TINY_EMBED_DIM
    assert body["vocabulary_size"] == 66
    assert body["device"] == "cpu" and body["dtype"] == "float32"
    assert isinstance(body["pad_embedding"], list) and len(body["pad_embedding"]) == TINY_EMBED_DIM
    np.testing.assert_allclose(body["pad_embedding"], engine.pad_embedding(), atol=ATOL, rtol=0)
