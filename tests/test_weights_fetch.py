"""fetch_weights against a real HTTP server on 127.0.0.1 (the machine has no internet).

The server serves a random ~2.5 MB file with Range support and can be switched to misbehave in
the ways real hosts do: ignore ranges, fail with 500, drop the connection mid-body, serve an
HTML page or 404. Under ``/uc`` it behaves as Google Drive does for a large file today: a redirect
to ``/download``, which answers the "can't scan this file for viruses" page (setting a cookie) and
serves the file only when the page's form comes back with every hidden input AND the cookie;
``/quota`` answers Drive's quota page.
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler
from pathlib import Path
from urllib.parse import parse_qsl, urlsplit

import pytest

from reward_service.errors import WeightsFetchError
from reward_service.options import OFFICIAL_ATTN_FILENAME, default_weights_path
from reward_service.weights.fetch import fetch_weights, file_md5
from tests.servers import QuietHTTPServer

DRIVE_ID = "1uaZM1ZLBz2dZWcn85rZmjP7LV6Sg5PZW"
DRIVE_UUID = "4f1c2e9a-0b7d-4c5e-9a31-5d8e6f7a2b10"
DRIVE_AT = "AN8xHoq3kYV0bJr6y2wT:1765779600000"  # a hidden input beyond id/export/confirm/uuid
DRIVE_COOKIE = "download_warning_13058876669334088843"


def virus_scan_page(action: str) -> bytes:
    """Drive's interstitial for a file too large to scan, as served by drive.usercontent."""
    return f"""<!DOCTYPE html><html><head><title>Google Drive - Virus scan warning</title>
<meta http-equiv="content-type" content="text/html; charset=utf-8"/><style nonce="x">
.goog-inline-block{{position:relative;display:inline-block}}</style>
<link rel="icon" href="//ssl.gstatic.com/docs/doclist/images/drive_2022q3_32dp.png"/></head>
<body><div class="uc-main"><div id="uc-text"><p class="uc-warning-caption">Google Drive can&#39;t
scan this file for viruses.</p><p class="uc-warning-subcaption"><span class="uc-name-size"><a
href="/open?id={DRIVE_ID}">attn.pth</a> (634M)</span> is too large for Google to scan for
viruses. Would you still like to download this file?</p>
<form id="download-form" action="{action}" method="get"><input type="submit"
id="uc-download-link" class="goog-inline-block jfk-button jfk-button-action"
value="Download anyway"/><input type="hidden" name="id" value="{DRIVE_ID}"><input type="hidden"
name="export" value="download"><input type="hidden" name="confirm" value="t"><input
type="hidden" name="uuid" value="{DRIVE_UUID}"><input type="hidden" name="at"
value="{DRIVE_AT}"></form></div></div><div class="uc-footer"><hr class="uc-footer-divider">
</div></body></html>""".encode()


QUOTA_PAGE = b"""<!DOCTYPE html><html><head><title>Google Drive - Quota exceeded</title>
<meta http-equiv="content-type" content="text/html; charset=utf-8"/></head><body>
<div class="uc-main"><div id="uc-text"><p class="uc-error-caption">Sorry, you can&#39;t view or
download this file at this time.</p><p class="uc-error-subcaption">Too many users have viewed or
downloaded this file recently. Please try accessing the file again later. If the file you are
trying to access is particularly large or is shared with many people, it may take up to 24 hours
to be able to view or download the file. If you still can't access a file after 24 hours, contact
your domain administrator.</p></div></div></body></html>"""


@dataclass
class FileServer:
    """Switches and request log of the test server; flip switches before calling fetch."""

    payload: bytes
    url: str = ""
    ignore_ranges: bool = False
    fail_first: int = 0  # answer this many requests with 500
    drop_once: bool = False  # send half the body of the next response, then close
    html: bool = False
    html_as_binary: bool = False  # an HTML page labelled application/octet-stream
    not_found: bool = False
    requests: list[dict[str, str]] = field(default_factory=list)
    paths: list[str] = field(default_factory=list)

    @property
    def base(self) -> str:
        return self.url.removesuffix("/attn.pth")

    @property
    def drive_url(self) -> str:
        return f"{self.base}/uc?export=download&id={DRIVE_ID}"

    @property
    def md5(self) -> str:
        return hashlib.md5(self.payload).hexdigest()


