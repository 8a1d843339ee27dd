"""Hostile clients against the Serve deployment on a real local Ray cluster (issue 26 item 3).

Serve's HTTP proxy runs uvicorn with only a keep-alive timer (``HTTPOptions`` offers
``keep_alive_timeout_s`` and ``request_timeout_s``, neither of which starts before a request's
headers are in), so a connection that never sends its headers is held for ever. The documented
answer is the project's nginx site in front of Serve's proxy: the same template as in front of
``reward-service serve`` replicas, run here for real. A client that leaves mid-upload makes
Serve's proxy cancel the replica's request; the replica counts it as 499, as ``serve`` does.
"""

from __future__ import annotations

import re
import select
import socket
import time
from collections.abc import Iterator
from urllib.parse import urlsplit

import httpx
import pytest

pytest.importorskip("ray", reason="the ray extra is not installed")

from tests.ray.conftest import deployed, tiny_settings
from tests.reliability.helpers import metric
from tests.servers import REPO, NginxProcess

pytestmark = [pytest.mark.ray, pytest.mark.slow]

APP_NAME = "reward-service-proxy"
HALF_OPEN = 200  # the test nginx has 256 worker connections (tests/servers.py)
HEADER_TIMEOUT_S = float(
    re.search(
        r"client_header_timeout (\d+)s",
        (REPO / "docker/nginx/reward-service.conf.template").read_text(),
    ).group(1)  # type: ignore[union-attr]
)


@pytest.fixture(scope="module")
def app(serve_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """One replica (so its ``/metrics`` are all the deployment's); yields the proxy's URL."""
    cache = tmp_path_factory.mktemp("ray-proxy-cache")
    with deployed({"num_replicas": 1, "num_cpus": 0.5, "settings": tiny_settings(cache)}, APP_NAME):
        yield serve_url


@pytest.fixture(scope="module")
def nginx(app: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[NginxProcess]:
    proxy = urlsplit(app)
    server = NginxProcess(tmp_path_factory.mktemp("nginx-serve"), [proxy.netloc])
    server.start(timeout_s=60)
    try:
        yield server
    finally:
        server.stop()


def closed_by_peer(sock: socket.socket) -> bool:
    """The peer closed (EOF or reset); an open socket with nothing to read is not."""
    if not select.select([sock], [], [], 0)[0]:
        return False
    try:
        return sock.recv(1 << 16) == b""
    except OSError:
        return True


def test_ray_serve_behind_nginx_closes_half_open_connections(app: str, nginx: NginxProcess):
    """``HALF_OPEN`` connections to nginx that never send a byte are all closed after the
    template's header timeout while a client's requests go through; the same silent
    connections made to Serve's proxy directly are printed (the reason for nginx)."""
    proxy = urlsplit(app)
    silent = [socket.create_connection(("127.0.0.1", nginx.port)) for _ in range(HALF_OPEN)]
    direct = [socket.create_connection((proxy.hostname, proxy.port)) for _ in range(20)]
    closed: set[int] = set()
    answers: list[int] = []
    started = time.monotonic()
    try:
        with httpx.Client(base_url=nginx.url, timeout=30) as client:
            while len(closed) < HALF_OPEN and time.monotonic() - started < 6 * HEADER_TIMEOUT_S:
                answers.append(client.get("/healthz").status_code)
                closed |= {i for i, s in enumerate(silent) if i not in closed and closed_by_peer(s)}
                time.sleep(0.2)
        waited_s = time.monotonic() - started
        direct_open = sum(not closed_by_peer(s) for s in direct)
    finally:
        for sock in silent + direct:
            sock.close()
    print(
        f"\nray proxy: {HALF_OPEN} silent connections to nginx in front of Serve: "
        f"{len(closed)} closed within {waited_s:.1f} s (header timeout {HEADER_TIMEOUT_S:g} s), "
        f"{len(answers)} x /healthz through nginx meanwhile; {direct_open} of {len(direct)} "
        "made to Serve's proxy directly still open"
    )
    assert len(closed) == HALF_OPEN
    assert answers and set(answers) == {200}


def test_ray_serve_counts_an_aborted_upload_as_499(app: str):
    """Serve's proxy cancels the replica's request when its client leaves mid-body; the
    replica's metrics count 499 for it (before: 500, as if the service had failed)."""
    proxy = urlsplit(app)
    name = "reward_http_requests_total"
    with httpx.Client(base_url=app, timeout=30) as client:
        before = client.get("/metrics").text
        for _ in range(3):
            with socket.create_connection((proxy.hostname, proxy.port), timeout=10) as sock:
                sock.sendall(
                    b"POST /v1/rewards HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                    b"Content-Length: 100000\r\n\r\n" + b"{" * 1000
                )
                time.sleep(0.5)  # the replica's guard is reading the body when the client goes
        started = time.monotonic()
        while time.monotonic() - started < 30:
            after = client.get("/metrics").text
            if metric(after, name, status="499") - metric(before, name, status="499") >= 3:
                break
            time.sleep(0.2)
    print(
        f"\nray proxy: 3 aborted uploads -> "
        f"{metric(after, name, status='499') - metric(before, name, status='499'):g} x 499, "
        f"{metric(after, name, status='500') - metric(before, name, status='500'):g} x 500"
    )
    assert metric(after, name, status="499") - metric(before, name, status="499") == 3
    assert metric(after, name, status="500") == metric(before, name, status="500")
