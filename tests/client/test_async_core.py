"""The async client drives a frames call through the sync client's core, against a real server.

One ``reward-service serve`` (the tiny synthetic model) advertises a limit of two frames per
request; a call of five frames larger than the model input is downsized and split into three
requests by both clients. They must send the same requests and get the same answers, in frame
order: what to send lives in one place (``ClientCore._exchange``), only the awaiting differs.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from reward_client import AsyncRewardClient, RewardClient
from tests.servers import ServerProcess

FRAMES_PER_REQUEST = 2
TARGETS = ["cow", "pig", "sheep", "cow", "tree"]


def big_frames(count: int) -> np.ndarray:
    """uint8 [count, 320, 512, 3]: twice the model input each way, every frame different."""
    rng = np.random.default_rng(7)
    return rng.integers(0, 256, (count, 320, 512, 3), dtype=np.uint8)


async def async_calls(url: str, frames: np.ndarray) -> tuple[Any, Any, int, Any]:
    async with AsyncRewardClient(url) as client:
        rewards = await client.rewards(frames, targets=TARGETS)
        embeddings = await client.embeddings(frames)
        return rewards, embeddings, client.requests_sent, await client.server_info()


@pytest.mark.slow  # a real server
def test_async_and_sync_clients_plan_split_and_join_a_call_the_same_way(
    tiny_engine, tiny_cache_dir: Path
):
    frames = big_frames(len(TARGETS))
    limit = ("--limits-max-frames-per-request", str(FRAMES_PER_REQUEST))
    with ServerProcess(tiny_cache_dir, args=limit) as server:
        with RewardClient(server.url) as client:
            rewards = client.rewards(frames, targets=TARGETS)
            embeddings = client.embeddings(frames)
            sync_sent, sync_info = client.requests_sent, client.server_info()
            one_by_one = [client.rewards(frames[i], target=t) for i, t in enumerate(TARGETS)]
        async_rewards, async_embeddings, async_sent, async_info = asyncio.run(
            async_calls(server.url, frames)
        )
    # /v1/model once, then 3 requests per call (2 + 2 + 1 frames): planned, nothing refused
    assert sync_sent == async_sent == 1 + 3 + 3
    assert async_info == sync_info and async_info.limits.max_frames_per_request == 2
    assert async_rewards.targets == rewards.targets == TARGETS
    np.testing.assert_allclose(async_rewards.rewards, rewards.rewards, atol=1e-6)
    np.testing.assert_allclose(async_rewards.maps, rewards.maps, atol=1e-6)
    np.testing.assert_allclose(async_embeddings.embeddings, embeddings.embeddings, atol=1e-6)
    # in frame order, and downsized as one frame alone is
    alone = np.concatenate([result.rewards for result in one_by_one])
    np.testing.assert_allclose(async_rewards.rewards, alone, atol=1e-5)
    assert len(set(np.round(alone, 6))) == len(TARGETS)  # every frame's reward differs
