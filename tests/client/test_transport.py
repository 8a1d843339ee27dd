"""The sync client's own kept-alive connections (``reward_client/_transport.py``) against real
loopback servers: a stdlib HTTP/1.1 server that counts connections, closes them, stalls or
refuses; and a stand-in proxy that the client must still go through when the environment
names one (the path then is httpx's, which honours it)."""

from __future__ import annotations

import json
import os
import select
import socket
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler
from pathlib import Path
from typing import Any

import httpx
import pytest

from reward_client import RetryPolicy, RewardClient, UnavailableError
from reward_client._transport import handles
from tests.servers import QuietHTTPServer

MODEL = {"name": "stand-in", "fingerprint": "f", "weights": "w", "synthetic": False}
ONE_TRY = RetryPolicy(max_attempts=1)


class Recorder(BaseHTTPRequestHandler):
    """Answers ``/v1/model`` as JSON; ``/close`` answers with ``Connection: close``;
    ``/stall`` answers after the server's ``stall_s``; ``/then-hang-up`` closes the connection
    after answering, unannounced. Every connection and request line is
    recorded on the server."""

    protocol_version = "HTTP/1.1"  # keep-alive unless told otherwise

    def setup(self) -> None:
        super().setup()
        with self.server.lock:  # type: ignore[attr-defined]
            self.server.connections += 1  # type: ignore[attr-defined]

    def log_message(self, *args: Any) -> None:
        pass

    def do_GET(self) -> None:
        self.server.lines.append((self.requestline, dict(self.headers)))  # type: ignore[attr-defined]
        if self.path.endswith("/stall"):
            time.sleep(self.server.stall_s)  # type: ignore[attr-defined]
        body = json.dumps(MODEL).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        if self.path.endswith("/close"):
            self.send_header("Connection", "close")
            self.close_connection = True
        self.end_headers()
        self.wfile.write(body)
        if self.path.endswith("/then-hang-up"):  # unannounced, as an idle timeout does
            self.close_connection = True

    do_POST = do_GET


def serving(httpd: QuietHTTPServer) -> QuietHTTPServer:
    """``httpd`` with :class:`Recorder`'s records, serving on a thread."""
    httpd.lock, httpd.connections, httpd.lines, httpd.stall_s = threading.Lock(), 0, [], 0.0  # type: ignore[attr-defined]
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd


@pytest.fixture
def server() -> Iterator[QuietHTTPServer]:
    httpd = serving(QuietHTTPServer(("127.0.0.1", 0), Recorder))
    yield httpd
    httpd.shutdown()
    httpd.server_close()


def url(httpd: QuietHTTPServer) -> str:
    return f"http://127.0.0.1:{httpd.server_address[1]}"


def get(client: RewardClient, path: str) -> Any:
    return client._request("GET", path, retry=ONE_TRY).json()


def test_calls_share_one_kept_alive_connection(server):
    with RewardClient(url(server)) as client:
        for _ in range(5):
            assert get(client, "/v1/model") == MODEL
    assert server.connections == 1
    line, headers = server.lines[0]
    assert line == "GET /v1/model HTTP/1.1"
    assert headers["Host"] == url(server).removeprefix("http://")
    assert headers["User-Agent"] == "reward-client/0.1"


def test_post_sends_its_body_length_and_the_clients_headers(server):
    with RewardClient(url(server), api_key="k") as client:
        client._request("POST", "/v1/targets", b'{"instruction": "x"}', {"X-A": "1"}, ONE_TRY)
    line, headers = server.lines[0]
    assert line == "POST /v1/targets HTTP/1.1"
    assert headers["Content-Length"] == "20"
    assert headers["Authorization"] == "Bearer k" and headers["X-A"] == "1"


def test_a_connection_the_server_closed_while_idle_is_replaced_without_an_error(server):
    """The server hangs up on an idle keep-alive connection (its timeout, a restart): the next
    call notices before sending and opens a new one, within its one attempt."""
    with RewardClient(url(server)) as client:
        assert get(client, "/then-hang-up") == MODEL
        (idle,) = client._own._idle[("127.0.0.1", server.server_address[1])]
        assert select.select([idle.sock], [], [], 5)[0], "the server did not hang up"
        assert get(client, "/v1/model") == MODEL
    assert server.connections == 2


