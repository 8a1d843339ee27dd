"""Slow and idle clients against a real server: half-open connections, slowloris headers and
bodies, stalled uploads, connection floods and log floods (issue 13, item 4).

Each attack runs beside a normal client; the bound under test must hold (the attacker's
connection is answered 408/503 and closed, memory stays bounded) and the normal client's
requests keep answering. Figures are printed for the README (``pytest -s``).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import statistics
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.conftest import copy_warm_cache
from tests.reliability.helpers import MSGPACK_HEADERS, rss_mb, small_frames_body
from tests.servers import ServerProcess

pytestmark = pytest.mark.slow

HEADER_TIMEOUT_S = 2.0
BODY_TIMEOUT_S = 2.0
MAX_CONNECTIONS = 48
MAX_BODY = 4 * 1024 * 1024
BUFFER_BUDGET = 8 * 1024 * 1024
WAIT_S = 30.0  # far above every timeout configured here


@pytest.fixture(scope="module")
def server(
    tmp_path_factory: pytest.TempPathFactory, tiny_warm_text: Path
) -> Iterator[ServerProcess]:
    cache = copy_warm_cache(tiny_warm_text, tmp_path_factory.mktemp("hostile-connections"))
    args = (
        "--connections-header-timeout-s", str(HEADER_TIMEOUT_S),
        "--connections-body-timeout-s", str(BODY_TIMEOUT_S),
        "--connections-max-connections", str(MAX_CONNECTIONS),
        "--connections-max-buffered-body-bytes", str(BUFFER_BUDGET),
        "--limits-max-body-bytes", str(MAX_BODY),
    )  # fmt: skip
    with ServerProcess(cache, args=args) as process:
        yield process


OPENED: list[socket.socket] = []


@pytest.fixture(autouse=True)
def close_sockets() -> Iterator[None]:
    """Every attacker socket is closed after its test, also when the test fails midway."""
    yield
    while OPENED:
        OPENED.pop().close()


def connect(server: ServerProcess) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=WAIT_S)
    OPENED.append(sock)
    return sock


def read_until_closed(sock: socket.socket) -> bytes:
    """Everything the server sends until it closes the connection (or WAIT_S passes)."""
    data = b""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            break
        except ConnectionResetError:
            break
        if not chunk:
            return data
        data += chunk
    raise AssertionError(f"the server did not close the connection within {WAIT_S} s: {data!r}")


def status_and_error(response: bytes) -> tuple[int, dict]:
    head, _, body = response.partition(b"\r\n\r\n")
    status = int(head.split(b" ", 2)[1])
    return status, json.loads(body)["error"]


def normal_latencies(client: httpx.Client, count: int = 5) -> list[float]:
    body = small_frames_body(1)
    times = []
    for _ in range(count):
        started = time.perf_counter()
        response = client.post("/v1/rewards", content=body, headers=MSGPACK_HEADERS)
        times.append(time.perf_counter() - started)
        assert response.status_code == 200, response.text
    return times


def fd_count(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def test_hostile_half_open_and_slowloris_headers_get_408_and_close(server: ServerProcess) -> None:
    assert server.process is not None
    with server.http(timeout=WAIT_S) as client:
        before = statistics.median(normal_latencies(client))
        silent = [connect(server) for _ in range(20)]  # connect, then say nothing
        trickling = [connect(server) for _ in range(5)]  # a header byte now and then
        for sock in trickling:
            sock.sendall(b"POST /v1/rewards HTTP/1.1\r\nHost: x\r\n")
        started = time.monotonic()
        beside = normal_latencies(client)
        while time.monotonic() - started < HEADER_TIMEOUT_S * 1.5:
            for sock in trickling:
                with contextlib.suppress(OSError):  # already closed by the server
                    sock.sendall(b"X")  # never a complete header line
            time.sleep(0.2)
        answers = [read_until_closed(sock) for sock in silent + trickling]
        after = normal_latencies(client)
    statuses = [status_and_error(answer) for answer in answers]
    assert all(status == 408 for status, _ in statuses), statuses
    assert all(error["code"] == "request_timeout" for _, error in statuses)
    print(
        f"\nhalf-open/slowloris headers: 25 connections answered 408 and closed after the "
        f"{HEADER_TIMEOUT_S:g} s header deadline; normal request median "
        f"{before * 1000:.1f} ms before, {statistics.median(beside) * 1000:.1f} ms beside, "
        f"{statistics.median(after) * 1000:.1f} ms after"
    )


def test_hostile_connection_flood_is_refused_503_and_kept_clients_answer(
    server: ServerProcess,
) -> None:
    assert server.process is not None
    pid = server.process.pid
    flood = 4 * MAX_CONNECTIONS
    with server.http(timeout=WAIT_S) as client:
        normal_latencies(client, 1)  # the normal client holds its keep-alive connection
        fds_before, rss_before = fd_count(pid), rss_mb(pid)
        sockets = [connect(server) for _ in range(flood)]
        beside = normal_latencies(client)
        fds_during = fd_count(pid)
        answers = [read_until_closed(sock) for sock in sockets]
        rss_after = rss_mb(pid)
        # once the idle ones are closed, a new client gets in again
        with server.http(timeout=WAIT_S) as fresh:
            assert fresh.get("/healthz").status_code == 200
    statuses = [status_and_error(answer) for answer in answers]
    refused = [error for status, error in statuses if status == 503]
    timed_out = [status for status, _ in statuses if status == 408]
    assert len(refused) + len(timed_out) == flood
    # The normal client's connection holds one slot, the rest of the cap went to the flood's
    # first connections: they are admitted, then time out. How many later ones are admitted as
    # those close depends on how fast this box opens sockets, so it is not counted; that the
    # cap held at every moment is the descriptor count below.
    assert all(status == 408 for status, _ in statuses[: MAX_CONNECTIONS - 1]), statuses
    assert refused, "a flood four times the cap was never refused"
    assert all(error["code"] == "overloaded" for error in refused)
    assert fds_during < fds_before + MAX_CONNECTIONS + 8  # refused sockets are closed at once
    print(
        f"\nconnection flood: {flood} idle connections against max_connections "
        f"{MAX_CONNECTIONS}: {len(refused)} refused 503 at once, {len(timed_out)} closed 408 "
        f"after the header deadline; server fds {fds_before} -> {fds_during}, RSS "
        f"{rss_before:.0f} -> {rss_after:.0f} MiB; normal request median "
        f"{statistics.median(beside) * 1000:.1f} ms beside"
    )


def body_head(length: int) -> bytes:
    return (
        f"POST /v1/rewards HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
        f"Content-Length: {length}\r\n\r\n"
    ).encode()


def test_hostile_trickled_body_gets_408_and_stalled_uploads_share_a_budget(
    server: ServerProcess,
) -> None:
    assert server.process is not None
    pid = server.process.pid
    upload = 3 * 1024 * 1024  # each stalled upload sends this much of a larger declared body
    with server.http(timeout=WAIT_S) as client:
        normal_latencies(client, 1)
        rss_before = rss_mb(pid)
        trickle = connect(server)
        trickle.sendall(body_head(1000) + b"{")
        stalled = []
        for _ in range(4):
            sock = connect(server)
            sock.sendall(body_head(upload + 1024) + b" " * upload)
            stalled.append(sock)
        trickle.sendall(b" ")
        beside = normal_latencies(client)
        rss_peak = rss_mb(pid)
        answers = [read_until_closed(sock) for sock in [trickle, *stalled]]
        rss_after = rss_mb(pid)
        # the budget came back: a complete body as large as a stalled one is parsed again
        late = client.post("/v1/rewards", content=b" " * upload + b"{}", headers={
            "Content-Type": "application/json"})  # fmt: skip
    statuses = [status_and_error(answer) for answer in answers]
    assert statuses[0][0] == 408 and statuses[0][1]["code"] == "request_timeout"
    stalled_statuses = sorted(status for status, _ in statuses[1:])
    # two 3 MiB bodies fit the 8 MiB budget; the others are refused as they pass it
    assert stalled_statuses == [408, 408, 503, 503], stalled_statuses
    assert all(e["code"] == "overloaded" for s, e in statuses[1:] if s == 503)
    assert late.status_code == 422, late.text
    print(
        f"\nslow bodies: a trickled body answered 408 after the {BODY_TIMEOUT_S:g} s body "
        f"deadline; 4 stalled {upload >> 20} MiB uploads against an {BUFFER_BUDGET >> 20} MiB "
        f"budget: 2 held then 408, 2 refused 503; RSS {rss_before:.0f} -> peak "
        f"{rss_peak:.0f} -> {rss_after:.0f} MiB; normal request median "
        f"{statistics.median(beside) * 1000:.1f} ms beside"
    )


def read_response(sock: socket.socket) -> bytes:
    """One HTTP response (head and its Content-Length of body), whether or not the server then
    closes the connection."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        assert chunk, f"the server closed the connection mid-answer: {data!r}"
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(
        int(line.split(b":", 1)[1])
        for line in head.split(b"\r\n")
        if line.lower().startswith(b"content-length:")
    )
    while len(body) < length:
        chunk = sock.recv(65536)
        assert chunk, f"the server closed the connection mid-body: {data!r}"
        body += chunk
    return head + b"\r\n\r\n" + body


