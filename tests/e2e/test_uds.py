"""``reward-service serve --uds PATH`` and the clients' ``uds=`` option, against a real server."""

from __future__ import annotations

import asyncio
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from reward_client import AsyncRewardClient, RewardClient

from .conftest import ServerFactory

pytestmark = pytest.mark.slow

ATOL = 1e-5
TARGETS = ["pig", "cow", "sheep"]


@pytest.fixture
def socket_dir() -> Iterator[Path]:
    # A short path: AF_UNIX socket paths are limited to ~107 bytes, pytest's tmp_path may not be.
    path = Path(tempfile.mkdtemp(prefix="rs-uds-"))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


def test_uds_server_answers_sync_and_async_clients(
    server_factory: ServerFactory, socket_dir, replay_frames, reference_engine
):
    path = socket_dir / "s.sock"
    server_factory(uds=path)
    assert path.is_socket()
    frames = np.stack([replay_frames[i] for i in (0, 12, 30)])
    expected = reference_engine.rewards(frames, targets=TARGETS)

    with RewardClient("http://localhost", uds=str(path)) as client:
        assert client.health() is True
        assert client.model()["synthetic"] is True
        result = client.rewards(frames, targets=TARGETS)
    assert result.targets == TARGETS and result.synthetic
    np.testing.assert_allclose(result.rewards, expected.rewards, atol=ATOL)
    assert result.maps is not None
    np.testing.assert_allclose(result.maps, expected.maps, atol=ATOL)

    async def main():
        async with AsyncRewardClient("http://localhost", uds=str(path), encoding="json") as client:
            assert await client.health() is True
            return await client.rewards(frames, targets=TARGETS)

    result = asyncio.run(main())
    np.testing.assert_allclose(result.rewards, expected.rewards, atol=ATOL)
