"""Slow readers against a real server (issue 26 item 4): a client that asks for a multi-MB JSON
answer and never reads it is dropped after ``--connections-send-timeout-s``, with the answer
buffered for it, instead of holding both for as long as it likes; ``/healthz`` answers
meanwhile."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import msgpack
import pytest

from tests.conftest import copy_warm_cache
from tests.servers import ServerProcess

pytestmark = pytest.mark.slow

SEND_TIMEOUT_S = 2.0
FRAMES = 256


def big_answer_request(port: int) -> bytes:
    """A small msgpack request whose JSON answer is megabytes: every frame's map and its top
    ten competing words per patch."""
    block = {"data": bytes(FRAMES * 3), "shape": [FRAMES, 1, 1, 3]}
    options = {"return_maps": True, "top_words": 10}
    body = msgpack.packb({"frames": block, "target": "cow", "options": options})
    head = (
        f"POST /v1/rewards HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
        "Content-Type: application/msgpack\r\nAccept: application/json\r\n"
        f"Content-Length: {len(body)}\r\n\r\n"
    )
    return head.encode() + body


def open_sockets(pid: int) -> int:
    return sum(1 for fd in Path(f"/proc/{pid}/fd").iterdir() if "socket" in os.readlink(fd))


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory, tiny_warm_text: Path) -> Path:
    return copy_warm_cache(tiny_warm_text, tmp_path_factory.mktemp("hostile-readers"))


def test_hostile_reader_that_never_reads_is_dropped_after_the_send_deadline(cache_dir: Path):
    args = ("--connections-send-timeout-s", str(SEND_TIMEOUT_S))
    with ServerProcess(cache_dir, args=args) as server:
        assert server.process is not None
        pid = server.process.pid
        with server.http(timeout=60) as client:
            full = client.post(
                "/v1/rewards",
                content=big_answer_request(server.port).split(b"\r\n\r\n", 1)[1],
                headers={"Content-Type": "application/msgpack"},
            )
        assert full.status_code == 200, full.text[:300]
        size = len(full.content)
        assert size > 8_000_000, size  # far more than the socket buffers hold
        health: list[int] = []
        with server.http(timeout=30) as client:
            health.append(client.get("/healthz").status_code)  # its connection is counted
            time.sleep(0.5)  # the first client's socket closes
            idle = open_sockets(pid)
            reader = socket.socket()
            reader.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # takes little
            reader.connect(("127.0.0.1", server.port))
            reader.sendall(big_answer_request(server.port))
            started = time.monotonic()
            while open_sockets(pid) <= idle and time.monotonic() - started < 10:
                time.sleep(0.05)  # accepted
            # held while the answer is computed and sent; dropped once the deadline passes
            while open_sockets(pid) > idle and time.monotonic() - started < 120:
                health.append(client.get("/healthz").status_code)
                time.sleep(0.25)
            dropped_s = time.monotonic() - started
            sockets_after = open_sockets(pid)
        received = 0
        reader.settimeout(10)
        try:
            while chunk := reader.recv(1 << 20):
                received += len(chunk)
        except OSError:  # reset by the server's abort
            pass
        reader.close()
    print(
        f"\nhostile slow reader: {size} B JSON answer never read -> dropped after "
        f"{dropped_s:.1f} s (send deadline {SEND_TIMEOUT_S:g} s), {received} B had reached it; "
        f"/healthz {len(health)} x 200 meanwhile"
    )
    assert sockets_after <= idle, "the non-reading client still holds its connection"
    assert received < size, (received, size)
    assert health and set(health) == {200}
