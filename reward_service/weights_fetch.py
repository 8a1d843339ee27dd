"""Download the official MineCLIP checkpoint into a cache directory, safely and resumably.

The ``attn.pth`` checkpoint is ~1 GB and lives behind a Google Drive link, so a first start can
take minutes on a flaky network. This module therefore resumes partial downloads (HTTP ``Range``),
retries transient failures with exponential backoff, checks the md5 while streaming, and only
moves the file under its final name after it is verified and fsynced: a crash or a bad mirror
never leaves a truncated checkpoint where the model loader would pick it up.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import sys
import time
from pathlib import Path

import httpx
from tqdm import tqdm

from reward_service.errors import WeightsFetchError

logger = logging.getLogger(__name__)

# Google Drive's direct-download form of the link in the MineCLIP README (MineDojo/MineCLIP).
# Drive links are not stable for scripted downloads (quota pages, virus-scan interstitials), so
# this is only a default: pass ``url=`` (e.g. a mirror or an internal artifact store) to override.
OFFICIAL_ATTN_URL = (
    "https://drive.google.com/uc?export=download&id=1uaZM1ZLBz2dZWcn85rZmjP7LV6Sg5PZW"
)
OFFICIAL_ATTN_MD5 = "b5ece9198337cfd117a3bfbd921e56da"
OFFICIAL_ATTN_FILENAME = "attn.pth"
MINECLIP_README = "https://github.com/MineDojo/MineCLIP"

_CHUNK_BYTES = 1 << 16
_BAR = {"unit": "B", "unit_scale": True, "unit_divisor": 1024, "file": sys.stderr, "leave": False}
# Failures that retrying cannot fix: the URL itself is unusable.
_FATAL_HTTPX = (httpx.InvalidURL, httpx.UnsupportedProtocol, httpx.TooManyRedirects)


class _TransientError(Exception):
    """A failure worth retrying (5xx, truncated body, inconsistent resume)."""


def default_weights_path(cache_dir: Path) -> Path:
    """Return where the official checkpoint lives inside ``cache_dir``.

    One fixed layout lets the CLI, the server and the docs agree on where to look
    without each carrying its own path logic.
    """
    return Path(cache_dir) / "weights" / OFFICIAL_ATTN_FILENAME


def file_md5(path: Path, chunk_bytes: int = 1 << 20) -> str:
    """Return the hex md5 of ``path``, read in chunks so a 1 GB checkpoint never sits in RAM."""
    return _md5_of(Path(path), chunk_bytes).hexdigest()


def _md5_of(path: Path, chunk_bytes: int = 1 << 20) -> hashlib._Hash:
    # usedforsecurity=False: md5 is an integrity check here, and FIPS builds refuse it otherwise.
    hasher = hashlib.md5(usedforsecurity=False)
    with open(path, "rb") as f:
        while chunk := f.read(chunk_bytes):
            hasher.update(chunk)
    return hasher


def _error(what: str, dest: Path) -> WeightsFetchError:
    return WeightsFetchError(
        f"{what}. To get the checkpoint by hand: download {dest.name} from the MineCLIP README "
        f"({MINECLIP_README}) and put it at {dest}, or pass --checkpoint /path/to/{dest.name}.",
        details={"dest": str(dest)},
    )


def fetch_weights(
    dest_dir: Path,
    *,
    url: str = OFFICIAL_ATTN_URL,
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
    returned without touching the network. Otherwise the body is streamed into
    ``<dest>.part`` (resumed from its current size if a previous run was interrupted), hashed
    on the fly, fsynced and atomically renamed, so the final name only ever holds a complete,
    verified file.

    Args:
        dest_dir: Directory to store the file in; created if missing.
        url: Where to download from; defaults to the official Google Drive link.
        md5: Expected hex md5; ``None`` skips verification (with a warning), for custom files.
        filename: Name of the file inside ``dest_dir``.
        progress: Show a tqdm progress bar on stderr.
        timeout_s: Connect/read timeout per request, so a stalled server triggers a retry.
        max_retries: Extra attempts after connection errors, timeouts and 5xx responses.
        backoff_s: Base delay; attempt ``n`` waits ``backoff_s * 2 ** (n - 1)`` seconds.
        transport: Optional httpx transport (proxies, tests).

    Returns:
        The path of the verified file.

    Raises:
        WeightsFetchError: The download failed, the server sent an HTML page or an error
            status, retries ran out, the disk failed, or the md5 did not match. The message
            says how to get the file by hand.

    Example:
        >>> from pathlib import Path
        >>> cache = Path("~/.cache/reward_service").expanduser()
        >>> path = fetch_weights(cache / "weights")  # doctest: +SKIP
        >>> path.name  # doctest: +SKIP
        'attn.pth'
    """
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
        last: Exception | None = None
        with httpx.Client(transport=transport, follow_redirects=True, timeout=timeout_s) as client:
            for attempt in range(max(max_retries, 0) + 1):  # each retry resumes from the .part
                if attempt:
                    delay = backoff_s * 2 ** (attempt - 1)
                    logger.warning("attempt %d failed (%s); retry in %.2fs", attempt, last, delay)
                    time.sleep(delay)
                try:
                    actual = _download_once(client, url, part, dest, progress)
                    break
                except _FATAL_HTTPX as exc:
                    raise _error(f"cannot download {url}: {exc}", dest) from exc
                except (httpx.TransportError, _TransientError) as exc:
                    last = exc
            else:
                raise _error(f"download of {url} failed after {attempt + 1} attempts: {last}", dest)
        if expected is None:
            logger.warning("md5 verification disabled for %s (got %s)", dest, actual)
        elif actual != expected:
            part.unlink(missing_ok=True)
            what = f"md5 mismatch for {filename} from {url}: expected {expected}, got {actual}"
            raise _error(what + " (the partial file was deleted)", dest)
        _fsync(part)
        os.replace(part, dest)
        fsync_dir(dest.parent)
    except OSError as exc:
        raise _error(f"disk error while fetching {dest.name}: {exc}", dest) from exc
    logger.info("downloaded %s (md5 %s)", dest, actual)
    return dest


