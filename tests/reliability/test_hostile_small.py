"""The smaller hostile inputs against a real server (issue 13, item 6): odd HTTP methods,
hostile request ids and paths, clients that leave mid-body, host-reflecting redirects, and
secrets on the command line."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import copy_warm_cache
from tests.reliability.helpers import metric
from tests.servers import ServerProcess

pytestmark = pytest.mark.slow

LLM_KEY = "llm-secret-on-argv"


@pytest.fixture(scope="module")
def server(
    tmp_path_factory: pytest.TempPathFactory, tiny_warm_text: Path
) -> Iterator[ServerProcess]:
    cache = copy_warm_cache(tiny_warm_text, tmp_path_factory.mktemp("hostile-small"))
    # --log-level info: the observer logs every 4xx/5xx with its path. The LLM key comes the
    # only way it may, from the environment (a flag is refused: see the last test).
    args = ("--log-level", "info")
    with pytest.MonkeyPatch.context() as env:
        env.setenv("REWARD_SERVICE_LLM__API_KEY", LLM_KEY)
        with ServerProcess(cache, args=args) as process:
            yield process


def series(text: str, name: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith(name + "{")]


def test_hostile_odd_methods_share_one_metric_label(server: ServerProcess) -> None:
    with server.http() as client:
        for index in range(60):
            response = client.request(f"BREW{index}", "/v1/model")
            assert response.status_code == 405
        client.request("PATCH", "/v1/model")
        text = client.get("/metrics").text
    methods = {re.search(r'method="([^"]*)"', line).group(1)  # type: ignore[union-attr]
               for line in series(text, "reward_http_requests_total")}  # fmt: skip
    assert metric(text, "reward_http_requests_total", method="other") == 60
    assert metric(text, "reward_http_requests_total", method="PATCH") == 1
    assert not any(m.startswith("BREW") for m in methods), methods
    print(f"\nmetric labels: 60 odd methods -> method labels {sorted(methods)}")


@pytest.mark.parametrize(
    ("sent", "kept"),
    [
        ("trainer-7.step_12", True),
        ("a" * 64, True),
        ("a" * 65, False),
        ("evil\x01id", False),
        ('quote"and space', False),
        ("", False),
    ],
)
def test_hostile_request_ids_are_plain_tokens(server: ServerProcess, sent: str, kept: bool) -> None:
    with server.http() as client:
        headers = {"X-Request-ID": sent} if sent else {}
        response = client.get("/v1/missing", headers=headers)
    rid = response.headers["x-request-id"]
    assert response.json()["error"]["request_id"] == rid
    if kept:
        assert rid == sent
    else:
        assert rid != sent and re.fullmatch(r"[0-9a-f]{32}", rid), rid


def test_hostile_path_with_newline_is_logged_escaped(server: ServerProcess) -> None:
    forged = "2026-01-01 00:00:00,000 ERROR reward_service: FORGED"
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
        path = "/v1/x%0a" + forged.replace(" ", "%20")
        sock.sendall(f"GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n".encode())
        answer = b""
        while chunk := sock.recv(65536):
            answer += chunk
    assert answer.startswith(b"HTTP/1.1 404")
    deadline = time.monotonic() + 10
    while "/v1/x\\n" not in server.log() and time.monotonic() < deadline:
        time.sleep(0.05)
    log = server.log()
    assert "/v1/x\\n2026-01-01" in log  # the newline is written as \n, on the same line
    assert not any(line.startswith(forged) for line in log.splitlines())


def test_hostile_disconnect_mid_body_counts_as_499(server: ServerProcess) -> None:
    with server.http() as client:
        before = client.get("/metrics").text
    for _ in range(3):
        with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
            sock.sendall(
                b"POST /v1/rewards HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                b"Content-Length: 100000\r\n\r\n" + b"{" * 1000
            )
            time.sleep(0.2)  # the guard is reading the body when the client goes
    deadline = time.monotonic() + 10
    with server.http() as client:
        while time.monotonic() < deadline:
            after = client.get("/metrics").text
            if metric(after, "reward_http_requests_total", status="499") >= 3:
                break
            time.sleep(0.1)
    name = "reward_http_requests_total"
    assert metric(after, name, status="499") - metric(before, name, status="499") == 3
    assert metric(after, name, status="500") == metric(before, name, status="500")


def test_hostile_trailing_slash_is_404_without_a_host_redirect(server: ServerProcess) -> None:
    with server.http() as client:
        response = client.get("/v1/model/", headers={"Host": "evil.example"})
    assert response.status_code == 404
    assert "location" not in response.headers
    assert response.json()["error"]["code"] == "not_found"


def test_hostile_secret_flags_are_refused_and_keys_never_in_cmdline(
    server: ServerProcess, tmp_path: Path, tiny_warm_text: Path
) -> None:
    """Keys given as flags would stay readable in /proc/PID/cmdline for the life of the
    process (issue 26 item 8): they are refused before anything starts, naming where a key
    goes instead; a server given its keys by the environment or a file never shows them."""
    assert server.process is not None
    cmdline = Path(f"/proc/{server.process.pid}/cmdline").read_bytes()
    assert b"reward_service.cli" in cmdline and LLM_KEY.encode() not in cmdline
    assert LLM_KEY not in server.log()
    keys_file = tmp_path / "keys"
    keys_file.write_text("file-key-1\n")
    cache = copy_warm_cache(tiny_warm_text, tmp_path / "cache")
    with ServerProcess(cache, args=("--auth-api-keys-file", str(keys_file))) as locked:
        assert locked.process is not None
        cmdline = Path(f"/proc/{locked.process.pid}/cmdline").read_bytes()
        with locked.http() as client:
            assert client.get("/v1/model").status_code == 401
            keyed = client.get("/v1/model", headers={"X-API-Key": "file-key-1"})
    assert keyed.status_code == 200 and b"file-key-1" not in cmdline
    for flag, env in (
        ("--auth-api-keys", "REWARD_SERVICE_AUTH__API_KEYS"),
        ("--llm-api-key", "REWARD_SERVICE_LLM__API_KEY"),
    ):
        refused = subprocess.run(
            [sys.executable, "-m", "reward_service.cli", "serve", flag, "secret-on-argv"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert refused.returncode == 2, refused.stderr
        assert f"{flag} is refused" in refused.stderr and env in refused.stderr
        assert "secret-on-argv" not in refused.stderr
    help_text = subprocess.run(
        [sys.executable, "-m", "reward_service.cli", "serve", "--help"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    flat = " ".join(help_text.split())
    for flag in ("--auth-api-keys ", "--llm-api-key "):
        after_flag = flat.rsplit(flag, 1)[1][:400]  # its help entry, after the usage line
        assert "visible to every local user in `ps`" in after_flag, after_flag
