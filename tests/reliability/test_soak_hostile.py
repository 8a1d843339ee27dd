"""Memory after a soak of mixed hostile and normal traffic (issue 26 item 9), real server.

Large answers and bodies (JSON answers with top words, raw frame blocks, msgpack and JSON bombs
refused from their headers, half-open connections, aborted uploads) leave glibc's heaps holding
hundreds of MB of freed blocks; before the allocator trimmer
(``reward_service/server/allocator.py``) the server's RSS stayed at that high-water mark. Here
the RSS after the soak, once the trimmer has had two turns, must be back within ``BOUND_MB`` of
the RSS before it (normal traffic only).
``REWARD_HOSTILE_SOAK_SECONDS`` sets the soak's length (default 60).
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

import httpx
import msgpack
import numpy as np
import pytest

from reward_service.options import HEAP_CHECK_S
from tests.reliability.helpers import MSGPACK_HEADERS, rss_mb, small_frames_body
from tests.servers import ServerProcess

SOAK_S = float(os.environ.get("REWARD_HOSTILE_SOAK_SECONDS", "60"))
BOUND_MB = 100
NESTED = msgpack.packb({"target": "cow", "frames": [[[]] * 4096] * 4096})  # 17 MB, refused
LISTED = ('{"target":"cow","frames":[' + ",".join(["0"] * 2_000_000) + "]}").encode()  # 4 MB


def top_words_answer_body(frames: int) -> bytes:
    """A small request for a JSON answer of ``frames`` maps with ten top words per patch."""
    block = {"data": bytes(frames * 3), "shape": [frames, 1, 1, 3]}
    options = {"return_maps": True, "top_words": 10}
    return msgpack.packb({"frames": block, "target": "cow", "options": options})


def raw_block_body(frames: int, seed: int) -> bytes:
    """``frames`` random 160×256 frames as one raw block (8 MB for 64)."""
    data = np.random.default_rng(seed).integers(0, 256, (frames, 160, 256, 3), dtype=np.uint8)
    block = {"data": data.tobytes(), "shape": list(data.shape)}
    return msgpack.packb({"frames": block, "target": "cow", "options": {"return_maps": True}})


def hostile_round(server: ServerProcess, client: httpx.Client, seed: int) -> list[int]:
    """One pass of every attack; the statuses of those that get an answer."""
    statuses = [
        client.post(
            "/v1/rewards",
            content=top_words_answer_body(64),
            headers={"Content-Type": "application/msgpack"},
        ).status_code,
        client.post(
            "/v1/rewards", content=raw_block_body(64, seed), headers=MSGPACK_HEADERS
        ).status_code,
        client.post("/v1/rewards", content=NESTED, headers=MSGPACK_HEADERS).status_code,
        client.post(
            "/v1/rewards", content=LISTED, headers={"Content-Type": "application/json"}
        ).status_code,
    ]
    silent = [socket.create_connection(("127.0.0.1", server.port)) for _ in range(50)]
    with socket.create_connection(("127.0.0.1", server.port)) as sock:  # leaves mid-body
        sock.sendall(
            b"POST /v1/rewards HTTP/1.1\r\nHost: x\r\nContent-Type: application/msgpack\r\n"
            b"Content-Length: 30000000\r\n\r\n" + bytes(4_000_000)
        )
    for sock in silent:
        sock.close()
    return statuses


@pytest.mark.slow
def test_soak_hostile_and_normal_traffic_memory_comes_back(warm_cache_dir: Path):
    with ServerProcess(warm_cache_dir, args=("--log-level", "error")) as server:
        assert server.process is not None
        pid = server.process.pid
        normal = small_frames_body(4)
        normal_status: list[int] = []
        stop = threading.Event()

        def normal_client() -> None:
            with server.http(timeout=120) as client:
                while not stop.is_set():
                    normal_status.append(
                        client.post(
                            "/v1/rewards", content=normal, headers=MSGPACK_HEADERS
                        ).status_code
                    )

        with server.http(timeout=120) as client:
            for _ in range(5):
                client.post("/v1/rewards", content=normal, headers=MSGPACK_HEADERS)
        before = rss_mb(pid)
        workers = [threading.Thread(target=normal_client, daemon=True) for _ in range(2)]
        for worker in workers:
            worker.start()
        hostile: list[int] = []
        peak = before
        started = time.monotonic()
        with server.http(timeout=120) as client:
            while time.monotonic() - started < SOAK_S:
                hostile += hostile_round(server, client, seed=len(hostile))
                peak = max(peak, rss_mb(pid))
        stop.set()
        for worker in workers:
            worker.join(timeout=120)
        time.sleep(2.5 * HEAP_CHECK_S)  # the trimmer's next two checks
        after = rss_mb(pid)
    print(
        f"\nhostile soak: {SOAK_S:g} s, {len(hostile) // 4} hostile rounds "
        f"(statuses {sorted(set(hostile))}), {len(normal_status)} normal requests "
        f"(statuses {sorted(set(normal_status))}); RSS {before:.0f} MB before, peak "
        f"{peak:.0f} MB, {after:.0f} MB after ({after - before:+.0f} MB)"
    )
    assert hostile and set(hostile) <= {200, 413, 503}, sorted(set(hostile))
    assert normal_status and set(normal_status) <= {200, 503}, sorted(set(normal_status))
    assert after - before < BOUND_MB, (before, peak, after)