def test_connections_past_descriptor_1024_are_still_reused(server):
    """A process with many open files (an RL loop's envs, Ray) gets socket numbers past
    ``select``'s limit of 1024: the idle check must still tell an open connection from a
    closed one, or every call would silently open a new connection."""
    spare = []
    try:
        while not spare or spare[-1] < 1100:
            spare.append(os.dup(0))
        with RewardClient(url(server)) as client:
            for _ in range(3):
                assert get(client, "/v1/model") == MODEL
            (idle,) = client._own._idle[("127.0.0.1", server.server_address[1])]
            assert idle.sock.fileno() > 1024
    finally:
        for descriptor in spare:
            os.close(descriptor)
    assert server.connections == 1


def test_connection_close_is_honoured(server):
    with RewardClient(url(server)) as client:
        get(client, "/close")
        get(client, "/close")
        assert not any(client._own._idle.values())
    assert server.connections == 2


def test_a_refused_connection_is_the_clients_unavailable_error():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # closed again: nothing listens there
    client = RewardClient(f"http://127.0.0.1:{port}", timeout=2)
    with client, pytest.raises(UnavailableError, match="cannot reach"):
        client.model(retry=ONE_TRY)


def test_a_stalled_answer_times_out_as_unavailable(server):
    server.stall_s = 2.0
    with RewardClient(url(server), timeout=httpx.Timeout(0.3, connect=5.0)) as client:
        started = time.monotonic()
        with pytest.raises(UnavailableError, match="timed out"):
            get(client, "/stall")
        assert time.monotonic() - started < 1.5
        server.stall_s = 0.0
        assert get(client, "/v1/model") == MODEL  # the timed-out connection was dropped


def test_threads_each_get_a_connection_and_they_are_reused(server):
    with RewardClient(url(server)) as client:

        def calls() -> None:
            for _ in range(10):
                assert get(client, "/v1/model") == MODEL

        threads = [threading.Thread(target=calls) for _ in range(4)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    assert 1 <= server.connections <= 4
    assert len(server.lines) == 40


def test_unix_socket(tmp_path: Path):
    path = tmp_path / "s.sock"

    class UnixServer(QuietHTTPServer):
        address_family = socket.AF_UNIX

        def server_bind(self) -> None:
            self.socket.bind(self.server_address)

        def get_request(self) -> Any:
            request, _ = self.socket.accept()
            return request, ("local", 0)

    httpd = serving(UnixServer(str(path), Recorder))
    try:
        with RewardClient("http://localhost", uds=str(path)) as client:
            assert [get(client, "/v1/model") for _ in range(3)] == [MODEL] * 3
        assert httpd.connections == 1
        assert httpd.lines[0][1]["Host"] == "localhost"
    finally:
        httpd.shutdown()
        httpd.server_close()


def test_a_proxy_named_in_the_environment_is_still_used(server, monkeypatch):
    """httpx honours ``HTTP_PROXY``; so does the client, by sending such calls through httpx:
    the stand-in proxy receives the absolute URL."""
    monkeypatch.setenv("HTTP_PROXY", url(server))
    monkeypatch.delenv("NO_PROXY", raising=False)
    monkeypatch.delenv("no_proxy", raising=False)
    with RewardClient("http://reward.invalid:8000") as client:
        assert get(client, "/v1/model") == MODEL
    assert server.lines[0][0] == "GET http://reward.invalid:8000/v1/model HTTP/1.1"


def test_which_urls_the_own_connections_carry(monkeypatch):
    for name in ("HTTP_PROXY", "http_proxy", "ALL_PROXY", "all_proxy", "NO_PROXY", "no_proxy"):
        monkeypatch.delenv(name, raising=False)
    assert handles("http://127.0.0.1:8000")
    assert not handles("https://reward.example")
    monkeypatch.setenv("HTTP_PROXY", "http://proxy:3128")
    assert not handles("http://reward.example:8000")
    monkeypatch.setenv("NO_PROXY", "reward.example")
    assert handles("http://reward.example:8000")