def _handler(state: FileServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, format: str, *args: object) -> None:  # keep test output clean
            pass

        def _reply(self, status: int, body: bytes, headers: dict[str, str]) -> None:
            self.send_response(status)
            for key, value in {"Content-Length": str(len(body)), **headers}.items():
                self.send_header(key, value)
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:
            state.requests.append(dict(self.headers.items()))
            state.paths.append(self.path)
            data, size = state.payload, len(state.payload)
            url = urlsplit(self.path)
            if url.path == "/uc":  # drive.google.com/uc hands over to drive.usercontent
                return self._reply(303, b"", {"Location": f"/download?{url.query}"})
            if url.path == "/quota":
                return self._reply(200, QUOTA_PAGE, {"Content-Type": "text/html; charset=utf-8"})
            if url.path == "/download" and not self._drive_confirmed(dict(parse_qsl(url.query))):
                page = virus_scan_page(f"{state.base}/download")
                return self._reply(
                    200,
                    page,
                    {
                        "Content-Type": "text/html; charset=utf-8",
                        "Set-Cookie": f"{DRIVE_COOKIE}=t; Path=/; HttpOnly",
                    },
                )
            if state.fail_first > 0:
                state.fail_first -= 1
                return self._reply(500, b"boom", {"Content-Type": "text/plain"})
            if state.not_found:
                return self._reply(404, b"not found", {"Content-Type": "text/plain"})
            if state.html or state.html_as_binary:
                page = b"<html><body>Google Drive can't scan this file for viruses.</body></html>"
                kind = "application/octet-stream" if state.html_as_binary else "text/html"
                return self._reply(200, page, {"Content-Type": kind})
            status, start = 200, 0
            headers = {"Content-Type": "application/octet-stream", "Accept-Ranges": "bytes"}
            rng = self.headers.get("Range")
            if rng and not state.ignore_ranges:
                start = int(rng.removeprefix("bytes=").split("-")[0])
                if start >= size:
                    return self._reply(416, b"", {"Content-Range": f"bytes */{size}"})
                status = 206
                headers["Content-Range"] = f"bytes {start}-{size - 1}/{size}"
            body = data[start:]
            self.send_response(status)
            for key, value in {"Content-Length": str(len(body)), **headers}.items():
                self.send_header(key, value)
            self.end_headers()
            if state.drop_once:
                state.drop_once = False
                self.wfile.write(body[: len(body) // 2])
                self.wfile.flush()
                self.close_connection = True
                return None
            self.wfile.write(body)
            return None

        def _drive_confirmed(self, query: dict[str, str]) -> bool:
            form = {"id": DRIVE_ID, "export": "download", "confirm": "t", "uuid": DRIVE_UUID}
            cookie = f"{DRIVE_COOKIE}=t" in self.headers.get("Cookie", "")
            return cookie and query == {**form, "at": DRIVE_AT}

    return Handler


@pytest.fixture
def server(tmp_path: Path) -> Iterator[FileServer]:
    """A stand-in weights mirror in a thread, serving 2.5 MB of random bytes. The tests on it are
    marked slow: the fast loop left them out before the marks were written out (their fixture
    shares its name with e2e's server process), and a few download the file several times."""
    payload = os.urandom(2_500_000 + 12_345)  # odd size: catches off-by-one in range maths
    served = tmp_path / "srv" / "attn.pth"
    served.parent.mkdir()
    served.write_bytes(payload)
    state = FileServer(payload=served.read_bytes())
    httpd = QuietHTTPServer(("127.0.0.1", 0), _handler(state))
    httpd.daemon_threads = True
    state.url = f"http://127.0.0.1:{httpd.server_address[1]}/attn.pth"
    thread = threading.Thread(target=httpd.serve_forever, args=(0.05,), daemon=True)
    thread.start()
    try:
        yield state
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(timeout=5)


@pytest.fixture
def dest_dir(tmp_path: Path) -> Path:
    """Where the fetched file goes: apart from what the server serves, so leftovers are exact."""
    path = tmp_path / "cache" / "weights"
    path.mkdir(parents=True)
    return path


def _fetch(server: FileServer, dest_dir: Path, **kwargs: object) -> Path:
    opts: dict[str, object] = {
        "urls": [server.url],
        "md5": server.md5,
        "progress": False,
        "timeout_s": 5.0,
        "backoff_s": 0.01,
    }
    opts.update(kwargs)
    return fetch_weights(dest_dir, **opts)  # type: ignore[arg-type]


def _leftovers(dest_dir: Path) -> list[str]:
    return sorted(p.name for p in dest_dir.iterdir()) if dest_dir.exists() else []


@pytest.mark.slow
def test_weights_fetch_fresh_download_verifies_md5(server: FileServer, dest_dir: Path) -> None:
    dest_dir = dest_dir / "created" / "on" / "demand"
    path = _fetch(server, dest_dir, progress=True)
    assert path == dest_dir / OFFICIAL_ATTN_FILENAME
    assert path.read_bytes() == server.payload
    assert file_md5(path) == server.md5
    assert _leftovers(dest_dir) == [OFFICIAL_ATTN_FILENAME]  # no .part left behind
    assert len(server.requests) == 1
    assert "Range" not in server.requests[0]


@pytest.mark.slow
def test_weights_fetch_present_file_is_not_downloaded_again(
    server: FileServer, dest_dir: Path
) -> None:
    _fetch(server, dest_dir)
    assert len(server.requests) == 1
    path = _fetch(server, dest_dir)
    assert len(server.requests) == 1
    assert path.read_bytes() == server.payload


@pytest.mark.slow
def test_weights_fetch_present_file_with_wrong_md5_is_replaced(
    server: FileServer, dest_dir: Path
) -> None:
    (dest_dir / OFFICIAL_ATTN_FILENAME).write_bytes(b"stale checkpoint")
    path = _fetch(server, dest_dir)
    assert len(server.requests) == 1
    assert path.read_bytes() == server.payload


@pytest.mark.slow
def test_weights_fetch_resumes_after_dropped_connection(server: FileServer, dest_dir: Path) -> None:
    server.drop_once = True
    path = _fetch(server, dest_dir)
    assert len(server.requests) == 2
    rng = server.requests[1].get("Range", "")
    assert rng.startswith("bytes=")
    resumed_at = int(rng.removeprefix("bytes=").rstrip("-"))
    assert 0 < resumed_at < len(server.payload)
    assert path.read_bytes() == server.payload
    assert _leftovers(dest_dir) == [OFFICIAL_ATTN_FILENAME]


@pytest.mark.slow
def test_weights_fetch_resumes_existing_part_file(server: FileServer, dest_dir: Path) -> None:
    (dest_dir / "attn.pth.part").write_bytes(server.payload[:1_000_000])
    path = _fetch(server, dest_dir)
    assert server.requests[0]["Range"] == "bytes=1000000-"
    assert path.read_bytes() == server.payload


@pytest.mark.slow
def test_weights_fetch_complete_part_file_answered_416(server: FileServer, dest_dir: Path) -> None:
    (dest_dir / "attn.pth.part").write_bytes(server.payload)
    path = _fetch(server, dest_dir)
    assert len(server.requests) == 1
    assert path.read_bytes() == server.payload


@pytest.mark.slow
def test_weights_fetch_server_ignoring_range_restarts_from_zero(
    server: FileServer, dest_dir: Path
) -> None:
    server.ignore_ranges = True
    (dest_dir / "attn.pth.part").write_bytes(b"x" * 700_000)  # garbage that must not survive
    path = _fetch(server, dest_dir)
    assert server.requests[0]["Range"] == "bytes=700000-"
    assert path.read_bytes() == server.payload


@pytest.mark.slow
def test_weights_fetch_md5_mismatch_leaves_no_file(server: FileServer, dest_dir: Path) -> None:
    with pytest.raises(WeightsFetchError) as info:
        _fetch(server, dest_dir, md5="0" * 32)
    assert "0" * 32 in info.value.message
    assert server.md5 in info.value.message
    assert _leftovers(dest_dir) == []


@pytest.mark.slow
def test_weights_fetch_md5_none_skips_verification(server: FileServer, dest_dir: Path) -> None:
    path = _fetch(server, dest_dir, md5=None, filename="custom.pth")
    assert path.name == "custom.pth"
    assert path.read_bytes() == server.payload


@pytest.mark.slow
def test_weights_fetch_404_is_an_error_with_manual_hint(server: FileServer, dest_dir: Path) -> None:
    server.not_found = True
    with pytest.raises(WeightsFetchError) as info:
        _fetch(server, dest_dir)
    message = info.value.message
    assert "404" in message
    assert "MineCLIP" in message and "--checkpoint" in message
    assert str(dest_dir / OFFICIAL_ATTN_FILENAME) in message
    assert len(server.requests) == 1  # a 404 is not retried
    assert _leftovers(dest_dir) == []


@pytest.mark.slow
def test_weights_fetch_html_page_is_an_error(server: FileServer, dest_dir: Path) -> None:
    server.html = True
    with pytest.raises(WeightsFetchError, match="HTML page"):
        _fetch(server, dest_dir)
    assert _leftovers(dest_dir) == []


@pytest.mark.slow
def test_weights_fetch_retries_500_then_succeeds(server: FileServer, dest_dir: Path) -> None:
    server.fail_first = 2
    path = _fetch(server, dest_dir, max_retries=3)
    assert len(server.requests) == 3
    assert path.read_bytes() == server.payload


@pytest.mark.slow
def test_weights_fetch_gives_up_after_max_retries(server: FileServer, dest_dir: Path) -> None:
    server.fail_first = 10
    with pytest.raises(WeightsFetchError, match="after 3 attempts"):
        _fetch(server, dest_dir, max_retries=2)
    assert len(server.requests) == 3
    assert not (dest_dir / OFFICIAL_ATTN_FILENAME).exists()


def test_weights_fetch_unreachable_and_bad_urls_are_errors(tmp_path: Path) -> None:
    with pytest.raises(WeightsFetchError, match="failed after 2 attempts"):
        fetch_weights(
            tmp_path, urls=["http://127.0.0.1:9/attn.pth"], progress=False, max_retries=1,
            backoff_s=0.01, timeout_s=1.0,
        )  # fmt: skip
    with pytest.raises(WeightsFetchError, match="cannot download"):
        fetch_weights(tmp_path, urls=["ftp://example.invalid/attn.pth"], progress=False)


@pytest.mark.slow
def test_weights_fetch_disk_error_is_an_error(server: FileServer, dest_dir: Path) -> None:
    blocker = dest_dir / "not_a_dir"
    blocker.write_bytes(b"")  # a file where the cache directory should go
    with pytest.raises(WeightsFetchError, match="disk error") as info:
        _fetch(server, blocker / "weights")
    assert "--checkpoint" in info.value.message
    assert server.requests == []


def test_weights_fetch_default_path_and_md5_helper(tmp_path: Path) -> None:
    assert default_weights_path(tmp_path) == tmp_path / "weights" / "attn.pth"
    blob = tmp_path / "blob"
    blob.write_bytes(b"abc" * 1000)
    assert file_md5(blob, chunk_bytes=7) == hashlib.md5(b"abc" * 1000).hexdigest()


# ------------------------------------------------------------------- Google Drive's pages


@pytest.mark.slow
def test_weights_fetch_follows_drive_confirmation_page(server: FileServer, dest_dir: Path) -> None:
    path = _fetch(server, dest_dir, urls=[server.drive_url])
    assert path.read_bytes() == server.payload
    assert _leftovers(dest_dir) == [OFFICIAL_ATTN_FILENAME]
    # /uc -> /download (the page, which sets the cookie) -> the form, with the cookie
    assert [urlsplit(p).path for p in server.paths] == ["/uc", "/download", "/download"]
    submitted = dict(parse_qsl(urlsplit(server.paths[2]).query))
    assert submitted == {
        "id": DRIVE_ID, "export": "download", "confirm": "t", "uuid": DRIVE_UUID, "at": DRIVE_AT
    }  # fmt: skip
    assert "Cookie" not in server.requests[1]
    assert f"{DRIVE_COOKIE}=t" in server.requests[2]["Cookie"]


@pytest.mark.slow
def test_weights_fetch_drive_download_resumes_through_the_page(
    server: FileServer, dest_dir: Path
) -> None:
    server.drop_once = True  # the file's first answer breaks off half-way
    path = _fetch(server, dest_dir, urls=[server.drive_url])
    assert path.read_bytes() == server.payload
    # the retry starts at /uc again, is shown the page again, and resumes through the form
    assert [urlsplit(p).path for p in server.paths] == ["/uc", "/download", "/download"] * 2
    resumed = server.requests[5]
    assert 0 < int(resumed["Range"].removeprefix("bytes=").rstrip("-")) < len(server.payload)
    assert f"{DRIVE_COOKIE}=t" in resumed["Cookie"]


@pytest.mark.slow
def test_weights_fetch_drive_wrong_md5_is_refused(server: FileServer, dest_dir: Path) -> None:
    with pytest.raises(WeightsFetchError) as info:
        _fetch(server, dest_dir, urls=[server.drive_url], md5="0" * 32)
    message = info.value.message
    assert "md5 mismatch" in message and "0" * 32 in message and server.md5 in message
    assert _leftovers(dest_dir) == []


@pytest.mark.slow
def test_weights_fetch_drive_quota_page_says_so(server: FileServer, dest_dir: Path) -> None:
    with pytest.raises(WeightsFetchError) as info:
        _fetch(server, dest_dir, urls=[f"{server.base}/quota?id={DRIVE_ID}"])
    message = info.value.message
    assert "too many users have viewed or downloaded this file recently" in message
    assert "in a browser" in message and "reward-service weights import" in message
    assert len(server.requests) == 1  # a quota refusal is not retried
    assert _leftovers(dest_dir) == []


@pytest.mark.slow
def test_weights_fetch_html_body_without_html_type_is_not_saved(
    server: FileServer, dest_dir: Path
) -> None:
    server.html_as_binary = True
    with pytest.raises(WeightsFetchError, match="HTML page"):
        _fetch(server, dest_dir, md5=None)  # even with verification off
    assert _leftovers(dest_dir) == []
    assert len(server.requests) == 1


# --------------------------------------------------------------------- several sources


@pytest.mark.slow
def test_weights_fetch_tries_sources_in_order(server: FileServer, dest_dir: Path) -> None:
    quota = f"{server.base}/quota?id={DRIVE_ID}"
    missing = f"{server.base}/missing.pth"
    path = _fetch(server, dest_dir, urls=[quota, server.drive_url, missing])
    assert path.read_bytes() == server.payload
    assert urlsplit(server.paths[0]).path == "/quota"
    assert "/missing.pth" not in server.paths  # the first success wins


@pytest.mark.slow
def test_weights_fetch_every_source_failing_is_reported(server: FileServer, dest_dir: Path) -> None:
    quota = f"{server.base}/quota?id={DRIVE_ID}"
    with pytest.raises(WeightsFetchError) as info:
        _fetch(server, dest_dir, urls=[quota, server.url], md5="0" * 32)
    lines = info.value.message.splitlines()
    assert lines[0] == "all 2 weight sources failed:"
    assert lines[1].startswith(f"  1. {quota} answered Google Drive's quota page")
    assert lines[2].startswith(f"  2. md5 mismatch for attn.pth from {server.url}")
    assert "weights import" in lines[3]
    assert _leftovers(dest_dir) == []


@pytest.mark.slow
def test_weights_fetch_never_writes_through_a_planted_part_symlink(
    server: FileServer, dest_dir: Path, tmp_path: Path
) -> None:
    """Another local user plants ``<dest>.part`` → a file of yours: the download must not
    overwrite (or append to) that file; it is refused naming the link (issue 26 item 6)."""
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"precious")
    (dest_dir / "attn.pth.part").symlink_to(victim)
    with pytest.raises(WeightsFetchError, match="symbolic link"):
        _fetch(server, dest_dir)
    assert victim.read_bytes() == b"precious"
    assert not server.requests
    # A link planted after the check (a race) is not followed either: O_NOFOLLOW.
    from reward_service.weights.fetch import _open_part

    for mode in ("wb", "ab"):
        with pytest.raises(OSError, match=r"symbolic links|Too many levels"):
            _open_part(dest_dir / "attn.pth.part", mode)
    assert victim.read_bytes() == b"precious"
