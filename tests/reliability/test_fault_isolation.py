"""A model failure fails only its own batch, is answered as a clean 500 and is counted.

The engine is the real tiny ``RewardEngine`` with a fault injector: ``encode_frames`` raises
``RuntimeError`` when a frame is all 255. That subclass is the only stand-in here (nothing else
makes a healthy model fail on demand); decoding, batching, scoring and HTTP are the real ones.
"""

from __future__ import annotations

import asyncio
import logging
import re
from pathlib import Path

import httpx
import msgpack
import numpy as np
import pytest
import torch

from reward_service.app import create_app
from reward_service.backends.mineclip import place
from reward_service.config import Settings
from reward_service.engine import FrameFeatures, RewardEngine
from reward_service.models.checkpoint import load_model
from reward_service.models.config import TINY
from tests.conftest import copy_warm_text

pytestmark = pytest.mark.slow

MSGPACK = {"Content-Type": "application/msgpack", "Accept": "application/msgpack"}
BATCH = 8
ENVELOPE_KEYS = {"code", "message", "details", "request_id"}


class FaultyEngine(RewardEngine):
    """The real engine, except that a batch holding an all-255 frame raises (fault injector)."""

    faults = 0

    def encode_frames(self, frames) -> FrameFeatures:  # type: ignore[no-untyped-def]
        batch = torch.as_tensor(np.asarray(frames) if not torch.is_tensor(frames) else frames)
        if (batch.reshape(batch.shape[0], -1) == 255).all(dim=1).any():
            FaultyEngine.faults += 1
            raise RuntimeError("injected fault: /secret/path/model.py line 42")
        return super().encode_frames(frames)


@pytest.fixture(scope="module")
def engine(tmp_path_factory: pytest.TempPathFactory, tiny_warm_text: Path) -> FaultyEngine:
    cache = copy_warm_text(tiny_warm_text, tmp_path_factory.mktemp("fault-cache"))
    backend = place(load_model("synthetic:0", config=TINY), dtype="auto")
    engine = FaultyEngine(backend, cache_dir=cache)
    engine.warm_up()
    return engine


def body(frames: np.ndarray) -> bytes:
    block = {"data": np.ascontiguousarray(frames).tobytes(), "shape": list(frames.shape)}
    return msgpack.packb({"frames": block, "target": "cow"}, use_bin_type=True)


def frames(count: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (count, 32, 32, 3), dtype=np.uint8)


def test_fault_isolation_a_failing_batch_fails_only_its_requests(engine, tmp_path, caplog):
    caplog.set_level(logging.ERROR)
    settings = Settings(
        checkpoint="synthetic:0",
        model_preset="tiny",
        dtype="float32",
        cache_dir=tmp_path,
        batching={"max_batch_frames": BATCH, "max_wait_ms": 2.0},
    )
    poisoned = frames(BATCH, seed=0)  # a full batch: no other request can share its model call
    poisoned[3] = 255
    good = [frames(n, seed=n) for n in (1, 2, 3, 4, 1, 2, 3, 4)]
    expected = [engine.rewards(f, targets="cow").rewards for f in good]
    app = create_app(settings, engine=engine)

    async def main():
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://t") as client:

                async def post(data: bytes, rid: str) -> httpx.Response:
                    headers = {**MSGPACK, "X-Request-ID": rid}
                    return await client.post("/v1/rewards", content=data, headers=headers)

                requests = [post(body(f), f"good-{i}") for i, f in enumerate(good)]
                requests.insert(4, post(body(poisoned), "poisoned"))
                concurrent = await asyncio.gather(*requests)
                afterwards = [await post(body(f), f"after-{i}") for i, f in enumerate(good[:3])]
                again = await post(body(poisoned), "poisoned-again")
                ready = await client.get("/readyz")
                metrics = (await client.get("/metrics")).text
                return concurrent, afterwards, again, ready, metrics, app.state.service

    faults_before = FaultyEngine.faults
    concurrent, afterwards, again, ready, metrics, service = asyncio.run(main())
    failed = concurrent.pop(4)
    stats = service.batcher.stats
    print(
        f"\nfault isolation: {len(concurrent)} concurrent good requests -> "
        f"{sorted({r.status_code for r in concurrent})}, poisoned -> {failed.status_code}; "
        f"batches {stats.batches} ok + {stats.failed_batches} failed"
    )

    for response in (failed, again):
        assert response.status_code == 500
        error = response.json()["error"]
        assert set(error) == ENVELOPE_KEYS and error["code"] == "inference_failed", error
        assert error["request_id"] == response.headers["x-request-id"]
        assert response.headers["content-type"].startswith("application/json")
        for leak in ("Traceback", "RuntimeError", "injected", "/secret", "line 42"):
            assert leak not in response.text, response.text
    assert failed.json()["error"]["request_id"] == "poisoned"

    # the other requests, in other batches, were answered with their own results
    for response, want in zip([*concurrent, *afterwards], [*expected, *expected[:3]], strict=True):
        assert response.status_code == 200, response.text
        got = np.frombuffer(msgpack.unpackb(response.content)["rewards"]["data"], "<f4")
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert ready.status_code == 200  # a model fault does not take the service out of rotation

    # counted: two failed batches, two 500s, and the traceback went to the log, not the client
    assert FaultyEngine.faults - faults_before == 2
    assert stats.failed_batches == 2
    assert stats.items == len(concurrent) + len(afterwards)  # every good request was computed
    pattern = r'reward_http_requests_total\{method="POST",route="/v1/rewards",status="500"\} (\S+)'
    assert float(re.search(pattern, metrics).group(1)) == 2.0
    failures = [r for r in caplog.records if "model batch" in r.getMessage()]
    assert len(failures) == 2 and all(r.exc_info for r in failures)
    assert "injected fault" in caplog.text
