"""Download the official MineCLIP checkpoint into a cache directory, safely and resumably.

The ``attn.pth`` checkpoint is hundreds of MB and lives behind a Google Drive link, so a first
start can take minutes on a flaky network. This module therefore resumes partial downloads (HTTP
``Range``), retries transient failures with exponential backoff, checks the md5 while streaming,
and only moves the file under its final name after it is verified and fsynced: a crash or a bad
mirror never leaves a truncated checkpoint where the model loader would pick it up.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import logging
import os
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import BinaryIO

import httpx
from tqdm import tqdm

from ..errors import WeightsFetchError
from ..models.digest import OFFICIAL_ATTN_MD5, file_md5, md5_of
from ..options import OFFICIAL_ATTN_FILENAME, OFFICIAL_ATTN_URL
from .drive_page import HostPage, looks_like_html, read_host_page

logger = logging.getLogger(__name__)

MINECLIP_README = "https://github.com/MineDojo/MineCLIP"

_CHUNK_BYTES = 1 << 16
_BAR = {"unit": "B", "unit_scale": True, "unit_divisor": 1024, "file": sys.stderr, "leave": False}
# Failures that retrying cannot fix: the URL itself is unusable.
_FATAL_HTTPX = (httpx.InvalidURL, httpx.UnsupportedProtocol, httpx.TooManyRedirects)
_MAX_PAGES = 3  # HTML pages followed per download before giving up (Drive needs one)
_MAX_PAGE_BYTES = 1 << 20  # an interstitial is a few kB; never buffer a whole mis-typed body


class _TransientError(Exception):
    """A failure worth retrying (5xx, truncated body, inconsistent resume)."""


def _error(what: str, dest: Path) -> WeightsFetchError:
    return WeightsFetchError(
        f"{what}. To get the checkpoint by hand: download {dest.name} in a browser from the link "
        f"in the MineCLIP README ({MINECLIP_README}), then run `reward-service weights import "
        f"/path/to/{dest.name}` (it lands at {dest}), or pass --checkpoint /path/to/{dest.name}.",
        details={"dest": str(dest)},
    )


def fetch_weights(
    dest_dir: Path,
    *,
    urls: Sequence[str] = (OFFICIAL_ATTN_URL,),
    md5: str | None = OFFICIAL_ATTN_MD5,
    filename: str = OFFICIAL_ATTN_FILENAME,
    progress: bool = True,
    timeout_s: float = 30.0,
    max_retries: int = 3,
    backoff_s: float = 1.0,
    transport: httpx.BaseTransport | None = None,
) -> Path:
    """Make sure ``dest_dir / filename`` holds the verified checkpoint, downloading if needed.

    Idempotent, so callers can run it at every start: a present file with the right md5 is
    returned without touching the network. Otherwise the sources are tried in order (the first
    that delivers a file with the right md5 wins; each failure is logged in one line). The body
    is streamed into ``<dest>.part`` (resumed from its current size if a previous run was
    interrupted), hashed on the fly, fsynced and atomically renamed, so the final name only ever
    holds a complete, verified file. A host's HTML answer is read, not saved: Google Drive's
    "can't scan this file for viruses" form is submitted (cookies kept), its quota page is an
    error that says so (see :mod:`reward_service.weights.drive_page`), and any other page is
    refused.

    Args:
        dest_dir: Directory to store the file in; created if missing.
        urls: Where to download from, in order; defaults to the official Google Drive link.
        md5: Expected hex md5; ``None`` skips verification (with a warning), for custom files.
        filename: Name of the file inside ``dest_dir``.
        progress: Show a tqdm progress bar on stderr.
        timeout_s: Connect/read timeout per request, so a stalled server triggers a retry.
        max_retries: Extra attempts per source after connection errors, timeouts and 5xx.
        backoff_s: Base delay; attempt ``n`` waits ``backoff_s * 2 ** (n - 1)`` seconds.
        transport: Optional httpx transport (proxies, tests).

    Returns:
        The path of the verified file.

    Raises:
        WeightsFetchError: Every source failed (an error status, an HTML page, Drive's quota,
            retries ran out, or the md5 did not match), or the disk failed. The message names
            each source's failure and says how to get the file by hand.

    Example:
        >>> from pathlib import Path
        >>> cache = Path("~/.cache/reward_service").expanduser()
        >>> path = fetch_weights(cache / "weights")  # doctest: +SKIP
        >>> path.name  # doctest: +SKIP
        'attn.pth'
    """
    sources = [urls] if isinstance(urls, str) else list(urls)  # a lone string is a common slip
    if not sources:
        raise ValueError("fetch_weights needs at least one URL")
    dest = Path(dest_dir) / filename
    part = dest.with_name(dest.name + ".part")
    expected = md5.lower() if md5 else None

    try:
        if dest.is_file():
            if expected is None:
                logger.warning("%s exists; md5 verification disabled, using it as is", dest)
                return dest
            actual = file_md5(dest)
            if actual == expected:
                logger.info("%s already present with md5 %s; not downloading", dest, actual)
                return dest
            logger.warning("%s has md5 %s, expected %s; downloading again", dest, actual, expected)
        dest.parent.mkdir(parents=True, exist_ok=True)
        if part.is_symlink():  # planted: writing through it would overwrite its target
            raise _error(f"{part} is a symbolic link; refusing to write through it", dest)
        failures: list[str] = []
        with httpx.Client(transport=transport, follow_redirects=True, timeout=timeout_s) as client:
            for number, url in enumerate(sources, 1):
                try:
                    actual = _fetch_from(client, url, part, dest, progress, max_retries, backoff_s)
                    _check_md5(actual, expected, part, url)
                    break
                except _SourceFailed as exc:
                    failures.append(str(exc))
                    if len(sources) > 1:
                        logger.warning("weights source %d/%d failed: %s", number, len(sources), exc)
            else:
                raise _error(_summary(failures), dest)
        _fsync(part)
        os.replace(part, dest)
        fsync_dir(dest.parent)
    except OSError as exc:
        raise _error(f"disk error while fetching {dest.name}: {exc}", dest) from exc
    logger.info("downloaded %s (md5 %s)", dest, actual)
    return dest


class _SourceFailed(Exception):
    """This source cannot deliver the file (its message is one line); the next one may."""


def _summary(failures: list[str]) -> str:
    if len(failures) == 1:
        return failures[0]
    lines = "".join(f"\n  {number}. {failure}" for number, failure in enumerate(failures, 1))
    return f"all {len(failures)} weight sources failed:{lines}\n"


def _check_md5(actual: str, expected: str | None, part: Path, url: str) -> None:
    if expected is None:
        logger.warning("md5 verification disabled for %s (got %s)", part.name, actual)
    elif actual != expected:
        part.unlink(missing_ok=True)
        raise _SourceFailed(
            f"md5 mismatch for {part.name.removesuffix('.part')} from {url}: expected "
            f"{expected}, got {actual} (the partial file was deleted)"
        )


def _fetch_from(
    client: httpx.Client,
    url: str,
    part: Path,
    dest: Path,
    progress: bool,
    max_retries: int,
    backoff_s: float,
) -> str:
    """Download from one source with retries (each resumes from the .part); returns the md5."""
    last: Exception | None = None
    attempts = max(max_retries, 0) + 1
    for attempt in range(attempts):
        if attempt:
            delay = backoff_s * 2 ** (attempt - 1)
            logger.warning("attempt %d failed (%s); retry in %.2fs", attempt, last, delay)
            time.sleep(delay)
        try:
            return _download_once(client, url, part, dest, progress)
        except _FATAL_HTTPX as exc:
            raise _SourceFailed(f"cannot download {url}: {exc}") from exc
        except (httpx.TransportError, _TransientError) as exc:
            last = exc
    raise _SourceFailed(f"download of {url} failed after {attempts} attempts: {last}")


def _download_once(client: httpx.Client, url: str, part: Path, dest: Path, progress: bool) -> str:
    """One download, appending to or restarting ``part``; returns the md5 of the whole file.

    An HTML answer is read instead of saved: a confirmation form is submitted (with the cookies
    the page set, which the client keeps) and the file requested again from its action, up to
    ``_MAX_PAGES`` times.
    """
    offset = part.stat().st_size if part.exists() else 0
    # identity: byte ranges must refer to the file itself, not to a gzip stream of it.
    headers = {"Accept-Encoding": "identity"}
    if offset:
        headers["Range"] = f"bytes={offset}-"
    target = url
    for _ in range(_MAX_PAGES + 1):
        with client.stream("GET", target, headers=headers) as resp:
            status = resp.status_code
            if status == 416 and offset:
                total = _content_range(resp.headers.get("content-range"))[1]
                if total == offset:
                    logger.info("%s is already complete (%d bytes)", part, offset)
                    return md5_of(part).hexdigest()
                logger.warning("server rejected resume at %d (total %s); restarting", offset, total)
                part.unlink()
                return _download_once(client, url, part, dest, progress)  # offset 0: no recursion
            if status >= 500:
                raise _TransientError(f"HTTP {status} from {target}")
            chunks = resp.iter_bytes(_CHUNK_BYTES)
            html_type = resp.headers.get("content-type", "").lower().startswith("text/html")
            # Sniff only a whole body: the middle of a checkpoint can hold any bytes.
            head = next(chunks, b"") if status == 200 and not html_type else b""
            if not (html_type or looks_like_html(head)):
                if status not in (200, 206):
                    what = f"HTTP {status} {resp.reason_phrase} while downloading {target}"
                    raise _SourceFailed(what)
                return _save_body(resp, head, chunks, part, offset, dest, progress)
            page = read_host_page(_read_page(resp, head, chunks), str(resp.url))
        target = _confirmation_url(page, status, url)
        logger.info("%s answered a confirmation page; submitting its download form", url)
    raise _SourceFailed(f"{url} still answered an HTML page after {_MAX_PAGES} confirmations")


def _read_page(resp: httpx.Response, head: bytes, chunks: Iterator[bytes]) -> str:
    """The first ``_MAX_PAGE_BYTES`` of an HTML answer, as text (the rest is not needed)."""
    body = bytearray(head)
    for chunk in chunks:
        body += chunk
        if len(body) >= _MAX_PAGE_BYTES:
            break
    return bytes(body[:_MAX_PAGE_BYTES]).decode(resp.encoding or "utf-8", errors="replace")


def _confirmation_url(page: HostPage, status: int, url: str) -> str:
    """Where the page's download form leads, or the one-line reason this source failed."""
    if page.quota_exceeded:
        raise _SourceFailed(
            f"{url} answered Google Drive's quota page: too many users have viewed or "
            "downloaded this file recently, so Drive refuses it for now (for up to 24 hours); "
            "a browser signed in to Google usually still gets it"
        )
    form = page.download_form
    if form is not None and status in (200, 206):
        return str(httpx.URL(form.action).copy_merge_params(form.fields))
    title = f" ({page.title!r})" if page.title else ""
    raise _SourceFailed(
        f"{url} returned an HTML page{title} with HTTP {status} instead of the checkpoint and no "
        "download form to follow; pass a direct link or a mirror as the URL"
    )