def test_hostile_declared_oversized_body_is_refused_413_before_any_byte_of_it(
    server: ServerProcess,
) -> None:
    """Headers declaring a body over ``max_body_bytes``, then nothing: the declared length alone
    is refused (413), without waiting for a body that never comes (which would be a 408 after
    the body deadline). In process the body arrives with the headers, so only a socket shows it.
    """
    sock = connect(server)
    sock.sendall(body_head(MAX_BODY + 1))
    status, error = status_and_error(read_response(sock))
    assert (status, error["code"]) == (413, "payload_too_large"), (status, error)
    assert error["details"] == {"bytes": MAX_BODY + 1, "max": MAX_BODY}


def test_hostile_malformed_request_flood_logs_once(server: ServerProcess) -> None:
    log_before = server.log().count("Invalid HTTP request received.")
    for _ in range(200):
        sock = connect(server)
        sock.sendall(b"\x00\x01 not http at all\r\n\r\n")
        read_until_closed(sock)
        OPENED.remove(sock)
        sock.close()
    with server.http(timeout=WAIT_S) as client:
        assert client.get("/healthz").status_code == 200
    logged = server.log().count("Invalid HTTP request received.") - log_before
    assert logged <= 1, logged
    print(f"\nlog flood: 200 malformed requests -> {logged} log line(s)")


