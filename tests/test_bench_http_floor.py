"""The request-floor bench's canned servers (``bench/http_floor.py``) must read each request's
whole body before answering, on a kept-alive connection, or the floor they measure is below what
any real server pays, and the split of the service's time in docs/performance.md is wrong."""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from bench.http_floor import post, start_floor
from reward_client._transport import KeepAliveConnections
from reward_client._wire import encode_rewards_request

REPLY = bytes(range(256)) * 7  # any bytes: the servers send them as they are


@pytest.mark.parametrize("kind", ["asyncio", "uvicorn"])
def test_floor_server_reads_each_whole_body_and_answers_the_canned_reply(kind, tmp_path):
    reply_path = tmp_path / "reply.msgpack"
    reply_path.write_bytes(REPLY)
    process, url = start_floor(kind, reply_path)
    connections = KeepAliveConnections(httpx.Timeout(30.0))
    try:
        frames = np.random.default_rng(0).integers(0, 256, (2, 240, 320, 3), dtype=np.uint8)
        large, headers = encode_rewards_request(frames, {"targets": ["cow"]}, {}, "msgpack")
        small, _ = encode_rewards_request(frames[:1, :8, :8], {"targets": ["cow"]}, {}, "msgpack")
        for body in (large, small, large):  # one connection: each answer ends where it should
            reply = post(connections, url, body, headers)
            assert reply.content == REPLY
            assert int(reply.headers["x-body-bytes"]) == len(body)
    finally:
        connections.close()
        process.kill()
        process.wait()