def _save_body(
    resp: httpx.Response,
    head: bytes,
    chunks: Iterator[bytes],
    part: Path,
    offset: int,
    dest: Path,
    progress: bool,
) -> str:
    """Stream a file answer (200, or 206 for a resume) into ``part``; returns the file's md5."""
    if resp.status_code == 206:
        start, total = _content_range(resp.headers.get("content-range"))
        if start != offset:
            part.unlink(missing_ok=True)
            raise _TransientError(f"server resumed at byte {start}, expected {offset}")
        hasher = md5_of(part) if offset else hashlib.md5(usedforsecurity=False)
        mode = "ab"
    else:
        if offset:
            logger.info("server ignored the Range header; restarting from zero")
        offset, mode = 0, "wb"
        hasher = hashlib.md5(usedforsecurity=False)
        length = resp.headers.get("content-length")
        total = int(length) if length and length.isdigit() else None
    bar = progress_bar(total, dest.name, initial=offset, enabled=progress)
    with _open_part(part, mode) as f, bar:
        for chunk in itertools.chain((head,), chunks):
            f.write(chunk)
            hasher.update(chunk)
            bar.update(len(chunk))
    size = part.stat().st_size
    if total is not None and size != total:
        if size > total:
            part.unlink()
        raise _TransientError(f"body ended at byte {size} of {total}")
    return hasher.hexdigest()


