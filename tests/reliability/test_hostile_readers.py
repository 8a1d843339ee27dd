"""Slow readers and large answers against a real server (issue 26 item 4): a client that asks
for a multi-MB JSON answer and never reads it is dropped after ``--connections-send-timeout-s``,
with the answer buffered for it, instead of holding both for as long as it likes; ``/healthz``
answers meanwhile, and while such an answer is being built (on a decoding thread, not the event
loop)."""

from __future__ import annotations

import itertools
import json
import os
import socket
import threading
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


def read_response(sock: socket.socket) -> tuple[float, bytes]:
    """One HTTP/1.1 response with a ``Content-Length``: when its first byte came, and its body."""
    first = sock.recv(1 << 16)
    first_at = time.monotonic()
    head, _, body = first.partition(b"\r\n\r\n")
    while not _:
        more = sock.recv(1 << 16)
        assert more, "closed before the headers"
        head, _, body = (head + more).partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 200"), head[:200]
    length = next(
        int(line.split(b":", 1)[1])
        for line in head.split(b"\r\n")
        if line.lower().startswith(b"content-length:")
    )
    while len(body) < length:
        more = sock.recv(1 << 20)
        assert more, "closed mid-body"
        body += more
    return first_at, body


def longest_stall(answered_at: list[float], start: float, end: float) -> float:
    """The longest stretch of [start, end] in which no ``/healthz`` answer arrived."""
    marks = [start] + [t for t in answered_at if start < t < end] + [end]
    before = [t for t in answered_at if t <= start]
    after = [t for t in answered_at if t >= end]
    assert before and after, "the /healthz probe must run on both sides of the window"
    return max(b - a for a, b in itertools.pairwise(marks))


def test_hostile_healthz_answers_while_a_large_json_answer_is_built(cache_dir: Path):
    """The stretch between the end of the model's work (the answer's own timings) and the
    answer's first byte is the building of the 10 MB JSON; on the event loop, ``/healthz``
    stalls for all of it. Off the loop it keeps answering: its longest stall is a small part
    of that stretch (a relation of two durations of the same run, whatever the load)."""
    with ServerProcess(cache_dir) as server:
        answered_at: list[float] = []
        stop = threading.Event()

        def probe() -> None:
            with server.http(timeout=60) as client:
                while not stop.is_set():
                    assert client.get("/healthz").status_code == 200
                    answered_at.append(time.monotonic())

        prober = threading.Thread(target=probe, daemon=True)
        prober.start()
        with socket.create_connection(("127.0.0.1", server.port)) as sock:
            while prober.is_alive() and len(answered_at) < 3:
                time.sleep(0.05)
            sock.sendall(big_answer_request(server.port))
            sent_at = time.monotonic()
            first_at, body = read_response(sock)
        while prober.is_alive() and answered_at[-1] <= first_at:
            time.sleep(0.01)  # one answer after the window
        stop.set()
        prober.join(timeout=60)
    timings = json.loads(body)["timings_ms"]
    built_from = sent_at + (timings["decode"] + timings["total"]) / 1000
    window_s = first_at - built_from
    stall_s = longest_stall(answered_at, built_from, first_at)
    inside = sum(built_from < t < first_at for t in answered_at)
    print(
        f"\nhostile large answer: {len(body)} B JSON built in a {window_s * 1000:.0f} ms "
        f"window after the model; /healthz answered {inside} times inside it, longest "
        f"stall {stall_s * 1000:.0f} ms"
    )
    assert len(body) > 8_000_000, len(body)
    assert window_s > 0, timings
    assert stall_s < 0.5 * window_s, (stall_s, window_s)