def test_hostile_connection_cap_stays_below_the_descriptor_limit(warm_cache_dir: Path) -> None:
    """With a low ``ulimit -n`` the cap is lowered to fit it, so a flood is refused cleanly
    instead of failing the accept loop (which logged a traceback per attempt)."""
    soft = 400

    class LimitedServer(ServerProcess):
        def command(self) -> list[str]:
            return ["prlimit", f"--nofile={soft}:{soft}", "--", *super().command()]

    with LimitedServer(warm_cache_dir, args=("--connections-header-timeout-s", "60")) as limited:
        # the admitted connections stay open for the whole flood (a shorter header deadline
        # would free their slots for the flood's last connections, which then time out: 408)
        sockets = [socket.create_connection(("127.0.0.1", limited.port)) for _ in range(600)]
        try:
            with limited.http(timeout=WAIT_S) as client:
                time.sleep(0.5)
                answers = []
                for sock in sockets[-50:]:  # the last ones are past any cap that fits
                    sock.settimeout(WAIT_S)
                    answers.append(sock.recv(200))
        finally:
            for sock in sockets:
                sock.close()
        with limited.http(timeout=WAIT_S) as client:
            assert client.get("/healthz").status_code == 200
        log = limited.log()
    assert all(answer.startswith(b"HTTP/1.1 503") for answer in answers), [
        a for a in answers if not a.startswith(b"HTTP/1.1 503")
    ][:3]
    assert "lowered to" in log
    assert "out of system resource" not in log and "Too many open files" not in log