def _content_range(value: str | None) -> tuple[int | None, int | None]:
    """Parse ``bytes 10-99/100`` or ``bytes */100`` into (start, total); None where unknown."""
    if not value or not value.startswith("bytes "):
        return None, None
    span, _, total = value[6:].partition("/")
    start = span.split("-", 1)[0]
    return (
        int(start) if start.strip().isdigit() else None,
        int(total) if total.strip().isdigit() else None,
    )


def progress_bar(total: int | None, desc: str, *, initial: int = 0, enabled: bool = True) -> tqdm:
    """A byte-counting progress bar on stderr (shared by fetch and import)."""
    return tqdm(total=total, initial=initial, desc=desc, disable=not enabled, **_BAR)


def _open_part(part: Path, mode: str) -> BinaryIO:
    """``part`` opened for writing (``"wb"`` or ``"ab"``) without following a symbolic link
    there (O_NOFOLLOW: one planted after the check in :func:`fetch_weights` fails with ELOOP),
    created private (0600) like the temporary file of ``weights import``."""
    flags = os.O_WRONLY | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
    flags |= os.O_APPEND if mode == "ab" else os.O_TRUNC
    return os.fdopen(os.open(part, flags, 0o600), mode)  # type: ignore[return-value]


def _fsync(path: Path) -> None:
    with _open_part(path, "ab") as f:
        os.fsync(f.fileno())


def fsync_dir(directory: Path) -> None:
    # Makes the rename itself durable on POSIX; not possible (nor needed) everywhere.
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