def _download_once(client: httpx.Client, url: str, part: Path, dest: Path, progress: bool) -> str:
    """One request, appending to or restarting ``part``; returns the md5 of the whole file."""
    offset = part.stat().st_size if part.exists() else 0
    # identity: byte ranges must refer to the file itself, not to a gzip stream of it.
    headers = {"Accept-Encoding": "identity"}
    if offset:
        headers["Range"] = f"bytes={offset}-"
    with client.stream("GET", url, headers=headers) as resp:
        status = resp.status_code
        if status == 416 and offset:
            total = _content_range(resp.headers.get("content-range"))[1]
            if total == offset:
                logger.info("%s is already complete (%d bytes)", part, offset)
                return _md5_of(part).hexdigest()
            logger.warning("server rejected resume at %d (total %s); restarting", offset, total)
            part.unlink()
            return _download_once(client, url, part, dest, progress)  # offset 0: no recursion
        if status >= 500:
            raise _TransientError(f"HTTP {status} from {url}")
        if status not in (200, 206):
            raise _error(f"HTTP {status} {resp.reason_phrase} while downloading {url}", dest)
        if resp.headers.get("content-type", "").lower().startswith("text/html"):
            raise _error(
                f"{url} returned an HTML page (Content-Type text/html) instead of the "
                "checkpoint; Google Drive serves a virus-scan/quota confirmation page to scripts "
                "for large files, so pass a direct link or a mirror as the URL",
                dest,
            )
        if status == 206:
            start, total = _content_range(resp.headers.get("content-range"))
            if start != offset:
                part.unlink(missing_ok=True)
                raise _TransientError(f"server resumed at byte {start}, expected {offset}")
            hasher = _md5_of(part) if offset else hashlib.md5(usedforsecurity=False)
            mode = "ab"
        else:
            if offset:
                logger.info("server ignored the Range header; restarting from zero")
            offset, mode = 0, "wb"
            hasher = hashlib.md5(usedforsecurity=False)
            length = resp.headers.get("content-length")
            total = int(length) if length and length.isdigit() else None
        bar = progress_bar(total, dest.name, initial=offset, enabled=progress)
        with open(part, mode) as f, bar:
            for chunk in resp.iter_bytes(_CHUNK_BYTES):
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


def _fsync(path: Path) -> None:
    with open(path, "ab") as f:
        os.fsync(f.fileno())


def fsync_dir(directory: Path) -> None:
    # Makes the rename itself durable on POSIX; not possible (nor needed) everywhere.
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
